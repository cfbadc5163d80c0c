"""``--device`` specs: which terminal hardware an agent drives, as one short string. Pure.

Two kinds:

* ``sim[:key=value,...]``, a simulated person on a simulated robot. The person is member
  ``member`` of the seeded population group ``sample_group(seed, size=group, kind=population)``,
  so agents started with the same seed in one room hold different members of one triad, like the
  headless runner's people.
* ``serial:PATH[,baud=N][,friction=C][,uncalibrated][,clear_faults][,home]``, a real robot
  board on a serial port (``docs/device-protocol.md``). ``friction``: the share of the
  calibrated belt friction the host compensates in trials (0..1, default 0.9; 0 = none;
  ``devices.serial.friction``). ``uncalibrated`` runs a board that has no calibration file
  with its motor kept off (states are read, nothing moves: for bring-up and tests);
  ``clear_faults`` is a person's decision, at start, to clear the board's latched faults once;
  ``home``: the carriage rests on its −x end stop at start, home the encoder there (an
  incremental encoder forgets its reference at power-up).

>>> parse_device_spec("sim:seed=4,population=patient").population
'patient'
>>> parse_device_spec("sim").describe()
'sim:seed=1,group=3,population=healthy'
>>> parse_device_spec("serial:/dev/ttyACM0,baud=115200").describe()
'serial:/dev/ttyACM0,baud=115200'
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Final

from devices.people.params import KINDS

DEVICE_KINDS: Final = ("sim", "serial")
SIM_KEYS: Final = ("seed", "member", "group", "population")
SERIAL_KEYS: Final = ("baud", "friction")
SERIAL_FLAGS: Final = ("uncalibrated", "clear_faults", "home")
#: The boards' usual USB-serial speed (a CDC-ACM port ignores it).
DEFAULT_BAUD: Final = 921600
#: The host compensates this share of a board's calibrated belt friction (under, on purpose:
#: an over-estimated friction would push a hand-off handle along; ``devices.serial.friction``).
DEFAULT_FRICTION: Final = 0.9
#: Standard rates a USB-serial bridge can be set to; 1 kHz states need ≥ 390 000 baud (8N1).
MIN_BAUD: Final = 9600


@dataclass(frozen=True)
class DeviceSpec:
    kind: str = "sim"
    #: Seed of the population group the simulated person is drawn from.
    seed: int = 1
    #: Index of the person in the group; ``None``: the slot the server assigns.
    member: int | None = None
    group: int = 3
    population: str = "healthy"
    #: ``serial``: the port (``/dev/ttyACM0``, or an emulator's pty or ``--link``), its speed,
    #: whether a board without a calibration may run (motor kept off), and a person's decision to
    #: clear latched faults at start.
    path: str = ""
    baud: int = DEFAULT_BAUD
    uncalibrated: bool = False
    clear_faults: bool = False
    #: The carriage rests on its −x end stop at start: home the encoder there (after power-up).
    home: bool = False
    #: Share of the calibrated belt friction compensated in trials (``devices.serial.friction``).
    friction: float = DEFAULT_FRICTION

    def describe(self) -> str:
        """The canonical spec text (sent to the server as ``hello.device``)."""
        if self.kind == "serial":
            baud = "" if self.baud == DEFAULT_BAUD else f",baud={self.baud}"
            if self.friction != DEFAULT_FRICTION:
                baud += f",friction={self.friction:g}"
            flags = "".join(f",{name}" for name in SERIAL_FLAGS if getattr(self, name))
            return f"serial:{self.path}{baud}{flags}"
        member = "" if self.member is None else f",member={self.member}"
        tail = f",group={self.group},population={self.population}"
        return f"{self.kind}:seed={self.seed}{member}{tail}"


def parse_device_spec(text: str) -> DeviceSpec:
    """Parse ``sim[:key=value,...]`` or ``serial:PATH[,...]``; a ValueError says what is wrong."""
    kind, _, rest = text.strip().partition(":")
    kind = kind.strip().lower()
    if not kind:
        raise ValueError(f"empty device spec; expected {_KINDS_TEXT}")
    if kind not in DEVICE_KINDS:
        raise ValueError(f"unknown device kind {kind!r}; expected {_KINDS_TEXT}")
    if kind == "serial":
        return _parse_serial(rest)
    values: dict[str, str] = {}
    for item in rest.split(","):
        item = item.strip()
        if not item:
            continue
        key, eq, value = item.partition("=")
        key, value = key.strip().lower(), value.strip()
        if not eq or not key:
            raise ValueError(f"device option {item!r} must be key=value; {_known()}")
        if key not in SIM_KEYS:
            raise ValueError(f"unknown device option {key!r}; {_known()}")
        if key in values:
            raise ValueError(f"device option {key!r} is given twice")
        if not value:
            raise ValueError(f"device option {key!r} has no value")
        values[key] = value

    seed = _int(values, "seed")
    group = _int(values, "group")
    member = _int(values, "member")
    seed = 1 if seed is None else seed
    group = 3 if group is None else group
    population = values.get("population", "healthy").lower()
    if group < 1:
        raise ValueError(f"device option group must be ≥ 1, got {group}")
    if member is not None and not 0 <= member < group:
        raise ValueError(
            f"device option member must be in 0..{group - 1} (group={group}), got {member}"
        )
    if population not in KINDS:
        raise ValueError(
            f"device option population must be one of {', '.join(KINDS)}, got {population!r}"
        )
    return DeviceSpec(kind, seed, member, group, population)


_KINDS_TEXT: Final = (
    "sim[:key=value,...] (a simulated person on a simulated robot) or "
    "serial:PATH[,baud=N][,friction=C][,uncalibrated][,clear_faults][,home] (a robot board, e.g. "
    "serial:/dev/ttyACM0)"
)


def _parse_serial(rest: str) -> DeviceSpec:
    path, *items = rest.split(",")
    path = path.strip()
    if not path:
        raise ValueError(
            "serial needs the board's port: serial:/dev/ttyACM0 (or the path an emulator "
            "printed, or its --link)"
        )
    if "=" in path:
        raise ValueError(f"serial: the port comes first, before {path!r}: serial:/dev/ttyACM0,...")
    baud = DEFAULT_BAUD
    friction = DEFAULT_FRICTION
    flags: set[str] = set()
    seen: set[str] = set()
    known = f"known for serial: baud=N, friction=C, {', '.join(SERIAL_FLAGS)}"
    for item in items:
        item = item.strip()
        if not item:
            continue
        key, eq, value = item.partition("=")
        key, value = key.strip().lower(), value.strip()
        if key in seen:
            raise ValueError(f"device option {key!r} is given twice")
        seen.add(key)
        if key in SERIAL_FLAGS and not eq:
            flags.add(key)
        elif key == "baud" and eq:
            try:
                baud = int(value)
            except ValueError:
                raise ValueError(f"device option baud must be an integer, got {value!r}") from None
            if baud < MIN_BAUD:
                raise ValueError(f"device option baud must be ≥ {MIN_BAUD}, got {baud}")
        elif key == "friction" and eq:
            try:
                friction = float(value)
            except ValueError:
                friction = math.nan
            if not 0.0 <= friction <= 1.0:
                raise ValueError(
                    "device option friction is the share of the calibrated belt friction to "
                    f"compensate, 0..1 (0: none), got {value!r}"
                )
        else:
            raise ValueError(f"unknown device option {item!r}; {known}")
    return DeviceSpec(
        "serial",
        path=path,
        baud=baud,
        friction=friction,
        uncalibrated="uncalibrated" in flags,
        clear_faults="clear_faults" in flags,
        home="home" in flags,
    )


def _known() -> str:
    return f"known keys for sim: {', '.join(SIM_KEYS)}"


def _int(values: dict[str, str], key: str) -> int | None:
    raw = values.get(key)
    if raw is None:
        return None
    try:
        return int(raw)
    except ValueError:
        raise ValueError(f"device option {key} must be an integer, got {raw!r}") from None
