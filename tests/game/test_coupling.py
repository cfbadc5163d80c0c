"""The coupling laws against the paper's equations 1–4."""

from __future__ import annotations

import math

import pytest
from hypothesis import given
from hypothesis import strategies as st

from game.conditions import Condition
from game.coupling import (
    coulomb_friction,
    end_stop_force,
    sync_force,
    task_force,
    virtual_coupling_force,
)
from game.params import WorldParams
from game.world import LocalEnvironment

pos = st.floats(-0.3, 0.3)
vel = st.floats(-1.0, 1.0)
gain = st.floats(0.0, 2000.0)


@given(gain, gain, pos, vel, pos, vel)
def test_eq1_virtual_coupling_is_a_spring_damper(k, b, xp, vp, xo, vo):
    f = virtual_coupling_force(k, b, xp, vp, xo, vo)
    assert f == pytest.approx(k * (xp - xo) + b * (vp - vo), abs=1e-9)
    # Action and reaction: swapping proxy and box flips the sign.
    assert virtual_coupling_force(k, b, xo, vo, xp, vp) == pytest.approx(-f, abs=1e-9)


@given(st.lists(st.tuples(pos, vel), min_size=1, max_size=5), pos, vel)
def test_eq2_task_force_is_the_sum_of_couplings(proxies, xo, vo):
    k, b = 800.0, 20.0
    expected = sum(virtual_coupling_force(k, b, x, v, xo, vo) for x, v in proxies)
    got = task_force(k, b, [(x, v, 1.0) for x, v in proxies], xo, vo)
    assert got == pytest.approx(expected, abs=1e-9)


@given(st.lists(st.tuples(pos, vel), min_size=1, max_size=4), pos, vel)
def test_eq3_sync_force_is_the_mean_pull_of_remote_replicas(remotes, xo, vo):
    k, b = 400.0, 20.0
    n = len(remotes) + 1
    expected = sum(k * (x - xo) + b * (v - vo) for x, v in remotes) / (n - 1)
    got = sync_force(k, b, [(x, v, 1.0) for x, v in remotes], xo, vo, n)
    assert got == pytest.approx(expected, abs=1e-9)


def test_sync_force_is_zero_for_one_user():
    assert sync_force(400.0, 20.0, [], 0.1, 0.0, 1) == 0.0


def test_fade_weight_scales_a_term_linearly():
    full = task_force(800.0, 20.0, [(0.01, 0.0, 1.0)], 0.0, 0.0)
    half = task_force(800.0, 20.0, [(0.01, 0.0, 0.5)], 0.0, 0.0)
    assert half == pytest.approx(full / 2)


def test_friction_is_exactly_r_in_steady_sliding_and_never_reverses_motion():
    r, eps, m, dt = 20.0, 0.005, 1.0, 0.001
    assert coulomb_friction(r, eps, 0.2, m, dt) == pytest.approx(-r, rel=1e-9)
    assert coulomb_friction(r, eps, -0.2, m, dt) == pytest.approx(r, rel=1e-9)
    # Slow: the force may stop the box within the step but never push it backwards.
    for v in (1e-4, 1e-3, 4e-3):
        f = coulomb_friction(r, eps, v, m, dt)
        assert f < 0
        assert v + f / m * dt >= -1e-15


def test_end_stops_only_push_back_into_the_rail():
    assert end_stop_force(0.0, 0.0, 0.27, 2e4, 100.0) == 0.0
    assert end_stop_force(0.28, 0.0, 0.27, 2e4, 100.0) == pytest.approx(-200.0)
    assert end_stop_force(-0.28, 0.0, 0.27, 2e4, 100.0) == pytest.approx(200.0)
    # Leaving the wall fast: the damper may not pull the box into it.
    assert end_stop_force(0.2701, -5.0, 0.27, 2e4, 100.0) == 0.0


def test_eq4_one_world_step_integrates_the_sum_of_forces():
    p = WorldParams(resistance_n=0.0, viscous_n_s_per_m=0.0)
    env = LocalEnvironment(p, 3, Condition.HAPTIC)
    f_local = env.step(0.01, 0.0, [(0.02, 0.0, 1.0), (-0.005, 0.0, 1.0)], [(0.001, 0.0, 1.0)] * 2)
    assert f_local == pytest.approx(800.0 * 0.01)
    f_task = 800.0 * (0.01 + 0.02 - 0.005)
    f_sync = 400.0 * 0.001
    a = (f_task + f_sync) / p.box_mass_kg
    assert env.v_m_s == pytest.approx(a * p.dt_s, rel=1e-9)
    assert env.task_force_n == pytest.approx(f_task)
    assert env.sync_force_n == pytest.approx(f_sync)
    # Symplectic Euler: the next step moves the box by the new velocity, and evaluates the
    # forces at that new position.
    x_next = env.v_m_s * p.dt_s
    f_local = env.step(0.01, 0.0)
    assert env.x_m == pytest.approx(x_next, rel=1e-9)
    b_vc = p.b_vc_n_s_per_m
    assert f_local == pytest.approx(800.0 * (0.01 - x_next) + b_vc * (0.0 - a * p.dt_s))


def test_visual_and_solo_boxes_ignore_remote_terms():
    for condition, n in ((Condition.VISUAL, 3), (Condition.SOLO, 1)):
        env = LocalEnvironment(WorldParams(resistance_n=0.0), n, condition)
        env.step(0.0, 0.0, [(0.1, 0.0, 1.0)] * (n - 1), [(0.1, 0.0, 1.0)] * (n - 1))
        assert env.x_m == 0.0 and env.v_m_s == 0.0


def test_box_pushed_at_steady_speed_needs_exactly_the_resistance():
    """Drag the box with a proxy at constant speed: the coupling settles at R (+ viscous)."""
    p = WorldParams(resistance_n=10.0)
    env = LocalEnvironment(p, 1, Condition.SOLO, x0_m=-0.2)
    v = 0.15
    forces = []
    for k in range(2000):
        xp = -0.2 + v * k * p.dt_s
        forces.append(env.step(xp, v))
    settled = forces[-500:]
    expected = p.resistance_n + p.viscous_n_s_per_m * v
    assert sum(settled) / len(settled) == pytest.approx(expected, rel=1e-3)
    assert max(abs(f - expected) for f in settled) < 0.01


def test_box_stays_inside_the_rail_when_pushed_into_an_end_stop():
    p = WorldParams()
    env = LocalEnvironment(p, 1, Condition.SOLO)
    for _ in range(3000):
        env.step(0.5, 0.0)  # proxy far beyond the rail end
    assert env.x_m < p.box_limit_m + 0.01
    assert math.isfinite(env.x_m)
