"""The fast 1-DOF box kernel against the pymunk reference: the same bits, step for step.

``LocalEnvironment`` integrates the box either in pymunk (``kernel="pymunk"``, the reference,
with the force laws of ``game.coupling`` called one by one) or in plain Python floats (the
default). The fast kernel claims to perform Chipmunk's own float operations in Chipmunk's order,
so the two must agree exactly — not within a tolerance — in every regime the box meets: free
sliding, dry friction around zero velocity, both end stops, remote terms fading in and out,
visual and solo rooms, an external load.
"""

from __future__ import annotations

import math
import struct

import numpy as np
import pytest

from devices.people.human import SimulatedHuman
from devices.people.population import sample_group
from devices.simulated_robot import SimulatedRobot
from devices.terminal import Terminal
from devices.trial_session import PersonOnRobot, Rig, TrialSession
from game.conditions import Condition
from game.latency import Link, LinkProfile
from game.params import WorldParams
from game.state import TerminalState
from game.trajectory import make_trajectory
from game.world import LocalEnvironment


def bits(x: float) -> bytes:
    """The float's IEEE bytes: equal bits, so +0.0 and −0.0 differ and NaN equals itself."""
    return struct.pack("<d", x)


def state(env: LocalEnvironment) -> tuple[bytes, ...]:
    return tuple(
        bits(v)
        for v in (
            env.x_m,
            env.v_m_s,
            env.local_coupling_n,
            env.task_force_n,
            env.sync_force_n,
            env.friction_n,
        )
    )


def drive(
    condition: Condition, users: int, seed: int, steps: int, params: WorldParams, x0: float
) -> None:
    """Random but physically shaped inputs, stepped into both kernels, compared every step."""
    rng = np.random.default_rng(seed)
    fast = LocalEnvironment(params, users, condition, x0)
    ref = LocalEnvironment(params, users, condition, x0, kernel="pymunk")
    assert fast.box is None and ref.box is not None
    assert state(fast) == state(ref)
    n_remote = users - 1
    # A slowly wandering proxy that sometimes drives the box into an end stop, and remote terms
    # around it whose weights fade in and out (0 and 1 included).
    x_p = x0
    for k in range(steps):
        x_p += float(rng.normal(0.0, 0.004))
        if k % 500 == 250:
            x_p = float(rng.choice([-0.45, 0.45]))  # a shove past the rail end
        v_p = float(rng.normal(0.0, 0.3))
        if k % 97 == 0:
            v_p = 0.0
        proxies = []
        boxes = []
        for _ in range(n_remote):
            w = float(rng.choice([0.0, 1.0, rng.uniform(0.0, 1.0)]))
            proxies.append((x_p + float(rng.normal(0, 0.01)), float(rng.normal(0, 0.3)), w))
            boxes.append((fast.x_m + float(rng.normal(0, 0.002)), float(rng.normal(0, 0.1)), w))
        load = float(rng.normal(0.0, 2.0)) if k % 3 == 0 else 0.0
        fast.external_force_n = ref.external_force_n = load
        f_fast = fast.step(x_p, v_p, proxies, boxes)
        f_ref = ref.step(x_p, v_p, proxies, boxes)
        assert bits(f_fast) == bits(f_ref), k
        assert state(fast) == state(ref), k


@pytest.mark.parametrize(
    ("condition", "users"),
    [(Condition.HAPTIC, 3), (Condition.HAPTIC, 2), (Condition.VISUAL, 3), (Condition.SOLO, 1)],
)
@pytest.mark.parametrize("resistance_n", [0.0, 4.0, 20.0])
def test_fast_kernel_equals_pymunk_bit_for_bit(condition, users, resistance_n):
    params = WorldParams(resistance_n=resistance_n)
    drive(condition, users, seed=users * 100 + int(resistance_n), steps=3000, params=params,
          x0=-0.1)  # fmt: skip


