"""The safety layer: clipping, slew limiting, NaN, STOP, lost link, stale remote fade."""

from __future__ import annotations

import itertools
import math

import pytest

from devices.interface import DeviceLimits
from devices.safety import Flag, RemoteFade, SafetyLayer

LIMITS = DeviceLimits(max_force_n=40.0, max_force_rate_n_per_s=2000.0)


def test_force_is_clipped_to_the_device_limit():
    s = SafetyLayer(LIMITS)
    out = [s.filter(500.0) for _ in range(100)]
    assert max(out) == pytest.approx(40.0)
    assert s.flags & Flag.CLIPPED
    out = [s.filter(-500.0) for _ in range(100)]
    assert min(out) == pytest.approx(-40.0)


def test_force_rate_is_limited_so_a_step_becomes_a_ramp():
    s = SafetyLayer(LIMITS)
    out = [s.filter(30.0) for _ in range(30)]
    steps = [b - a for a, b in zip([0.0, *out], out, strict=False)]
    assert max(steps) <= 2000.0 * 0.001 + 1e-12
    assert out[0] == pytest.approx(2.0)
    assert out[-1] == pytest.approx(30.0)


@pytest.mark.parametrize("bad", [math.nan, math.inf, -math.inf])
def test_non_finite_command_never_reaches_the_motor(bad):
    s = SafetyLayer(LIMITS)
    for _ in range(10):
        s.filter(10.0)
    out = s.filter(bad)
    assert math.isfinite(out)
    assert out < 10.0
    assert s.faults == 1 and s.flags & Flag.FAULT


def test_stop_zeroes_the_output_at_once_and_latches():
    s = SafetyLayer(LIMITS)
    for _ in range(20):
        s.filter(20.0)
    s.stop()
    assert s.filter(20.0) == 0.0
    assert all(s.filter(20.0) == 0.0 for _ in range(100))
    s.reset()
    assert 0.0 < s.filter(20.0) <= 2.0  # re-armed, and ramps from zero


def test_lost_link_fades_to_zero_within_100_ms_without_a_step():
    s = SafetyLayer(LIMITS)
    for _ in range(50):
        s.filter(20.0)
    s.link_lost()
    out = [s.filter(20.0) for _ in range(100)]
    assert out[-1] == 0.0
    first_zero = next(i for i, f in enumerate(out) if f == 0.0)
    assert first_zero <= 100
    steps = [abs(b - a) for a, b in zip([20.0, *out], out, strict=False)]
    assert max(steps) <= 2.0 + 1e-9


def test_remote_fade_goes_smoothly_to_zero_after_100_ms_of_silence():
    fade = RemoteFade(stale_after_s=0.1, fade_s=0.25)
    weights = []
    for k in range(1000):
        t = k * 0.001
        if t < 0.3:
            fade.mark_received(t)
        weights.append(fade.update(t))
    assert weights[299] == pytest.approx(1.0)
    # Still full weight for the first 100 ms of silence …
    assert weights[395] == pytest.approx(1.0)
    # … then fading, never in a step, and gone 250 ms later.
    assert weights[420] < 1.0
    assert weights[660] == 0.0
    steps = [abs(b - a) for a, b in itertools.pairwise(weights)]
    assert max(steps) < 0.007
    assert fade.fade_outs == 1


def test_remote_fade_comes_back_when_packets_return():
    fade = RemoteFade()
    for k in range(600):
        fade.update(k * 0.001)
    assert fade.update(0.6) == 0.0
    for k in range(600, 1000):
        fade.mark_received(k * 0.001)
        w = fade.update(k * 0.001)
    assert w == pytest.approx(1.0)


def test_link_fade_longer_than_100_ms_is_refused():
    with pytest.raises(ValueError, match="100 ms"):
        SafetyLayer(LIMITS, link_fade_s=0.2)
