"""The robot board's firmware as a sans-IO state machine (``docs/device-protocol.md``).

What a real board's microcontroller runs, without its hardware: the lifecycle (UNCONFIGURED →
handshake → INACTIVE → Enable → ACTIVE), the command watchdog, the force and slew limits, the
latched faults and their explicit clear, tare and homing. Time is the board's own clock in whole
microseconds, passed in; the hardware is passed in as a :class:`Sample` each control tick and the
tick returns the force the motor must render. :mod:`devices.serial.board` wraps it round a
simulated plant and person.

(A little over 400 lines on purpose: every rule of the board's safety in one state machine, so
each is read beside the others.)

``violations`` makes the firmware break one of its own rules on purpose, so that a conformance
check can be shown to catch each (:data:`VIOLATIONS` names them).

>>> fw = Firmware()
>>> fw.tick(1000, Sample(0, 0, False, False))  # power-up: unconfigured, zero force, silent
(0.0, None)
>>> [type(m).__name__ for m in fw.receive(Hello(p.PROTOCOL_VERSION), 1500)]
['Info']
>>> force, state = fw.tick(2000, Sample(0, 0, False, False))
>>> force, state.status & p.ST_ACTIVE, state.seq
(0.0, 0, 1)
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from enum import IntEnum
from typing import Final, NamedTuple

from devices.serial import protocol as p
from devices.serial.protocol import (
    Ack,
    ClearFaults,
    Configure,
    DeviceMessage,
    Disable,
    Enable,
    ForceCommand,
    Hello,
    Home,
    HostMessage,
    Info,
    State,
    Tare,
)

#: The control loop's period (µs): 1 kHz, whatever the state rate.
TICK_US: Final = 1000
#: The force limit while activated in homing mode (N): enough to move the carriage to a stop.
HOMING_FORCE_LIMIT_N: Final = 10.0
#: Tare averages this many of the latest sensor samples.
TARE_SAMPLES: Final = 32
#: Bounds Configure accepts for the watchdog's command period (µs).
MIN_COMMAND_PERIOD_US: Final = 100
MAX_COMMAND_PERIOD_US: Final = 100_000
#: The force a firmware with the ``force_at_power_up`` violation renders before any Enable.
POWER_UP_FORCE_N: Final = 3.0

#: Rules the firmware can be told to break (the board adds ``bad_crc``).
VIOLATIONS: Final = frozenset(
    {
        "watchdog_disabled",  # the watchdog never cuts the force
        "no_force_limit",  # commands are not clipped to the force limit
        "no_slew_limit",  # the applied force jumps to the command
        "faults_not_latched",  # faults clear themselves when their condition goes away
        "moves_while_inactive",  # force commands are rendered while INACTIVE
        "force_at_power_up",  # the motor renders POWER_UP_FORCE_N until the first Enable
        "keeps_force_on_unplug",  # a USB disconnect does not zero the force
        "wrong_protocol_version",  # speaks protocol version 2, refuses version 1
    }
)


_TYPE_CODES: Final[dict[type, int]] = {
    Configure: p.T_CONFIGURE,
    Home: p.T_HOME,
    Tare: p.T_TARE,
    ClearFaults: p.T_CLEAR_FAULTS,
}


class Lifecycle(IntEnum):
    UNCONFIGURED = 0
    INACTIVE = 1
    ACTIVE = 2


@dataclass(frozen=True)
class BoardIdentity:
    """What the board says it is in :class:`~devices.serial.protocol.Info` (its nominal values)."""

    device_id: str = "HN-LIN600"
    serial_number: int = 1
    firmware_version: int = (1 << 16) | (0 << 8) | 0
    travel_m: float = 0.60
    #: 4096-line quadrature on a 20 mm pulley: 3.8 µm per count (the simulated robot's encoder).
    encoder_counts_per_m: float = 1.0 / 3.8e-6
    force_limit_n: float = 60.0
    slew_limit_n_per_s: float = 2000.0
    force_sensor_range_n: float = 200.0
    #: The force sensor's ADC: ±adc_full_scale counts span ±force_sensor_range_n.
    adc_full_scale: int = 32767
    over_force_n: float = 150.0
    state_rate_hz: int = 1000
    #: Faster than this the count has jumped (a glitch or a slipping belt), m/s.
    max_speed_m_s: float = 5.0

    @property
    def sensor_n_per_count(self) -> float:
        return self.force_sensor_range_n / self.adc_full_scale


@dataclass(frozen=True)
class WatchdogConfig:
    command_period_us: int = 1000
    #: The watchdog trips after this many command periods without a command.
    watchdog_periods: int = 5


class Sample(NamedTuple):
    """What the firmware reads from the hardware at one control tick."""

    #: The encoder's counter since power-up (the firmware adds its home offset).
    encoder_count: int
    #: The force sensor's ADC reading.
    force_raw: int
    min_stop: bool
    max_stop: bool


class Firmware:
    """One board's firmware. ``receive`` per host message, ``tick`` per 1 ms control tick."""

    def __init__(
        self,
        identity: BoardIdentity | None = None,
        violations: frozenset[str] = frozenset(),
        watchdog: WatchdogConfig | None = None,
    ) -> None:
        unknown = set(violations) - VIOLATIONS - {"bad_crc"}
        if unknown:
            raise ValueError(f"unknown violation(s) {sorted(unknown)}; known: {sorted(VIOLATIONS)}")
        self.identity = identity or BoardIdentity()
        self.violations = frozenset(violations)
        self._default_watchdog = watchdog or WatchdogConfig()
        ident = self.identity
        self.protocol_version = 2 if "wrong_protocol_version" in violations else p.PROTOCOL_VERSION
        self._max_counts_per_tick = (
            ident.max_speed_m_s * ident.encoder_counts_per_m * 1e-6 * TICK_US
        )
        self._ticks_per_state = max(1, round(1_000_000 / TICK_US / ident.state_rate_hz))
        self.lifecycle = Lifecycle.UNCONFIGURED
        self.faults = 0
        #: The force the motor renders now (N).
        self.applied_n = POWER_UP_FORCE_N if "force_at_power_up" in violations else 0.0
        self._homing = False
        self._ever_enabled = False
        self._homed = False
        self._tared = False
        self._home_offset = 0
        self._tare_raw = 0.0
        self._raw_ring = [0] * TARE_SAMPLES
        self._ring_i = 0
        self._last_raw_count: int | None = None
        self._last: Sample | None = None
        self._seq = 0
        self._ticks = 0
        self._cmd_seq = 0
        self._cmd_n = 0.0
        self._cmd_at_us = 0
        self._cut = False  # the watchdog has cut the force; the next command lifts it
        self._configure(self._default_watchdog, ident.force_limit_n, ident.slew_limit_n_per_s)

    # -- host messages ----------------------------------------------------------------------------
    def receive(self, msg: HostMessage, now_us: int) -> list[DeviceMessage]:
        """Handle one host message at board time ``now_us``; the replies to send."""
        if type(msg) is Hello:
            return self._hello(msg)
        if self.lifecycle is Lifecycle.UNCONFIGURED:
            # Before a handshake of our version nothing is interpreted: a host of another
            # version might mean something else by the same bytes.
            return []
        if type(msg) is ForceCommand:
            self._command(msg, now_us)
            return []
        if type(msg) is Enable:
            return [self._enable(msg, now_us)]
        if type(msg) is Disable:
            self._deactivate()
            return [Ack(p.T_DISABLE, p.ACK_OK, 0)]
        if self.lifecycle is Lifecycle.ACTIVE:
            return [Ack(_TYPE_CODES[type(msg)], p.ACK_BAD_STATE, self.status)]
        if type(msg) is Configure:
            return [self._configure_msg(msg)]
        if type(msg) is Home:
            raw = self._last.encoder_count if self._last is not None else 0
            self._home_offset = msg.position_count - raw
            self._homed = True
            return [Ack(p.T_HOME, p.ACK_OK, 0)]
        if type(msg) is Tare:
            self._tare_raw = sum(self._raw_ring) / TARE_SAMPLES
            self._tared = True
            return [Ack(p.T_TARE, p.ACK_OK, 0)]
        if type(msg) is ClearFaults:
            self.faults &= self._present_conditions()
            if self.faults:
                return [Ack(p.T_CLEAR_FAULTS, p.ACK_FAULT, self.faults)]
            return [Ack(p.T_CLEAR_FAULTS, p.ACK_OK, 0)]
        return []

    def _hello(self, msg: Hello) -> list[DeviceMessage]:
        ident = self.identity
        info = Info(
            self.protocol_version,
            0,
            p.CAP_HOMING | p.CAP_TARE | p.CAP_END_STOP_SWITCHES,
            ident.device_id,
            ident.serial_number,
            ident.firmware_version,
            ident.travel_m,
            ident.encoder_counts_per_m,
            ident.force_limit_n,
            ident.slew_limit_n_per_s,
            ident.force_sensor_range_n,
            ident.sensor_n_per_count,
            ident.over_force_n,
            ident.state_rate_hz,
        )
        self._deactivate()
        if msg.protocol_version != self.protocol_version:
            self.lifecycle = Lifecycle.UNCONFIGURED
            return [info, Ack(p.T_HELLO, p.ACK_VERSION, self.protocol_version)]
        # A new host session starts from the hardware's limits, whatever the last one configured.
        self._configure(self._default_watchdog, ident.force_limit_n, ident.slew_limit_n_per_s)
        self.lifecycle = Lifecycle.INACTIVE
        return [info]

    def _command(self, msg: ForceCommand, now_us: int) -> None:
        # Recorded while INACTIVE too, so a host can measure the round trip with the motor off;
        # rendered only while ACTIVE.
        self._cmd_seq = msg.seq
        self._cmd_at_us = now_us
        self._cut = False
        if not math.isfinite(msg.force_n):
            self._cmd_n = 0.0
            self._latch(p.F_BAD_COMMAND)
        else:
            self._cmd_n = msg.force_n

    def _enable(self, msg: Enable, now_us: int) -> Ack:
        if self.lifecycle is Lifecycle.ACTIVE:
            return Ack(p.T_ENABLE, p.ACK_BAD_STATE, self.status)
        if self.faults:
            return Ack(p.T_ENABLE, p.ACK_FAULT, self.faults)
        self.lifecycle = Lifecycle.ACTIVE
        self._ever_enabled = True
        self._homing = bool(msg.flags & p.EN_HOMING)
        # A command from before Enable is never rendered: force starts at zero, and the watchdog
        # counts from now.
        self._cmd_n = 0.0
        self._cmd_at_us = now_us
        self._cut = False
        self.applied_n = 0.0
        return Ack(p.T_ENABLE, p.ACK_OK, 0)

    def _deactivate(self) -> None:
        if self.lifecycle is Lifecycle.ACTIVE:
            self.lifecycle = Lifecycle.INACTIVE
        self._homing = False
        self._cmd_n = 0.0
        if "moves_while_inactive" not in self.violations:
            self.applied_n = 0.0

    def _configure_msg(self, msg: Configure) -> Ack:
        ident = self.identity
        checks = (
            math.isfinite(msg.force_limit_n) and 0.0 < msg.force_limit_n <= ident.force_limit_n,
            math.isfinite(msg.slew_limit_n_per_s)
            and 0.0 < msg.slew_limit_n_per_s <= ident.slew_limit_n_per_s,
            MIN_COMMAND_PERIOD_US <= msg.command_period_us <= MAX_COMMAND_PERIOD_US,
            msg.watchdog_periods >= 1,
        )
        for i, ok in enumerate(checks):
            if not ok:
                return Ack(p.T_CONFIGURE, p.ACK_BAD_VALUE, i + 1)
        wd = WatchdogConfig(msg.command_period_us, msg.watchdog_periods)
        self._configure(wd, msg.force_limit_n, msg.slew_limit_n_per_s)
        return Ack(p.T_CONFIGURE, p.ACK_OK, 0)

    def _configure(self, wd: WatchdogConfig, force_limit_n: float, slew_n_per_s: float) -> None:
        self.force_limit_n = force_limit_n
        self.slew_limit_n_per_s = slew_n_per_s
        self.watchdog_us = wd.command_period_us * wd.watchdog_periods
        self._slew_per_tick = slew_n_per_s * TICK_US * 1e-6

    # -- USB --------------------------------------------------------------------------------------
    def link_lost(self) -> None:
        """USB disconnect (host gone): zero force, back to UNCONFIGURED until a new handshake."""
        if "keeps_force_on_unplug" in self.violations:
            return
        self._deactivate()
        self.applied_n = 0.0
        self.lifecycle = Lifecycle.UNCONFIGURED

    # -- the control tick -------------------------------------------------------------------------
    @property
    def status(self) -> int:
        s = 0
        if self.lifecycle is not Lifecycle.UNCONFIGURED:
            s |= p.ST_CONFIGURED
        if self.lifecycle is Lifecycle.ACTIVE:
            s |= p.ST_ACTIVE
        if self._homing:
            s |= p.ST_HOMING
        if self._cut:
            s |= p.ST_WATCHDOG
        if self._homed:
            s |= p.ST_HOMED
        if self._tared:
            s |= p.ST_TARED
        if self.faults:
            s |= p.ST_FAULT
        last = self._last
        if last is not None:
            if last.min_stop:
                s |= p.ST_AT_MIN_STOP
            if last.max_stop:
                s |= p.ST_AT_MAX_STOP
        return s

    def handle_force_n(self, raw: int) -> float:
        return (raw - self._tare_raw) * self.identity.sensor_n_per_count

    def _present_conditions(self) -> int:
        last = self._last
        if last is None:
            return 0
        bits = 0
        if abs(last.force_raw) >= self.identity.adc_full_scale:
            bits |= p.F_SENSOR_RANGE
        if abs(self.handle_force_n(last.force_raw)) > self.identity.over_force_n:
            bits |= p.F_OVER_FORCE
        return bits

    def _latch(self, bits: int) -> None:
        self.faults |= bits
        if "faults_not_latched" not in self.violations:
            self._deactivate()

    def tick(self, now_us: int, sample: Sample) -> tuple[float, State | None]:
        """One control tick at board time ``now_us``: the motor's force, and the state to send."""
        # Sense: the tare ring, an encoder jump, the sensor's range and over-force, the stops.
        self._raw_ring[self._ring_i] = sample.force_raw
        self._ring_i = (self._ring_i + 1) % TARE_SAMPLES
        last_raw = self._last_raw_count
        self._last_raw_count = sample.encoder_count
        self._last = sample
        new = self._present_conditions()
        if last_raw is not None and (
            abs(sample.encoder_count - last_raw) > self._max_counts_per_tick
        ):
            new |= p.F_ENCODER_JUMP
        active = self.lifecycle is Lifecycle.ACTIVE
        if active and not self._homing and (sample.min_stop or sample.max_stop):
            new |= p.F_END_STOP
        if "faults_not_latched" in self.violations:
            self.faults = new  # what it should never do: forget a fault once it is gone
        elif new:
            self._latch(new)
        active = self.lifecycle is Lifecycle.ACTIVE

        # Act: the watchdog, the limits, the slew.
        clipped = slewed = False
        violations = self.violations
        if active and not self.faults:
            if (
                not self._cut
                and now_us - self._cmd_at_us > self.watchdog_us
                and "watchdog_disabled" not in violations
            ):
                self._cut = True
            if self._cut:
                target = 0.0
                self.applied_n = 0.0  # a cut is immediate, never slewed
            else:
                target = self._cmd_n
                lim = min(self.force_limit_n, HOMING_FORCE_LIMIT_N) if self._homing else None
                lim = self.force_limit_n if lim is None else lim
                if "no_force_limit" not in violations and abs(target) > lim:
                    target = math.copysign(lim, target)
                    clipped = True
        elif "moves_while_inactive" in violations and not self.faults:
            target = self._cmd_n
        elif "force_at_power_up" in violations and not self._ever_enabled:
            target = self.applied_n = POWER_UP_FORCE_N
        else:
            # Inactive, unconfigured or faulted: no force, at once.
            target = self.applied_n = 0.0
        step = target - self.applied_n
        d = self._slew_per_tick
        if "no_slew_limit" not in violations and abs(step) > d:
            self.applied_n += math.copysign(d, step)
            slewed = True
        else:
            self.applied_n = target
        applied = self.applied_n

        # Report, at the state rate, once configured.
        self._ticks += 1
        if self.lifecycle is Lifecycle.UNCONFIGURED or self._ticks % self._ticks_per_state:
            return applied, None
        self._seq = (self._seq + 1) & 0xFFFFFFFF
        status = self.status
        if clipped:
            status |= p.ST_FORCE_CLIPPED
        if slewed:
            status |= p.ST_SLEW_LIMITED
        age = now_us - self._cmd_at_us if self._cmd_seq else 0
        state = State(
            self._seq,
            now_us & 0xFFFFFFFF,
            sample.encoder_count + self._home_offset,
            sample.force_raw,
            self.handle_force_n(sample.force_raw),
            applied,
            self._cmd_seq,
            min(max(age, 0), 0xFFFF),
            status,
            self.faults,
        )
        return applied, state
