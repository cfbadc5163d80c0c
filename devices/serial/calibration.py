"""A robot board's calibration: what ``haptinet device calibrate`` measured, a JSON file per board.

The agent loads it before it enables a motor and refuses a board without a valid one, so every
failure here is a :class:`CalibrationError` whose message is a sentence for the operator naming
the command that fixes it (``haptinet device calibrate PORT``).

Files live in ``~/.config/haptinet/calibration/`` (``$HAPTINET_CALIBRATION_DIR`` overrides it),
one per board, named by its serial number: ``<serial>.json``. The file repeats the board's model
(``device_id``), so a file copied onto the wrong robot is refused rather than used.

How the numbers map the board's State to SI (``docs/device-protocol.md`` §3.2):

* position: the calibration homes the encoder so that count 0 is the middle of the travel, so
  ``x = count / counts_per_m``; after a power-up the agent re-homes (an incremental encoder
  forgets), sending ``Home(min_stop_count)`` with the carriage resting on the −x hard stop.
* handle force: ``(force_raw · sensor_n_per_count − force_offset_n) / force_gain``; after the
  board's own Tare (hand off) that is ``handle_force_n / force_gain``.
* friction: the belt's own, ``coulomb_n · sign(v) + viscous_n_s_m · v`` against the motion,
  which a host may compensate.
"""

from __future__ import annotations

import datetime as dt
import json
import math
import os
import re
from dataclasses import MISSING, asdict, dataclass, fields
from pathlib import Path
from typing import Any, Final

#: The file format's version; a file of another version is refused (recalibrate).
FORMAT: Final = 1
#: The environment variable that moves the calibration directory (tests, clinics with a share).
ENV_DIR: Final = "HAPTINET_CALIBRATION_DIR"
_SERIAL_RE: Final = re.compile(r"^[A-Za-z0-9][A-Za-z0-9._-]{0,63}$")


class CalibrationError(Exception):
    """A calibration is missing, unreadable, implausible or belongs to another board."""


def _fix(serial_number: str) -> str:
    return f"run `haptinet device calibrate PORT` with board {serial_number} connected"


@dataclass(frozen=True)
class Calibration:
    serial_number: str
    device_id: str
    #: The day it was measured, ISO 8601 (``2026-12-16``).
    created: str
    #: Distance between the hard end stops (m), and the encoder's scale.
    travel_m: float
    counts_per_m: float
    #: The force sensor's reading with the hand off (N, the board's nominal scale) and its gain
    #: (reading / true force).
    force_offset_n: float
    force_gain: float
    #: The belt's friction, identified by constant-velocity sweeps both ways.
    coulomb_n: float
    viscous_n_s_m: float
    #: The firmware that was running when it was measured (``major.minor.patch``).
    firmware_version: str = ""
    #: Which length was taken as the reference: ``"encoder"`` (the pulley's nominal scale; the
    #: travel measured) or ``"travel"`` (the stops' distance given; the scale measured).
    length_reference: str = "encoder"
    #: RMS residual of the friction fit (N): how well Coulomb + viscous explain the sweeps.
    friction_residual_n: float = 0.0
    format: int = FORMAT

    @property
    def min_stop_count(self) -> int:
        """The count to Home with the carriage on the −x hard stop, so that 0 is mid travel."""
        return -round(self.travel_m / 2.0 * self.counts_per_m)

    def position_m(self, count: int) -> float:
        return count / self.counts_per_m

    def handle_force_from_raw(self, force_raw: int, sensor_n_per_count: float) -> float:
        return (force_raw * sensor_n_per_count - self.force_offset_n) / self.force_gain

    def friction_n(self, v_m_s: float) -> float:
        """The belt's friction force opposing velocity ``v_m_s`` (returned with the sign of v)."""
        if v_m_s == 0.0:
            return 0.0
        return math.copysign(self.coulomb_n, v_m_s) + self.viscous_n_s_m * v_m_s

    def problems(self) -> list[str]:
        """What is implausible in it, as phrases; empty when it can be used."""
        out: list[str] = []
        if not _SERIAL_RE.match(self.serial_number):
            out.append(f"serial number {self.serial_number!r} is not a plain name")
        if not self.device_id:
            out.append("it names no device model")
        try:
            dt.date.fromisoformat(self.created)
        except (TypeError, ValueError):
            out.append(f"its date {self.created!r} is not an ISO date")
        checks = (
            ("travel", self.travel_m, 0.05, 5.0),
            ("encoder scale", self.counts_per_m, 100.0, 1e9),
            ("force-sensor offset", self.force_offset_n, -1000.0, 1000.0),
            ("force-sensor gain", self.force_gain, 0.5, 2.0),
            ("Coulomb friction", self.coulomb_n, 0.0, 50.0),
            ("viscous friction", self.viscous_n_s_m, 0.0, 500.0),
        )
        for name, value, lo, hi in checks:
            if not isinstance(value, int | float) or not math.isfinite(value):
                out.append(f"its {name} is not a number")
            elif not lo <= value <= hi:
                out.append(f"its {name} {value:g} is outside {lo:g}..{hi:g}")
        if self.length_reference not in ("encoder", "travel"):
            out.append(f"length reference {self.length_reference!r} is neither encoder nor travel")
        if self.format != FORMAT:
            out.append(f"it is format {self.format}, this release reads format {FORMAT}")
        return out