def test_fast_kernel_equals_pymunk_for_other_masses_and_steps():
    # m_inv = 1/m is not exact for these: the kernel must multiply by it as Chipmunk does.
    params = WorldParams(box_mass_kg=0.7, dt_s=0.0005, resistance_n=10.0, viscous_n_s_per_m=0.3)
    drive(Condition.HAPTIC, 3, seed=9, steps=3000, params=params, x0=0.123)


def test_the_box_at_rest_at_minus_zero_keeps_the_sign_of_zero_as_pymunk_does():
    params = WorldParams(resistance_n=10.0)
    fast = LocalEnvironment(params, 1, Condition.SOLO, -0.0)
    ref = LocalEnvironment(params, 1, Condition.SOLO, -0.0, kernel="pymunk")
    for _ in range(5):
        fast.step(-0.0, -0.0)
        ref.step(-0.0, -0.0)
        assert state(fast) == state(ref)


def test_the_reference_equations_without_pymunk_are_the_fast_kernel_too():
    """step_reference (the coupling laws, called) on the fast integrator: the same bits."""
    params = WorldParams(resistance_n=10.0)
    a = LocalEnvironment(params, 3, Condition.HAPTIC, 0.05)
    b = LocalEnvironment(params, 3, Condition.HAPTIC, 0.05)
    rng = np.random.default_rng(3)
    for _ in range(2000):
        x, v = float(rng.normal(0.05, 0.05)), float(rng.normal(0, 0.3))
        terms = [(float(rng.normal(0.05, 0.05)), float(rng.normal(0, 0.3)), 0.5)] * 2
        assert bits(a.step(x, v, terms, terms)) == bits(b.step_reference(x, v, terms, terms))
        assert state(a) == state(b)


def test_an_unknown_kernel_is_refused_with_the_choices():
    with pytest.raises(ValueError, match="fast, pymunk"):
        LocalEnvironment(WorldParams(), 1, Condition.SOLO, kernel="chipmunk")


def closed_loop(kernel: str, seconds: float = 3.0) -> list[tuple[bytes, ...]]:
    """Two terminals, each a seeded person on a simulated robot, exchanging packets over a
    20-ms link: everything the world feeds back into (people, robots, predictors) follows."""
    dt = 0.001
    target = make_trajectory("multisine", 11, seconds + 5.0)
    people = sample_group(5, size=2)
    robots = [SimulatedRobot(40 + i, hand_mass_kg=people[i].hand_mass_kg) for i in range(2)]
    humans = [SimulatedHuman(people[i], 50 + i, target, dt_s=dt) for i in range(2)]
    terms = [
        Terminal(i, 2, robots[i], WorldParams(), Condition.HAPTIC, "cvmp", target=target,
                 world_kernel=kernel)
        for i in range(2)
    ]  # fmt: skip
    links = {(i, 1 - i): Link[TerminalState](LinkProfile(delay_ms=20.0), seed=i) for i in range(2)}
    plants = [PersonOnRobot(robots[i], humans[i]) for i in range(2)]
    session = TrialSession.of(Rig(list(terms), list(plants), links))
    rows = []
    for k in range(round(seconds / dt)):
        session.step(k * dt)
        for i, term in enumerate(terms):
            rows.append(
                (bits(term.world.x_m), bits(term.world.v_m_s), bits(term.last_command_n),
                 bits(robots[i].x_m))
            )  # fmt: skip
    return rows


def test_a_coupled_room_with_people_runs_the_same_on_both_kernels():
    fast = closed_loop("fast")
    ref = closed_loop("pymunk")
    assert len(fast) == len(ref) == 6000
    pairs = enumerate(zip(fast, ref, strict=True))
    first_difference = next((k for k, (a, b) in pairs if a != b), None)
    assert first_difference is None
    # The room did move: the comparison is not between two boxes at rest.
    xs = [struct.unpack("<d", r[0])[0] for r in fast]
    assert max(xs) - min(xs) > 0.02 and all(math.isfinite(x) for x in xs)
