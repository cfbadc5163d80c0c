"""``--device`` specs: the good ones parse, every mistake says what is wrong and what is known."""

from __future__ import annotations

import pytest

from devices.agent.device_spec import DeviceSpec, parse_device_spec


@pytest.mark.parametrize(
    ("text", "expected"),
    [
        ("sim", DeviceSpec()),
        ("  SIM  ", DeviceSpec()),
        ("sim:", DeviceSpec()),
        ("sim:seed=4", DeviceSpec(seed=4)),
        ("sim:seed=-2,member=2,group=3", DeviceSpec(seed=-2, member=2)),
        ("sim: population = Patient , group=5", DeviceSpec(group=5, population="patient")),
        ("sim:member=0,group=1", DeviceSpec(member=0, group=1)),
    ],
)
def test_good_specs(text: str, expected: DeviceSpec) -> None:
    assert parse_device_spec(text) == expected


def test_describe_round_trips() -> None:
    spec = DeviceSpec(seed=9, member=1, group=4, population="patient")
    assert spec.describe() == "sim:seed=9,member=1,group=4,population=patient"
    assert parse_device_spec(spec.describe()) == spec


@pytest.mark.parametrize(
    ("text", "message"),
    [
        ("", "empty device spec"),
        ("robot:port=/dev/ttyUSB0", "only 'sim'"),
        ("serial", "only 'sim'"),
        ("sim:seed", "must be key=value; known keys for sim: seed, member, group, population"),
        ("sim:=3", "must be key=value"),
        ("sim:speed=3", "unknown device option 'speed'; known keys for sim: seed, member"),
        ("sim:seed=1,seed=2", "given twice"),
        ("sim:seed=", "has no value"),
        ("sim:seed=one", "seed must be an integer, got 'one'"),
        ("sim:group=2.5", "group must be an integer"),
        ("sim:group=0", "group must be ≥ 1"),
        ("sim:member=3", "member must be in 0..2 (group=3), got 3"),
        ("sim:member=-1", "member must be in 0..2"),
        ("sim:population=robots", "population must be one of healthy, patient, got 'robots'"),
    ],
)
def test_bad_specs_say_why(text: str, message: str) -> None:
    with pytest.raises(ValueError) as info:
        parse_device_spec(text)
    assert message in str(info.value)
