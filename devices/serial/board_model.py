"""Which boards the agent may drive, and what their states mean in SI units. Pure but for the
calibration file the loader reads.

* :func:`admit` is the calibration gate: a board is driven only with a valid calibration for its
  very serial number and model (``haptinet device calibrate PORT`` writes it,
  :mod:`devices.serial.calibration` reads it) and an encoder homed since power-up; otherwise a
  sentence says why and which command fixes it. ``uncalibrated`` lets such a board be read on
  the nominal values of its Info, its motor never enabled.
* :class:`StateReader` turns states into :class:`~devices.interface.DeviceReading`: metres from
  the middle of the travel (the calibration homes count 0 there), the velocity from successive
  states on the board's own clock, the handle force by the calibration's sensor model.
"""

from __future__ import annotations

import importlib
import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import Final, Protocol

from devices.interface import DeviceLimits, DeviceReading
from devices.serial import protocol as p

#: The velocity estimate's low-pass cutoff (Hz): the simulated robot's, so the terminal's damping
#: sees the same noise on both.
VELOCITY_CUTOFF_HZ: Final = 80.0


class CalibrationLike(Protocol):
    """What the driver reads of a calibration (``devices.serial.calibration.Calibration``)."""

    @property
    def serial_number(self) -> str: ...
    @property
    def device_id(self) -> str: ...
    @property
    def created(self) -> str: ...
    @property
    def travel_m(self) -> float: ...
    @property
    def counts_per_m(self) -> float: ...
    @property
    def force_offset_n(self) -> float: ...
    @property
    def force_gain(self) -> float: ...
    @property
    def coulomb_n(self) -> float: ...
    @property
    def viscous_n_s_m(self) -> float: ...


class CalibrationMissing(ValueError):
    """No valid calibration for a board; the text is a sentence for the operator."""


CalibrationLoader = Callable[[str], CalibrationLike]


def load_board_calibration(serial_number: str) -> CalibrationLike:
    """``devices.serial.calibration.load_calibration``; its CalibrationError as CalibrationMissing.

    Imported by name at run time: the calibration module belongs to the commissioning tools (its
    directory: ``~/.config/haptinet/calibration/``, or ``HAPTINET_CALIBRATION_DIR``).
    """
    try:
        mod = importlib.import_module("devices.serial.calibration")
    except ImportError:
        raise CalibrationMissing("this installation has no calibration support") from None
    error: type[Exception] = mod.CalibrationError
    try:
        cal: CalibrationLike = mod.load_calibration(serial_number)
    except error as exc:
        raise CalibrationMissing(str(exc)) from None
    return cal


@dataclass(frozen=True)
class BoardModel:
    """How one board's states map to SI units, and the limits its safety layer enforces."""

    limits: DeviceLimits
    counts_per_m: float
    #: Handle force = (force_raw · n_per_count − offset_n) / gain; None: the board's own newtons.
    n_per_count: float | None = None
    offset_n: float = 0.0
    gain: float = 1.0


@dataclass(frozen=True)
class Admission:
    #: The calibration the board runs with (None: not driven; its motor stays off).
    calibration: CalibrationLike | None
    model: BoardModel | None
    #: Why it is never driven (a sentence), or what the operator should know (``uncalibrated``).
    refusal: str | None = None
    note: str | None = None
    #: Home the encoder to this count now (``home``: the carriage rests on its −x stop).
    home_count: int | None = None


def nominal_model(info: p.Info) -> BoardModel:
    limits = DeviceLimits(info.travel_m / 2.0, info.force_limit_n, info.slew_limit_n_per_s)
    return BoardModel(limits, info.encoder_counts_per_m)


def admit(
    info: p.Info,
    state: p.State,
    path: str,
    uncalibrated: bool,
    load: CalibrationLoader,
    home: bool = False,
) -> Admission:
    """The calibration gate for the board that sent ``info`` and, lately, ``state``.

    ``home``: a person says the carriage rests on its −x end stop; the encoder is homed there
    (count ``−travel/2 · counts_per_m``, as the calibration did) if the stop's switch agrees.
    """
    who = f"{info.device_id} serial {info.serial_number} on {path}"
    try:
        cal = load(str(info.serial_number))
        if cal.device_id != info.device_id:
            raise CalibrationMissing(
                f"the calibration for serial {info.serial_number} is of a {cal.device_id}, "
                f"this board is a {info.device_id}"
            )
    except CalibrationMissing as exc:
        if uncalibrated:
            note = (
                f"{who} has no valid calibration ({exc}); 'uncalibrated': its states are read, "
                "its motor stays off"
            )
            return Admission(None, nominal_model(info), note=note)
        return Admission(
            None,
            None,
            refusal=f"{who} cannot be driven: {exc}. Run `haptinet device calibrate {path}` "
            "first; the motor was never enabled",
        )
    home_count = None
    if home:
        if not state.status & p.ST_AT_MIN_STOP:
            return Admission(
                None,
                None,
                refusal=f"{who} was to be homed on its −x end stop, but the stop's switch is "
                "open: rest the carriage on the −x stop and start again; the motor was never "
                "enabled",
            )
        home_count = -round(cal.travel_m / 2.0 * cal.counts_per_m)
    elif not state.status & p.ST_HOMED:
        return Admission(
            None,
            None,
            refusal=f"{who} has not been homed since it was powered up, so its positions mean "
            f"nothing: rest the carriage on its −x end stop and start with serial:{path},home "
            f"(or run `haptinet device calibrate {path}`, which homes it too); the motor was "
            "never enabled",
        )
    limits = DeviceLimits(cal.travel_m / 2.0, info.force_limit_n, info.slew_limit_n_per_s)
    model = BoardModel(
        limits, cal.counts_per_m, info.sensor_n_per_count, cal.force_offset_n, cal.force_gain
    )
    return Admission(cal, model, home_count=home_count)


class StateReader:
    """States in, readings out; :meth:`restart` at every new session (time and velocity anew)."""

    def __init__(self, model: BoardModel) -> None:
        self.model = model
        self._alpha_tau = 1.0 / (2.0 * math.pi * VELOCITY_CUTOFF_HZ)
        self.restart()

    def restart(self) -> None:
        self._last: p.State | None = None
        self._t_us = 0
        self._v = 0.0

    def reading(self, st: p.State) -> DeviceReading:
        m = self.model
        last = self._last
        self._last = st
        if last is not None:
            dt_us = (st.time_us - last.time_us) & 0xFFFFFFFF  # the board's clock wraps at 2³²
            self._t_us += dt_us
            if dt_us:
                dt = dt_us * 1e-6
                raw_v = (st.encoder_count - last.encoder_count) / m.counts_per_m / dt
                self._v += dt / (self._alpha_tau + dt) * (raw_v - self._v)
        if m.n_per_count is not None:
            # The calibration's sensor model, from the raw reading: whatever the board's tare.
            force = (st.force_raw * m.n_per_count - m.offset_n) / m.gain
        else:
            force = st.handle_force_n
        return DeviceReading(self._t_us * 1e-6, st.encoder_count / m.counts_per_m, self._v, force)
