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
        ("robot:port=/dev/ttyUSB0", "unknown device kind 'robot'; expected sim[:key=value,...]"),
        ("serial", "serial needs the board's port: serial:/dev/ttyACM0"),
        ("serial:", "serial needs the board's port"),
        ("serial:baud=9600", "the port comes first"),
        ("serial:/dev/ttyACM0,baud=fast", "baud must be an integer, got 'fast'"),
        ("serial:/dev/ttyACM0,baud=300", "baud must be ≥ 9600"),
        ("serial:/dev/ttyACM0,speed=3", "unknown device option 'speed=3'; known for serial: baud"),
        ("serial:/dev/ttyACM0,uncalibrated=yes", "unknown device option 'uncalibrated=yes'"),
        ("serial:/dev/ttyACM0,baud=9600,baud=9600", "given twice"),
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


@pytest.mark.parametrize(
    ("text", "expected"),
    [
        ("serial:/dev/ttyACM0", DeviceSpec("serial", path="/dev/ttyACM0")),
        (
            "Serial: /dev/ttyUSB1 , baud=115200",
            DeviceSpec("serial", path="/dev/ttyUSB1", baud=115200),
        ),
        (
            "serial:/dev/serial/by-path/pci-0000:00:14.0-usb-0:2:1.0,uncalibrated,clear_faults,home",
            DeviceSpec(
                "serial",
                path="/dev/serial/by-path/pci-0000:00:14.0-usb-0:2:1.0",
                uncalibrated=True,
                clear_faults=True,
                home=True,
            ),
        ),
    ],
)
def test_serial_specs(text: str, expected: DeviceSpec) -> None:
    spec = parse_device_spec(text)
    assert spec == expected
    assert parse_device_spec(spec.describe()) == spec


def test_serial_describe_is_the_port_and_what_differs_from_the_defaults() -> None:
    assert DeviceSpec("serial", path="/dev/ttyACM0").describe() == "serial:/dev/ttyACM0"
    assert (
        DeviceSpec("serial", path="/dev/x", baud=115200, uncalibrated=True).describe()
        == "serial:/dev/x,baud=115200,uncalibrated"
    )


def test_make_driver_builds_the_serial_driver_without_touching_the_port() -> None:
    from devices.agent.driver import device_flags, make_driver
    from devices.agent.sim_driver import SimDriver
    from devices.serial.driver import SerialDriver

    driver = make_driver(parse_device_spec("serial:/dev/nonexistent-haptinet-port"))
    assert isinstance(driver, SerialDriver) and driver.port is None
    assert device_flags(make_driver(DeviceSpec())) == 0 and isinstance(
        make_driver(DeviceSpec()), SimDriver
    )
    with pytest.raises(ValueError, match=r"no answer from a HaptiNet board"):
        driver.connect_timeout_s = 0.05
        from devices.driver_check import check_setup

        driver.prepare(check_setup())
