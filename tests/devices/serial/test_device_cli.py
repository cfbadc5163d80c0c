"""``haptinet device probe|calibrate|check|jog``: the CLI, on a virtual board and on the emulator.

The end-to-end tests run ``haptinet device emulate``'s process on a real pty and the tools over
pyserial against it. On a shared machine this host is not real-time, so what they assert is the
board's own account (rates on its clock, its watchdog's trip time in its ticks), never this PC's.
"""

from __future__ import annotations

import argparse
import io
import json
import subprocess
import sys
from collections.abc import Iterator
from pathlib import Path

import pytest

from devices.serial.calibration import load_calibration
from devices.serial.cli import configure_parser, main


def _run(argv: list[str]) -> int:
    ap = argparse.ArgumentParser(prog="haptinet device")
    configure_parser(ap)
    args = ap.parse_args(argv)
    code: int = args.func(args)
    return code


def test_the_commands_plug_into_existing_sub_parsers() -> None:
    # As haptinet/cli.py has it: 'device' already has sub-parsers (for 'emulate').
    ap = argparse.ArgumentParser(prog="haptinet device")
    sub = ap.add_subparsers(dest="device_command")
    sub.add_parser("emulate")
    configure_parser(sub)
    args = ap.parse_args(["check", "/dev/ttyACM0", "--yes", "--clear-faults"])
    assert (args.device_tool, args.port, args.yes, args.clear_faults) == (
        "check",
        "/dev/ttyACM0",
        True,
        True,
    )
    assert args.func is main


def test_help_says_the_order_and_the_confirmation(capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit):
        _run(["calibrate", "--help"])
    out = capsys.readouterr().out
    assert "--load-n" in out and "--travel-m" in out
    assert "confirm that the handle is clear" in out


def test_probe_json_on_a_virtual_board(capsys: pytest.CaptureFixture[str]) -> None:
    assert _run(["probe", "virtual:serial=9", "--json"]) == 0
    report = json.loads(capsys.readouterr().out)
    assert report["serial_number"] == 9
    assert report["lost_states"] == 0


def test_check_exit_status_and_sentence(capsys: pytest.CaptureFixture[str]) -> None:
    assert _run(["check", "virtual", "--yes"]) == 0
    assert "The board passes every check." in capsys.readouterr().out
    assert _run(["check", "virtual:violate=watchdog_disabled", "--yes"]) == 1
    out = capsys.readouterr().out
    assert "FAIL  watchdog" in out and "did not cut it" in out


def test_without_yes_and_without_a_person_nothing_runs(
    capsys: pytest.CaptureFixture[str], monkeypatch: pytest.MonkeyPatch, tmp_path: Path
) -> None:
    monkeypatch.setattr("sys.stdin", io.StringIO(""))  # no one at the keyboard
    monkeypatch.setenv("HAPTINET_CALIBRATION_DIR", str(tmp_path))
    assert _run(["calibrate", "virtual"]) == 1
    err = capsys.readouterr().err
    assert "the motor was not enabled and nothing moved" in err
    assert not list(tmp_path.iterdir())


def test_calibrate_saves_the_file_the_agent_loads(
    capsys: pytest.CaptureFixture[str], monkeypatch: pytest.MonkeyPatch, tmp_path: Path
) -> None:
    monkeypatch.setenv("HAPTINET_CALIBRATION_DIR", str(tmp_path))
    argv = ["calibrate", "virtual:serial=31,travel=0.597,sensor_gain=0.98", "--yes"]
    argv += ["--homing-speed", "0.3", "--sweep-speeds", "0.15,0.3"]
    assert _run(argv) == 0
    assert f"saved to {tmp_path / '31.json'}" in capsys.readouterr().out
    cal = load_calibration("31")
    assert cal.travel_m == pytest.approx(0.597, abs=0.2e-3)
    assert cal.force_gain == pytest.approx(0.98, rel=0.002)


def test_bad_arguments_say_what_to_give(capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit):
        _run(["calibrate", "virtual", "--sweep-speeds", "0.3"])
    assert "two different speeds" in capsys.readouterr().err
    assert _run(["probe", "virtual:colour=red"]) == 1
    assert "use key=value with keys" in capsys.readouterr().err
    assert _run(["probe", "/dev/does-not-exist"]) == 1
    assert "Cannot open /dev/does-not-exist" in capsys.readouterr().err


# -- end to end over the emulator's pty -----------------------------------------------------------
def _emulator(*extra: str) -> Iterator[str]:
    proc = subprocess.Popen(
        [sys.executable, "-m", "devices.serial.emulator", "--seconds", "120", *extra],
        stdout=subprocess.PIPE,
        stderr=subprocess.DEVNULL,
        text=True,
    )
    assert proc.stdout is not None
    try:
        path = proc.stdout.readline().strip()
        assert path.startswith("/dev/"), path
        yield path
    finally:
        proc.terminate()
        proc.wait(timeout=10)


@pytest.fixture
def healthy() -> Iterator[str]:
    yield from _emulator("--serial-number", "5")


@pytest.fixture
def keeps_force() -> Iterator[str]:
    yield from _emulator("--violate", "keeps_force_on_unplug")


def test_probe_and_check_over_the_pty(healthy: str, capsys: pytest.CaptureFixture[str]) -> None:
    assert _run(["probe", healthy, "--json"]) == 0
    report = json.loads(capsys.readouterr().out)
    assert report["serial_number"] == 5
    # On the board's clock, whatever this PC's load.
    assert report["measured_rate_hz"] == pytest.approx(1000.0, rel=0.01)
    code = _run(["check", healthy, "--yes", "--json"])
    report = json.loads(capsys.readouterr().out)
    items = {i["name"]: i for i in report["items"]}
    assert code == (0 if report["passed"] else 1)
    # Every safety rule passes. The rate is judged on the board's clock; the share of states
    # lost on the way depends on how busy this shared PC is (the emulator and this reader are
    # both late at times), so it is not asserted here.
    rules = {name: i for name, i in items.items() if name != "rate"}
    assert all(i["passed"] for i in rules.values()), rules
    rate = float(items["rate"]["sentence"].split(" states/s on the board's clock")[0])
    assert rate == pytest.approx(1000.0, rel=0.01)


def test_check_over_the_pty_catches_force_kept_on_unplug(
    keeps_force: str, capsys: pytest.CaptureFixture[str]
) -> None:
    assert _run(["check", keeps_force, "--yes", "--json"]) == 1
    out, err = capsys.readouterr()
    assert out, err
    items = {i["name"]: i for i in json.loads(out)["items"]}
    assert items["unplug"]["passed"] is False
    assert "stayed ACTIVE" in items["unplug"]["sentence"]
    assert items["watchdog"]["passed"] is True, items["watchdog"]
