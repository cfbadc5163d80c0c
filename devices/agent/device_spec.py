"""``--device`` specs: which terminal hardware an agent drives, as one short string. Pure.

Only the simulated terminal exists in this release: ``sim[:key=value,...]``, a simulated person
on a simulated robot. The person is member ``member`` of the seeded population group
``sample_group(seed, size=group, kind=population)``, so agents started with the same seed in one
room hold different members of one triad, like the headless runner's people.

>>> parse_device_spec("sim:seed=4,population=patient")
DeviceSpec(kind='sim', seed=4, member=None, group=3, population='patient')
>>> parse_device_spec("sim").describe()
'sim:seed=1,group=3,population=healthy'
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Final

from devices.people.params import KINDS

DEVICE_KINDS: Final = ("sim",)
SIM_KEYS: Final = ("seed", "member", "group", "population")


@dataclass(frozen=True)
class DeviceSpec:
    kind: str = "sim"
    #: Seed of the population group the simulated person is drawn from.
    seed: int = 1
    #: Index of the person in the group; ``None``: the slot the server assigns.
    member: int | None = None
    group: int = 3
    population: str = "healthy"

    def describe(self) -> str:
        """The canonical spec text (sent to the server as ``hello.device``)."""
        member = "" if self.member is None else f",member={self.member}"
        tail = f",group={self.group},population={self.population}"
        return f"{self.kind}:seed={self.seed}{member}{tail}"


def parse_device_spec(text: str) -> DeviceSpec:
    """Parse ``sim[:key=value,...]``; raises ValueError with a sentence saying what is wrong."""
    kind, _, rest = text.strip().partition(":")
    kind = kind.strip().lower()
    if not kind:
        raise ValueError("empty device spec; expected sim[:key=value,...]")
    if kind not in DEVICE_KINDS:
        raise ValueError(
            f"unknown device kind {kind!r}: only 'sim' (a simulated person on a simulated "
            "robot) exists in this release"
        )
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