def calibration_dir(directory: Path | None = None) -> Path:
    """``directory``, else ``$HAPTINET_CALIBRATION_DIR``, else ``~/.config/haptinet/calibration/``.

    (Read at each call, so a test or a clinic may set the variable at any time.)
    """
    if directory is not None:
        return Path(directory)
    env = os.environ.get(ENV_DIR)
    if env:
        return Path(env)
    return Path.home() / ".config" / "haptinet" / "calibration"


def calibration_path(serial_number: str, directory: Path | None = None) -> Path:
    if not _SERIAL_RE.match(serial_number):
        raise CalibrationError(
            f"Board serial number {serial_number!r} cannot name a calibration file (letters, "
            "digits, '.', '_' and '-' only)."
        )
    return calibration_dir(directory) / f"{serial_number}.json"


def save_calibration(cal: Calibration, directory: Path | None = None) -> Path:
    """Write ``cal`` (atomically: a crash leaves the old file or the new one) and its path."""
    bad = cal.problems()
    if bad:
        raise CalibrationError(
            f"Not saving the calibration of board {cal.serial_number}: " + "; ".join(bad) + "."
        )
    path = calibration_path(cal.serial_number, directory)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_suffix(f".json.tmp{os.getpid()}")
    tmp.write_text(json.dumps(asdict(cal), indent=2, sort_keys=True) + "\n", encoding="utf-8")
    os.replace(tmp, path)
    return path


def load_calibration(
    serial_number: str, directory: Path | None = None, *, device_id: str | None = None
) -> Calibration:
    """The calibration of board ``serial_number`` (and model ``device_id``, when given).

    Raises :class:`CalibrationError` with an operator's sentence when there is none, it cannot
    be read, it is implausible, or it belongs to another board.
    """
    path = calibration_path(serial_number, directory)
    fix = _fix(serial_number)
    try:
        text = path.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise CalibrationError(
            f"Board {serial_number} has no calibration ({path} does not exist): {fix} "
            "before a patient uses it."
        ) from None
    except OSError as e:
        raise CalibrationError(f"Cannot read {path} ({e.strerror}): {fix}.") from None
    try:
        data: Any = json.loads(text)
    except json.JSONDecodeError as e:
        raise CalibrationError(f"{path} is not valid JSON (line {e.lineno}): {fix}.") from None
    if not isinstance(data, dict):
        raise CalibrationError(f"{path} is not a calibration (no JSON object): {fix}.")
    names = {f.name for f in fields(Calibration)}
    required = {f.name for f in fields(Calibration) if f.default is MISSING}
    missing = sorted(required - data.keys())
    if missing:
        raise CalibrationError(f"{path} lacks {', '.join(missing)}: {fix}.")
    try:
        cal = Calibration(**{k: v for k, v in data.items() if k in names})
    except TypeError as e:
        raise CalibrationError(f"{path} is not a calibration ({e}): {fix}.") from None
    if str(cal.serial_number) != serial_number:
        raise CalibrationError(
            f"{path} is the calibration of board {cal.serial_number}, not of board "
            f"{serial_number}: {fix}."
        )
    if device_id is not None and cal.device_id != device_id:
        raise CalibrationError(
            f"{path} is the calibration of a {cal.device_id}, but board {serial_number} is a "
            f"{device_id}: {fix}."
        )
    bad = cal.problems()
    if bad:
        raise CalibrationError(f"{path} is not usable: " + "; ".join(bad) + f": {fix}.")
    return cal
