"""Target trajectories: determinism, bounds, derivatives, reversals, strokes."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from game.trajectory import (
    TARGET_LIMIT_M,
    MultiSine,
    MultiSineSpec,
    Strokes,
    StrokeSpec,
    Trajectory,
    make_trajectory,
)

KINDS = ("multisine", "strokes")


def _dense(tr: Trajectory, t0: float, t1: float, dt: float) -> tuple[np.ndarray, np.ndarray]:
    t = np.arange(t0, t1, dt)
    return t, np.array([tr.position(float(x)) for x in t])


@pytest.mark.parametrize("kind", KINDS)
def test_same_seed_same_trajectory_different_seed_differs(kind: str) -> None:
    a = make_trajectory(kind, seed=7, duration_s=30.0)
    b = make_trajectory(kind, seed=7, duration_s=30.0)
    c = make_trajectory(kind, seed=8, duration_s=30.0)
    sa, sb, sc = (tr.sequence(0.0, 0.01, 3000) for tr in (a, b, c))
    assert np.array_equal(sa, sb)
    assert a.reversals(0.0, 30.0) == b.reversals(0.0, 30.0)
    assert np.max(np.abs(sa - sc)) > 0.01


@pytest.mark.parametrize("kind", KINDS)
def test_sequence_equals_position(kind: str) -> None:
    tr = make_trajectory(kind, seed=3, duration_s=20.0)
    t0, dt, n = 4.321, 0.01, 61
    seq = tr.sequence(t0, dt, n)
    assert seq.shape == (n,)
    expected = np.array([tr.position(t0 + k * dt) for k in range(n)])
    np.testing.assert_allclose(seq, expected, rtol=0.0, atol=1e-12)
    # The look-back window of the ILMP starts before t = 0 at trial start: it must be defined.
    assert np.all(np.isfinite(tr.sequence(-0.1, 0.01, 61)))


@pytest.mark.parametrize("kind", KINDS)
@pytest.mark.parametrize("seed", [0, 1, 2, 3, 4])
def test_stays_within_amplitude_and_rail(kind: str, seed: int) -> None:
    amp = 0.20
    tr = make_trajectory(kind, seed=seed, duration_s=60.0, amplitude_m=amp)
    _, x = _dense(tr, 0.0, 60.0, 0.002)
    assert np.max(np.abs(x)) <= amp + 1e-9
    # Uses the range it is given (otherwise "within amplitude" would be trivial).
    assert np.max(np.abs(x)) >= 0.9 * amp
    # Beyond the trial the target continues and stays reachable by the box.
    _, beyond = _dense(tr, 60.0, 180.0, 0.005)
    assert np.max(np.abs(beyond)) <= TARGET_LIMIT_M


def test_multisine_peak_is_the_amplitude() -> None:
    tr = MultiSine(MultiSineSpec(amplitude_m=0.15), seed=11, duration_s=40.0)
    _, x = _dense(tr, 0.0, 40.0, 0.001)
    assert np.max(np.abs(x)) == pytest.approx(0.15, rel=1e-5)
    assert sum(tr.amplitudes_m) <= TARGET_LIMIT_M  # bound for every t, not only the trial


@settings(max_examples=25, deadline=None)
@given(
    seed=st.integers(0, 2**31 - 1),
    freqs=st.lists(st.floats(0.05, 1.5), min_size=1, max_size=6),
    amp=st.floats(0.02, 0.25),
)
def test_multisine_bound_for_any_frequency_content(
    seed: int, freqs: list[float], amp: float
) -> None:
    tr = make_trajectory("multisine", seed, 20.0, amplitude_m=amp, frequencies_hz=freqs)
    _, x = _dense(tr, 0.0, 20.0, 0.002)
    assert np.max(np.abs(x)) <= amp + 1e-9


@pytest.mark.parametrize("kind", KINDS)
def test_velocity_is_the_derivative_of_position(kind: str) -> None:
    tr = make_trajectory(kind, seed=5, duration_s=30.0)
    h = 1e-6
    rng = np.random.default_rng(0)
    # Random times, plus times inside the start ramp and around each reversal.
    times = [*rng.uniform(0.0, 30.0, 300).tolist(), 0.05, 0.2, 0.39]
    times += [r + d for r in tr.reversals(0.0, 30.0) for d in (-0.15, -0.01, 0.0, 0.07)]
    for t in times:
        numeric = (tr.position(t + h) - tr.position(t - h)) / (2 * h)
        assert tr.velocity(t) == pytest.approx(numeric, abs=1e-6), t


def _sign_changes(tr: Trajectory, t0: float, t1: float, dt: float) -> int:
    v = np.array([tr.velocity(float(t)) for t in np.arange(t0, t1, dt)])
    s = np.sign(v[v != 0.0])
    return int(np.count_nonzero(s[1:] != s[:-1]))


@pytest.mark.parametrize("seed", range(10))
def test_default_multisine_has_real_reversals(seed: int) -> None:
    duration = 60.0
    tr = make_trajectory("multisine", seed=seed, duration_s=duration)
    revs = tr.reversals(0.0, duration)
    assert len(revs) >= duration / 3.0
    assert revs == sorted(revs)
    # Each is a true sign change of the velocity, and none is missed on a 0.5 ms grid.
    for r in revs:
        assert tr.velocity(r - 1e-3) * tr.velocity(r + 1e-3) < 0.0
        assert abs(tr.velocity(r)) < 1e-9
    assert len(revs) == _sign_changes(tr, 0.0, duration, 5e-4)


def test_reversal_window_is_half_open() -> None:
    tr = make_trajectory("multisine", seed=2, duration_s=30.0)
    revs = tr.reversals(0.0, 30.0)
    mid = revs[len(revs) // 2]
    assert tr.reversals(0.0, mid) + tr.reversals(mid, 30.0) == pytest.approx(revs, abs=1e-9)


def test_strokes_steady_parts_move_at_the_stroke_speed() -> None:
    spec = StrokeSpec(speed_m_s=0.12)
    tr = Strokes(spec, seed=4, duration_s=40.0)
    t = np.arange(0.0, 40.0, 0.001)
    steady = [float(x) for x in t if tr.is_steady(float(x))]
    # Most of the time is steady: strokes of ≥ 0.2 m at 0.12 m/s against 0.4 s reversals.
    assert len(steady) > 0.6 * t.size
    for x in steady:
        assert abs(tr.velocity(x)) == pytest.approx(spec.speed_m_s, rel=1e-12)
    # Outside the steady parts the speed is below the stroke speed (ramp, reversals).
    for x in t[::7]:
        if not tr.is_steady(float(x)):
            assert abs(tr.velocity(float(x))) <= spec.speed_m_s + 1e-12


def test_strokes_reversals_are_where_it_says() -> None:
    spec = StrokeSpec()
    tr = Strokes(spec, seed=9, duration_s=30.0)
    revs = tr.reversals(0.0, 30.0)
    assert len(revs) >= 5
    assert len(revs) == _sign_changes(tr, 0.0, 30.0, 5e-4)
    half = spec.reversal_s / 2
    for r in revs:
        assert tr.velocity(r) == pytest.approx(0.0, abs=1e-12)
        # Full speed in opposite directions just outside the reversal; not steady inside it.
        before, after = tr.velocity(r - half - 1e-3), tr.velocity(r + half + 1e-3)
        assert before == pytest.approx(-after, rel=1e-12)
        assert abs(before) == pytest.approx(spec.speed_m_s)
        assert not tr.is_steady(r)
        # The turning point is the extreme: between 0.6 A and A from the centre.
        assert 0.6 * spec.amplitude_m - 1e-12 <= abs(tr.position(r)) <= spec.amplitude_m + 1e-12


def test_strokes_velocity_is_smooth() -> None:
    spec = StrokeSpec()
    tr = Strokes(spec, seed=1, duration_s=20.0)
    dt = 1e-4
    v = np.array([tr.velocity(float(t)) for t in np.arange(0.0, 20.0, dt)])
    a_max = spec.speed_m_s * math.pi / spec.reversal_s  # peak of the raised-cosine profile
    assert np.max(np.abs(np.diff(v))) <= a_max * dt * 1.001
    assert tr.velocity(0.0) == 0.0 and tr.position(0.0) == 0.0


def test_strokes_schedule_does_not_depend_on_query_order() -> None:
    a = Strokes(StrokeSpec(), seed=6, duration_s=10.0)
    b = Strokes(StrokeSpec(), seed=6, duration_s=10.0)
    far = a.position(95.0)  # forces lazy extension in one jump
    b.sequence(0.0, 0.5, 200)  # extends step by step
    assert b.position(95.0) == far
    assert a.reversals(0.0, 100.0) == b.reversals(0.0, 100.0)


def test_make_trajectory_options() -> None:
    tr = make_trajectory("multisine", 0, 10.0, frequencies_hz=[0.2], weights=[1.0])
    assert isinstance(tr, MultiSine) and tr.spec.frequencies_hz == (0.2,)
    assert isinstance(make_trajectory("strokes", 0, 10.0, speed_m_s=0.1), Strokes)
    with pytest.raises(ValueError, match="unknown trajectory kind"):
        make_trajectory("zigzag", 0, 10.0)
    with pytest.raises(ValueError, match="unknown multisine option"):
        make_trajectory("multisine", 0, 10.0, speed_m_s=0.1)
    with pytest.raises(ValueError):
        MultiSineSpec(amplitude_m=0.29)  # beyond the rail
    with pytest.raises(ValueError):
        MultiSineSpec(frequencies_hz=(0.1, 0.2), weights=(1.0,))
    with pytest.raises(ValueError, match="too large"):
        StrokeSpec(amplitude_m=0.05, speed_m_s=0.3, reversal_s=1.0)
