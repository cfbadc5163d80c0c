"""The safety layer: clipping, slew limiting, NaN, STOP, lost link, stale remote fade."""

from __future__ import annotations

import itertools
import math

import pytest

from devices.interface import DeviceLimits, DeviceReading
from devices.safety import Flag, RemoteFade, SafetyLayer, WallClockSlew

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


class _Motor:
    """A stand-in device that remembers every command it was sent."""

    def __init__(self) -> None:
        self.limits = LIMITS
        self.enabled = True
        self.sent: list[float] = []

    def read(self) -> DeviceReading:
        return DeviceReading(0.0, 0.0, 0.0, 0.0)

    def command_force(self, force_n: float) -> None:
        self.sent.append(force_n if self.enabled else 0.0)

    def enable(self) -> None:
        self.enabled = True

    def disable(self) -> None:
        self.enabled = False
        self.sent.append(0.0)


def test_on_time_ticks_pass_the_wall_clock_slew_limit_bit_for_bit():
    motor = _Motor()
    guard = WallClockSlew(motor, now_s=10.0)
    layer = SafetyLayer(LIMITS)
    wanted = []
    for k in range(1, 200):
        guard.now_s = 10.0 + k * 0.001  # each tick on its deadline
        f = layer.filter(35.0 * math.sin(k / 7.0) + (30.0 if k % 50 < 25 else -30.0))
        wanted.append(f)
        guard.command_force(f)
    assert motor.sent == wanted
    assert guard.limited == 0


def test_ticks_replayed_after_a_stall_never_step_the_motor_faster_than_the_limit():
    # A 20-ms stall: the loop wakes and replays 20 ticks within 0.2 ms of wall time. The safety
    # layer lets each change the command by a tick's worth (2 N); the motor may change by
    # 2000 N/s of wall time only.
    motor = _Motor()
    guard = WallClockSlew(motor, now_s=0.0)
    layer = SafetyLayer(LIMITS)
    times = [0.001 * k for k in range(1, 11)]  # on time, at rest
    times += [0.030 + 0.00001 * k for k in range(20)]  # the burst after the stall
    times += [0.031 + 0.001 * k for k in range(30)]  # on time again
    for t in times:
        guard.now_s = t
        guard.command_force(layer.filter(0.0 if t < 0.02 else 30.0))
    walls = [0.0, *times]
    sent = [0.0, *motor.sent]
    for i in range(1, len(sent)):
        # Never faster than the limit, and after the 20-ms hold no step: one period's worth.
        dt = min(walls[i] - walls[i - 1], 0.001)
        assert abs(sent[i] - sent[i - 1]) <= 2000.0 * dt * (1 + 1e-6) + 1e-9, i
    assert guard.limited > 0  # the burst was held back...
    burst = motor.sent[10:30]
    assert max(burst) <= 2.0 + 2000.0 * (times[29] - times[10]) + 1e-6  # ...to the wall rate
    assert motor.sent[-1] == pytest.approx(30.0)  # and caught up with the command afterwards


def test_disabling_through_the_guard_is_zero_at_once():
    motor = _Motor()
    guard = WallClockSlew(motor, now_s=0.0)
    for k in range(1, 20):
        guard.now_s = 0.001 * k
        guard.command_force(2.0 * k)
    assert motor.sent[-1] == pytest.approx(38.0)
    guard.disable()  # STOP: no ramp down
    assert motor.sent[-1] == 0.0 and guard.sent_n == 0.0 and not guard.enabled
