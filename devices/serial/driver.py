"""The agent's driver for a real robot board on a serial port: ``--device serial:/dev/ttyACM0``.

:class:`SerialDriver` is a :class:`~devices.agent.driver.DeviceDriver` and its
:class:`SerialDevice` a :class:`~devices.interface.HapticDevice`, over the board protocol of
``docs/device-protocol.md`` (the session logic is the sans-IO :class:`~devices.serial.host.
BoardHost`; this module is its I/O shell: the port, the clock, the calibration file).

I/O without blocking the 1 kHz deadline: no reader thread. Each tick's ``read()`` drains the port
with non-blocking ``os.read`` calls and decodes what came (about one 39-byte state per tick), and
``command_force`` writes one 13-byte frame; nothing waits. Measured on this project's 2-core VM
while other work loaded it (load average ~5.7), against the pty emulator: read + command cost a
median of ~110 µs a tick (os.read ~20, decode ~26, os.write ~34, the session logic the rest),
within the ~500 µs a tick may spend. A reader thread would do the same reading and decoding, on
the same GIL: each time a frame arrived (1 kHz) it would contend with the loop's thread, and a
thread that wants the GIL back may wait up to the interpreter's 5 ms switch interval — a late
tick, at a moment the loop does not choose. The in-loop drain costs the same work at a known
point of the tick. Only :meth:`SerialDriver.prepare` waits, for the handshake and the Enable's
answer, during the countdown before game time 0.

Safety, on top of the host's safety layer (the loop's clip and wall-clock slew guard stay in front
of this device; the board's limits and watchdog are a second layer behind it):

* A session opens only with a board of this protocol version whose frames pass their CRC, and
  whose serial number has a valid calibration file (``haptinet device calibrate PORT`` writes
  it) and whose encoder has been homed since power-up; otherwise the motor is never enabled and
  the reason is said in one sentence (``serial:PATH,uncalibrated`` reads such a board with its
  motor off).
* Stale states (none for ``stale_after_s``, 5 state periods) fade the force to zero over
  ``fade_s`` as a lost link does; after ``disable_after_s`` the board is disabled, and it comes
  back (Enable, then the fade in from zero) when fresh states return.
* A lost port (cable out) is zero force at once — the board zeroes its motor on a disconnect, and
  nothing more is sent — and the port is reopened every ``reopen_s`` at the same path (an
  emulator's ``--link`` follows its replug); the new session must be the same board.
* Latched board faults switch the motor off and keep it off (:attr:`Flag.FAULT`) until a person
  clears them (``serial:PATH,clear_faults`` at start).

Why one module of ~435 lines (a tenth of it this docstring): it is one I/O shell around one
session, and the safety rules above are each a few lines of :class:`SerialDriver` that read the
same port, clock and host; split up, each rule would be half here and half in another file.
"""

from __future__ import annotations

import math
import sys
import time
from collections.abc import Callable

from devices.agent.device_spec import DeviceSpec
from devices.agent.trial_setup import TrialSetup
from devices.interface import DeviceLimits, DeviceReading, HardwareId
from devices.safety import Flag, smoothstep
from devices.serial import protocol as p
from devices.serial.board_model import (
    CalibrationLike,
    CalibrationLoader,
    StateReader,
    admit,
    load_board_calibration,
    nominal_model,
)
from devices.serial.board_model import CalibrationMissing as CalibrationMissing
from devices.serial.friction import FrictionCompensation
from devices.serial.host import BoardHost, HostConfig, Phase
from devices.serial.port import Port, PortGone, SerialPort

Clock = Callable[[], float]
Warn = Callable[[str], None]


def _stderr(text: str) -> None:
    print(f"haptinet-agent: {text}", file=sys.stderr, flush=True)


class SerialDevice:
    """The board as the terminal sees it: readings in SI units, forces out (HapticDevice)."""

    def __init__(self, driver: SerialDriver) -> None:
        self._d = driver

    @property
    def limits(self) -> DeviceLimits:
        return self._d.limits

    @property
    def enabled(self) -> bool:
        return self._d.motor_on

    def read(self) -> DeviceReading:
        return self._d.read()

    def command_force(self, force_n: float) -> None:
        self._d.command_force(force_n)

    def enable(self) -> None:
        self._d.arm()

    def disable(self) -> None:
        self._d.disarm()


