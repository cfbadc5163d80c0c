"""The safety layer between the haptic world and the motor (docs/design.md §7).

Every motor command goes through :meth:`SafetyLayer.filter`: non-finite values become zero and
raise a fault, the force is clipped to the device limit, and its rate of change is limited so a
patient's arm never meets a force step. ``stop()`` (the dashboard's STOP) zeroes the motor at
once and latches; ``link_lost()`` fades the output to zero within ``link_fade_s`` (≤ 100 ms).
Stale *remote* terms are faded upstream, per partner, by :class:`RemoteFade`.
"""

from __future__ import annotations

import math
from enum import IntFlag
from typing import Final

from devices.interface import DeviceLimits, DeviceReading, HapticDevice


class Flag(IntFlag):
    NONE = 0
    CLIPPED = 1
    SLEWED = 2
    STOPPED = 4
    LINK_LOST = 8
    STALE_REMOTE = 16
    FAULT = 32


def smoothstep(u: float) -> float:
    """C¹ ramp on [0, 1]: zero slope at both ends, so a fade never starts or ends with a kink."""
    if u <= 0.0:
        return 0.0
    if u >= 1.0:
        return 1.0
    return u * u * (3.0 - 2.0 * u)


# The flags as plain ints for the 1 kHz path: arithmetic on an ``IntFlag`` goes through the enum
# machinery (several µs a tick on a small PC, more than the filter itself); the bits are the same.
_CLIPPED: Final = int(Flag.CLIPPED)
_SLEWED: Final = int(Flag.SLEWED)
_STOPPED: Final = int(Flag.STOPPED)
_LINK_LOST: Final = int(Flag.LINK_LOST)
_FAULT: Final = int(Flag.FAULT)
#: What a command carries over from the last tick: the states, not the per-command events.
_KEPT: Final = int(Flag.STOPPED | Flag.LINK_LOST | Flag.STALE_REMOTE)


class SafetyLayer:
    def __init__(
        self, limits: DeviceLimits, dt_s: float = 0.001, link_fade_s: float = 0.08
    ) -> None:
        if not 0.0 < link_fade_s <= 0.1:
            raise ValueError(
                "link_fade_s must be in (0, 0.1] s: a lost link must be safe in 100 ms"
            )
        self.limits = limits
        self.dt_s = dt_s
        self.link_fade_s = link_fade_s
        self.output_n = 0.0
        #: ``Flag`` bits, held as a plain int (``Flag(layer.flags)`` names them).
        self.flags: int = 0
        #: True from :meth:`stop` until :meth:`reset`, and changed only by them. A plain
        #: attribute rather than a read-only property: the loop's recorder reads it every 1 ms
        #: tick, and a property read is a Python call.
        self.stopped = False
        self._link_gain = 1.0
        self._link_ok = True
        self.clipped_ticks = 0
        self.faults = 0
        # Per-tick constants of :meth:`filter`, computed once (the same numbers).
        self._fmax = limits.max_force_n
        self._gain_step = dt_s / link_fade_s
        self._max_delta = limits.max_force_rate_n_per_s * dt_s

    def stop(self) -> None:
        """Emergency stop: the motor is off from the next command on, until :meth:`reset`."""
        self.stopped = True
        self.output_n = 0.0
        self.flags |= _STOPPED

    def reset(self) -> None:
        """Re-arm after a STOP (a therapist's deliberate action). The output restarts from 0."""
        self.stopped = False
        self.output_n = 0.0
        self.flags &= ~_STOPPED

    def link_lost(self) -> None:
        self._link_ok = False
        self.flags |= _LINK_LOST

    def link_restored(self) -> None:
        self._link_ok = True
        self.flags &= ~_LINK_LOST

    def filter(self, force_n: float) -> float:
        """Return the force to command this tick."""
        if self.stopped:
            self.output_n = 0.0
            return 0.0
        flags = self.flags & _KEPT
        if not math.isfinite(force_n):
            # A NaN from anywhere upstream must never reach the motor.
            self.faults += 1
            flags |= _FAULT
            force_n = 0.0
        fmax = self._fmax
        if force_n > fmax:
            force_n = fmax
            flags |= _CLIPPED
        elif force_n < -fmax:
            force_n = -fmax
            flags |= _CLIPPED
        # The link fade multiplies the request; going down it is a ramp, not a step.
        if self._link_ok:
            gain = self._link_gain + self._gain_step
            if gain > 1.0:
                gain = 1.0
        else:
            gain = self._link_gain - self._gain_step
            if gain < 0.0:
                gain = 0.0
        self._link_gain = gain
        if gain < 1.0:  # at full gain the factor is exactly 1
            force_n *= smoothstep(gain)
        max_delta = self._max_delta
        output = self.output_n
        delta = force_n - output
        if delta > max_delta:
            force_n = output + max_delta
            flags |= _SLEWED
        elif delta < -max_delta:
            force_n = output - max_delta
            flags |= _SLEWED
        if flags & _CLIPPED:
            self.clipped_ticks += 1
        self.flags = flags
        self.output_n = force_n
        return force_n


def delay_gain(delay_s: float, full_until_s: float = 0.05) -> float:
    """Scale of the remote couplings (eq. 1 for P_ji, eq. 3) for a measured one-way delay.

    Up to ``full_until_s`` — the paper's largest tested delay, 50 ms — the couplings keep the
    paper's gains. Beyond it they fall as (d₀/t_d)²: a delayed spring-damper is not passive, and
    with the default gains a 2-user room with relaxed arms limit-cycles at 100 ms (NMP) and a
    CVMP room needs the remote gains at ≤ 0.35 there (see ``tests/test_headless.py``). So a
    long link degrades toward solo haptics instead of shaking a patient's arm.
    """
    if delay_s <= full_until_s:
        return 1.0
    r = full_until_s / delay_s
    return r * r


class RemoteFade:
    """Per-partner weight in [0, 1] that fades a remote term out when its data go stale.

    Stale means no packet for more than ``stale_after_s`` (100 ms, docs/design.md §7). The weight
    then ramps to zero over ``fade_s`` through a smoothstep, so the local user drifts into solo
    haptics without a force step; it ramps back in the same way when packets return.
    """

    def __init__(
        self, stale_after_s: float = 0.1, fade_s: float = 0.25, dt_s: float = 0.001
    ) -> None:
        self.stale_after_s = stale_after_s
        self._step = dt_s / fade_s
        self._u = 0.0
        self.last_rx_s = -math.inf
        self.fade_outs = 0
        self._live = False

    def mark_received(self, t_s: float) -> None:
        self.last_rx_s = t_s

    def update(self, t_s: float) -> float:
        live = t_s - self.last_rx_s <= self.stale_after_s
        u = self._u
        if live:
            if u >= 1.0 and self._live:
                return 1.0  # settled at full weight: nothing to change (most ticks)
            if u < 1.0:
                u += self._step
                if u > 1.0:
                    u = 1.0
        else:
            if self._live:
                self.fade_outs += 1
            if u > 0.0:
                u -= self._step
                if u < 0.0:
                    u = 0.0
        self._u = u
        self._live = live
        # smoothstep(u), written out: this runs per partner on every 1 ms tick.
        if u >= 1.0:
            return 1.0
        if u <= 0.0:
            return 0.0
        return u * u * (3.0 - 2.0 * u)

    @property
    def stale(self) -> bool:
        return not self._live


class WallClockSlew:
    """A device whose commands are slew-limited in wall-clock time, as the 1 kHz loop drives it.

    :class:`SafetyLayer` limits the change per tick, which is the right rate only while ticks
    run on time. After a stall the agent's loop replays the missed ticks back to back (the
    ride-through catch-up of ``devices/agent/schedule.py``): each of them may change the
    command by a tick's worth, and on a real motor a burst of 20 such commands would land within a
    fraction of a millisecond — 20 times the limit. Here each command may differ from the last one
    sent by at most ``max_force_rate × min(wall time since it, one period)`` (docs/design.md §7),
    whatever the ticks say: never faster than the limit, and never a step after a hold (a stall
    holds the old command on the motor; the first command after it still moves by one period's
    worth only). The loop sets :attr:`now_s` before each tick. Disabling passes through at once
    (zero force is never slew-limited) and the ramp restarts from zero.
    """

    def __init__(self, device: HapticDevice, now_s: float, period_s: float = 0.001) -> None:
        self.device = device
        self.now_s = now_s
        self.sent_n = 0.0
        self._sent_s = now_s
        self._rate = device.limits.max_force_rate_n_per_s
        self._period_s = period_s
        #: Commands the wall-clock limit changed (a tick in a catch-up burst, or a clock step).
        self.limited = 0

    @property
    def limits(self) -> DeviceLimits:
        return self.device.limits

    @property
    def enabled(self) -> bool:
        return self.device.enabled

    def read(self) -> DeviceReading:
        return self.device.read()

    def command_force(self, force_n: float) -> None:
        now = self.now_s
        elapsed = now - self._sent_s
        if elapsed > self._period_s:
            elapsed = self._period_s
        elif elapsed < 0.0:
            elapsed = 0.0
        # A hair over one tick's worth, so that on-time ticks (already limited per tick by the
        # safety layer, in floats that may round the other way) pass bit for bit.
        room = self._rate * elapsed * (1.0 + 1e-9) + 1e-12
        last = self.sent_n
        if force_n > last + room:
            force_n = last + room
            self.limited += 1
        elif force_n < last - room:
            force_n = last - room
            self.limited += 1
        self.sent_n = force_n
        self._sent_s = now
        self.device.command_force(force_n)

    def enable(self) -> None:
        self.device.enable()

    def disable(self) -> None:
        self.sent_n = 0.0
        self._sent_s = self.now_s
        self.device.disable()