class SerialDriver:
    def __init__(
        self,
        spec: DeviceSpec,
        *,
        open_port: Callable[[], Port] | None = None,
        clock: Clock = time.monotonic,
        sleep: Callable[[float], None] = time.sleep,
        calibration: CalibrationLoader | None = None,
        warn: Warn | None = None,
        host_config: HostConfig | None = None,
        stale_after_s: float = 0.005,
        fade_s: float = 0.05,
        disable_after_s: float = 0.1,
        reopen_s: float = 0.1,
        connect_timeout_s: float = 2.0,
    ) -> None:
        self.spec = spec
        self._open_port = open_port or (lambda: SerialPort(spec.path, spec.baud))
        self._clock = clock
        self._sleep = sleep
        self._load_calibration = calibration or load_board_calibration
        self._warn = warn or _stderr
        self.host = BoardHost(host_config or HostConfig(), port_name=spec.path)
        self.stale_after_s = stale_after_s
        self.fade_s = fade_s
        self.disable_after_s = disable_after_s
        self.reopen_s = reopen_s
        self.connect_timeout_s = connect_timeout_s
        self.device = SerialDevice(self)
        self.port: Port | None = None
        self._next_open_s = -math.inf
        self._port_warned = False
        #: ``home`` asked for and not done yet.
        self._home_pending = spec.home
        #: The port was lost and the board has not passed the gate again since.
        self._reconnecting = False
        #: A person asked to clear the board's latched faults (once, at start).
        if spec.clear_faults:
            self.host.clear_faults()
        #: Why this board is never driven (protocol, calibration, another board), once known.
        self.refusal: str | None = None
        self.calibration: CalibrationLike | None = None
        #: The belt friction the host adds back to trial commands (from the calibration).
        self.friction: FrictionCompensation | None = None
        self._calibration_for: int | None = None
        self._uncalibrated_said = False
        self.limits = DeviceLimits()
        self._reader: StateReader | None = None
        #: The operator's intent: motor on (prepare/enable) or off (disable, STOP, shutdown).
        self.armed = False
        self._gain_u = 0.0  # the stale-data fade, 0..1 (smoothstep applied)
        self._last_cmd_s: float | None = None
        self._reading = DeviceReading(0.0, 0.0, 0.0, 0.0)
        self._last_state: object = None
        self.commands_sent = 0
        self.fades = 0

    # -- what the loop calls ----------------------------------------------------------------------
    def prepare(self, setup: TrialSetup) -> SerialDevice:
        """Connect (if not yet), check the board may be driven, arm it; raises ValueError why not.

        The handle is wherever the person holds it: a real robot is not placed by software.
        """
        if self._reconnecting and self.refusal is None:
            # This board was driven before and its port is gone (or reopening) now: the trial
            # starts with the motor off, and it comes on when the board is back; the loop is not
            # held up waiting for a cable.
            self.armed = self.calibration is not None
            return self.device
        self._wait(lambda: self._checked or self.refusal is not None, self.connect_timeout_s)
        if self.refusal is not None:
            raise ValueError(self.refusal)
        if not self._checked:
            raise ValueError(
                f"no answer from a HaptiNet board on {self.spec.path} within "
                f"{self.connect_timeout_s:g} s: is the board powered and connected, and is it "
                "the right port (ls /dev/ttyACM* /dev/ttyUSB*)? The motor was not enabled"
            )
        if self.calibration is None:
            # ``uncalibrated``: the board is read, its motor stays off (nothing moves).
            self.armed = False
            self.host.want_active = False
            return self.device
        self.arm()
        # On, or refused for a latched fault (after the person's clear, if one was asked for).
        self._wait(
            lambda: self.motor_on or (bool(self.host.faults) and not self.host.clearing), 0.5
        )
        return self.device

    def advance(self, t_game_s: float, box_x_m: float) -> None:
        # A real robot's physics happens by itself; its states are read at the next tick.
        pass

    def hold(self) -> None:
        """Between trials: zero force, with the board's watchdog fed (the motor stays armed)."""
        self._service()
        if self.armed:
            self.command_force(0.0)

    def shutdown(self) -> None:
        self.disarm()
        port = self.port
        if port is not None:
            self._flush()
            port.wait(0.002)  # let the Disable leave before the port closes (a disconnect too)
            port.close()
            self.port = None
            self.host.port_lost()
        self._next_open_s = -math.inf  # a later prepare() opens it again at once

    @property
    def _checked(self) -> bool:
        """A session is open and the board passed (or, ``uncalibrated``, was let through) the
        calibration gate."""
        info = self.host.info
        return self.host.ready and info is not None and self._calibration_for == info.serial_number

    # -- the device -------------------------------------------------------------------------------
    @property
    def motor_on(self) -> bool:
        host = self.host
        return self.armed and self.port is not None and host.board_active and not host.faults

    def arm(self) -> None:
        if self.calibration is None or self.refusal is not None:
            return
        self.armed = True
        self.host.want_active = True
        self._service()

    def disarm(self) -> None:
        """Motor off now: a Disable goes out at once, and nothing is rendered after it."""
        self.armed = False
        self._gain_u = 0.0
        self.host.disable_now()
        self._flush()

    def read(self) -> DeviceReading:
        self._service()
        return self._latest()

    def _latest(self) -> DeviceReading:
        """The reading of the newest state the host holds (no I/O)."""
        st = self.host.state
        reader = self._reader
        if st is not None and st is not self._last_state and reader is not None:
            self._last_state = st
            self._reading = reader.reading(st)
        return self._reading

    def command_force(self, force_n: float) -> None:
        """The terminal's command (after its safety layer), with the belt friction added back
        (:mod:`devices.serial.friction`), as a drive's firmware would: whenever the motor
        renders, so zero force feels like a free handle."""
        if not self.armed or self.port is None or not self.host.ready:
            return
        now = self._clock()
        last = self._last_cmd_s
        dt = 0.001 if last is None else min(max(now - last, 0.0), 0.001)
        self._last_cmd_s = now
        stale_s = now - self.host.state_rx_s
        u = self._gain_u
        if stale_s > self.stale_after_s:
            if u == 1.0:
                self.fades += 1
            u = max(0.0, u - dt / self.fade_s)
        else:
            u = min(1.0, u + dt / self.fade_s)
        self._gain_u = u
        if not math.isfinite(force_n):
            force_n = 0.0
        friction = self.friction
        if friction is not None:
            # Before the fade and the clip: a stale board fades it too, and the sum stays
            # within the board's limit.
            force_n += friction.force_n(self._latest().velocity_m_s)
        fmax = self.limits.max_force_n
        force_n = max(-fmax, min(fmax, force_n))
        if u < 1.0:
            force_n *= smoothstep(u)
        self.host.command(force_n)
        self.commands_sent += 1
        self._flush()

    # -- flags and figures for the report ---------------------------------------------------------
    def hardware(self) -> HardwareId | None:
        """The board that passed the gate: its model, serial number, firmware, and the date of
        the calibration loaded for it ("" when read ``uncalibrated``); None before that."""
        info = self.host.first_info
        if info is None or self._calibration_for != info.serial_number:
            return None
        cal = self.calibration
        return HardwareId(
            info.device_id,
            str(info.serial_number),
            info.firmware_text(),
            cal.created if cal is not None else "",
        )

    def device_flags(self) -> int:
        """:class:`Flag` bits the board's side adds to the terminal's: FAULT, LINK_LOST."""
        flags = 0
        host = self.host
        if host.faults or self.refusal is not None:
            flags |= Flag.FAULT
        if self.port is None or not host.ready or self._stale_s() > self.stale_after_s:
            flags |= Flag.LINK_LOST
        return int(flags)

    def _stale_s(self) -> float:
        return self._clock() - self.host.state_rx_s

    def counts(self) -> dict[str, int]:
        """Frames and events counted so far (for ``report`` and the tests)."""
        c = self.host.counters
        st = self.host.decoder.stats
        return {
            "states": c.states,
            "states_lost": c.states_lost,
            "states_out_of_order": c.states_out_of_order,
            "frames_corrupt": self.host.corrupt_frames,
            "bad_crc": st.bad_crc,
            "watchdog_trips": c.watchdog_trips,
            "ports_lost": c.ports_lost,
            "sessions": c.sessions,
            "fades": self.fades,
            "commands_sent": self.commands_sent,
        }

    # -- the I/O shell ----------------------------------------------------------------------------
    def _service(self) -> None:
        """Drain the port, run the session's state machine, send what it asks; never waits."""
        host = self.host
        now = self._clock()
        port = self.port
        if port is None:
            if host.phase is Phase.REFUSED or now < self._next_open_s:
                return
            self._next_open_s = now + self.reopen_s
            try:
                port = self.port = self._open_port()
            except PortGone as exc:
                if not self._port_warned:
                    self._warn(f"{exc}; trying again every {self.reopen_s:g} s")
                    self._port_warned = True
                return
            if self._port_warned:
                self._warn(f"the board's port {self.spec.path} is back: opening a new session")
            self._port_warned = False
            host.opened(now)
            # A new session: its readings' time and the velocity estimate start again, and the
            # gate is passed again (a board that lost power on the unplug is no longer homed).
            self._calibration_for = None
            self._last_state = None
            if self._reader is not None:
                self._reader.restart()
        try:
            data = port.read()
        except PortGone as exc:
            self._lost(str(exc))
            return
        if data:
            host.feed(now, data)
        info, st = host.info, host.state
        # The gate, once per board, as soon as a state says whether it is homed.
        if host.ready and info is not None and st is not None:  # noqa: SIM102
            if self._calibration_for != info.serial_number:
                self._admit(info, st)
        # Long-stale states: the board is asked to disable; it is enabled again once they return.
        long_stale = now - host.state_rx_s > self.disable_after_s and host.state is not None
        host.want_active = self.armed and not long_stale
        host.poll(now)
        for text in host.take_events():
            self._warn(text)
        if host.refusal is not None and self.refusal is None:
            self.refusal = host.refusal
            self.armed = False
        self._flush()

    def _flush(self) -> None:
        port = self.port
        out = self.host.take_output()
        if port is None or not out:
            return
        try:
            if not port.write(out):
                self.host.counters.writes_dropped += 1
        except PortGone as exc:
            self._lost(str(exc))

    def _lost(self, why: str) -> None:
        port = self.port
        self.port = None
        if port is not None:
            port.close()
        self._gain_u = 0.0
        self.host.port_lost()
        self._reconnecting = True
        self._next_open_s = self._clock() + self.reopen_s
        self._port_warned = True
        self._warn(
            f"lost the board's port ({why}): its motor is off (the board zeroes it on a "
            f"disconnect); reopening {self.spec.path} every {self.reopen_s:g} s"
        )

    def _admit(self, info: p.Info, state: p.State) -> None:
        """The calibration gate, once per board (:func:`~devices.serial.board_model.admit`)."""
        self._calibration_for = info.serial_number
        self._reconnecting = False
        spec = self.spec
        got = admit(
            info, state, spec.path, spec.uncalibrated, self._load_calibration, self._home_pending
        )
        if got.refusal is not None:
            self._refuse(got.refusal)
            return
        if got.note is not None and not self._uncalibrated_said:
            self._warn(got.note)
            self._uncalibrated_said = True
        if got.home_count is not None:
            self.host.requests.append(p.Home(got.home_count))
            self._home_pending = False  # once: a reconnect must not re-home wherever it is
        model = got.model or nominal_model(info)
        self.calibration = cal = got.calibration
        self.friction = (
            FrictionCompensation(cal.coulomb_n, cal.viscous_n_s_m, spec.friction)
            if cal is not None and spec.friction > 0.0
            else None
        )
        self.limits = model.limits
        self._reader = StateReader(model)

    def _refuse(self, why: str) -> None:
        self.refusal = why
        self.armed = False
        self.calibration = None
        self.friction = None
        self.host.disable_now()
        self._warn(why)

    def _wait(self, done: Callable[[], bool], timeout_s: float) -> None:
        deadline = self._clock() + timeout_s
        while True:
            self._service()
            if done() or self._clock() >= deadline:
                return
            port = self.port
            if port is not None:
                port.wait(0.001)
            else:
                # No port yet: reopening is due every ``reopen_s``.
                self._sleep(min(0.01, self.reopen_s))
