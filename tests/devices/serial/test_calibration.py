"""Calibration files, and ``calibrate`` recovering an emulated board's truth in virtual time.

The tolerances, from what the emulator does to each measurement (``devices/serial/board.py``,
``devices/simulated_robot.py``):

* travel ±0.2 mm, encoder scale ±0.05 %: the count is read pushing on each hard stop with 2 N,
  whose 50 kN/m stiffness lets the carriage 0.04 mm into it at each end (0.08 mm, 0.013 % of the
  travel, always long); the encoder's 3.8 µm count and Info's f32 scale are far smaller.
* sensor offset ±0.01 N: the mean of 1000 readings with 0.05 N noise (SD of the mean 0.0016 N),
  the 6.1 mN ADC step dithered by that noise.
* gain ±0.2 %: the loaded mean has the same 0.0016 N error, and the offset's, over 9.81 N.
* Coulomb ±0.02 N, viscous ±0.05 N·s/m: the motor force is known exactly (the board's applied
  force) but the sweeps' velocity loop leaves a small mean acceleration over each window; the
  belt's tanh smoothing costs < 0.1 mN at 0.05 m/s.
"""

from __future__ import annotations

import json
from dataclasses import replace
from pathlib import Path

import pytest

from devices.serial import protocol as p
from devices.serial.board import BoardConfig, EmulatedBoard
from devices.serial.calibration import (
    Calibration,
    CalibrationError,
    load_calibration,
    save_calibration,
)
from devices.serial.commission import EmulatorOperator, NotConfirmed, Session, VirtualLink
from devices.serial.commission_calibrate import CalibrationPlan, calibrate
from devices.serial.firmware import BoardIdentity
from devices.simulated_robot import RobotParams

GOOD = Calibration(
    serial_number="42",
    device_id="HN-LIN600",
    created="2026-12-16",
    travel_m=0.598,
    counts_per_m=263000.0,
    force_offset_n=1.5,
    force_gain=1.03,
    coulomb_n=0.8,
    viscous_n_s_m=0.5,
    firmware_version="1.0.0",
)


def test_a_saved_calibration_loads_back_equal(tmp_path: Path) -> None:
    path = save_calibration(GOOD, tmp_path)
    assert path == tmp_path / "42.json"
    assert load_calibration("42", tmp_path) == GOOD
    assert load_calibration("42", tmp_path, device_id="HN-LIN600") == GOOD
    # Count 0 is mid travel: the −x stop is half the travel's counts below it.
    assert GOOD.min_stop_count == -round(0.299 * 263000.0)


def test_the_environment_variable_moves_the_directory(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setenv("HAPTINET_CALIBRATION_DIR", str(tmp_path / "cal"))
    path = save_calibration(GOOD)
    assert path == tmp_path / "cal" / "42.json"
    assert load_calibration("42") == GOOD


def test_default_directory_is_under_the_users_config(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.delenv("HAPTINET_CALIBRATION_DIR", raising=False)
    monkeypatch.setenv("HOME", str(tmp_path))
    path = save_calibration(GOOD)
    assert path == tmp_path / ".config" / "haptinet" / "calibration" / "42.json"


def test_a_missing_calibration_names_the_command(tmp_path: Path) -> None:
    with pytest.raises(CalibrationError) as e:
        load_calibration("42", tmp_path)
    assert "haptinet device calibrate PORT" in str(e.value)
    assert "no calibration" in str(e.value)


@pytest.mark.parametrize(
    ("text", "says"),
    [
        ("{not json", "not valid JSON"),
        ("[1, 2]", "no JSON object"),
        ('{"serial_number": "42"}', "lacks"),
    ],
)
def test_an_unreadable_file_is_refused_with_the_command(
    tmp_path: Path, text: str, says: str
) -> None:
    (tmp_path / "42.json").write_text(text)
    with pytest.raises(CalibrationError) as e:
        load_calibration("42", tmp_path)
    assert says in str(e.value)
    assert "haptinet device calibrate PORT" in str(e.value)


def test_a_file_of_another_board_is_refused(tmp_path: Path) -> None:
    save_calibration(GOOD, tmp_path)
    # Copied onto another serial number's name:
    (tmp_path / "43.json").write_text((tmp_path / "42.json").read_text())
    with pytest.raises(CalibrationError) as e:
        load_calibration("43", tmp_path)
    assert "of board 42, not of board 43" in str(e.value)
    with pytest.raises(CalibrationError) as e:
        load_calibration("42", tmp_path, device_id="HN-ROT360")
    assert "HN-LIN600" in str(e.value) and "HN-ROT360" in str(e.value)


def test_implausible_values_are_neither_saved_nor_loaded(tmp_path: Path) -> None:
    with pytest.raises(CalibrationError, match="gain 5 is outside"):
        save_calibration(replace(GOOD, force_gain=5.0), tmp_path)
    assert not (tmp_path / "42.json").exists()
    data = json.loads(save_calibration(GOOD, tmp_path).read_text())
    data["travel_m"] = float("nan")
    (tmp_path / "42.json").write_text(json.dumps(data))
    with pytest.raises(CalibrationError, match="travel is not a number"):
        load_calibration("42", tmp_path)
    data["travel_m"], data["format"] = 0.6, 99
    (tmp_path / "42.json").write_text(json.dumps(data))
    with pytest.raises(CalibrationError, match="format 99"):
        load_calibration("42", tmp_path)


def test_a_serial_number_cannot_escape_the_directory(tmp_path: Path) -> None:
    with pytest.raises(CalibrationError, match="cannot name a calibration file"):
        load_calibration("../../etc/passwd", tmp_path)


# -- calibrate on the emulated board -------------------------------------------------------------
def _run(
    config: BoardConfig, plan: CalibrationPlan, operator_board: bool = True
) -> tuple[Calibration, EmulatedBoard]:
    """calibrate in virtual time; the operator hangs the load on the board itself unless
    ``operator_board`` is False (then only the board's own ``hang_load_n`` can)."""
    board = EmulatedBoard(config)
    operator = EmulatorOperator(board if operator_board else None, plan.load_n)
    session = Session(VirtualLink(board), operator)
    return calibrate(session, plan, "2026-12-16").calibration, board


def test_calibrate_recovers_travel_offset_gain_and_friction(tmp_path: Path) -> None:
    config = BoardConfig(
        seed=3,
        identity=BoardIdentity(serial_number=42),
        true_travel_m=0.596,
        sensor_offset_n=-2.3,
        sensor_gain=0.95,
        robot=RobotParams(belt_coulomb_n=1.2, belt_viscous_n_s_per_m=0.9),
        x0_m=0.1,
    )
    cal, board = _run(config, CalibrationPlan(load_n=9.81))
    assert cal.serial_number == "42" and cal.device_id == "HN-LIN600"
    assert cal.length_reference == "encoder"
    assert cal.travel_m == pytest.approx(0.596, abs=0.2e-3)
    assert cal.force_offset_n == pytest.approx(-2.3, abs=0.01)
    assert cal.force_gain == pytest.approx(0.95, rel=0.002)
    assert cal.coulomb_n == pytest.approx(1.2, abs=0.02)
    assert cal.viscous_n_s_m == pytest.approx(0.9, abs=0.05)
    # It leaves the board homed with count 0 mid travel, the carriage there, the motor off.
    assert board.robot.x_m == pytest.approx(0.0, abs=0.005)
    assert not board.firmware.status & p.ST_ACTIVE
    assert board.known_load_n == 0.0
    save_calibration(cal, tmp_path)
    assert load_calibration("42", tmp_path) == cal


def test_calibrate_with_a_measured_travel_recovers_the_encoder_scale() -> None:
    nominal = BoardIdentity().encoder_counts_per_m
    config = BoardConfig(
        seed=5,
        true_travel_m=0.603,
        true_counts_per_m=nominal * 1.012,
        sensor_offset_n=0.4,
        sensor_gain=1.08,
        x0_m=-0.2,
    )
    cal, _ = _run(config, CalibrationPlan(load_n=19.62, travel_m=0.603))
    assert cal.length_reference == "travel"
    assert cal.travel_m == 0.603
    assert cal.counts_per_m == pytest.approx(nominal * 1.012, rel=5e-4)
    assert cal.force_offset_n == pytest.approx(0.4, abs=0.01)
    assert cal.force_gain == pytest.approx(1.08, rel=0.002)
    assert cal.coulomb_n == pytest.approx(0.8, abs=0.02)
    assert cal.viscous_n_s_m == pytest.approx(0.5, abs=0.05)


def test_calibrate_without_confirmation_moves_nothing() -> None:
    board = EmulatedBoard(BoardConfig(x0_m=0.05))
    link = VirtualLink(board)
    sent: list[type] = []
    real_send = link.send

    def spy(msg: object) -> None:
        sent.append(type(msg))
        real_send(msg)  # type: ignore[arg-type]

    link.send = spy  # type: ignore[method-assign]
    session = Session(link, EmulatorOperator(board, yes=False))
    session.logging = True
    with pytest.raises(NotConfirmed, match="nothing moved"):
        calibrate(session, CalibrationPlan(), "2026-12-16")
    session.wait(0.5)
    assert session.log, "the board streamed states meanwhile"
    assert all(s.applied_force_n == 0.0 for _, s in session.log)
    assert all(not s.status & p.ST_ACTIVE for _, s in session.log)
    assert board.firmware.applied_n == 0.0
    assert board.robot.x_m == 0.05
    assert not {n.__name__ for n in sent} & {"Enable", "ForceCommand"}


def test_the_emulators_technician_hangs_the_load_once_per_rest_on_the_stop() -> None:
    # calibrate on a pty has no person to hang the weight: ``--hang-load`` (hang_load_n) does,
    # and calibrate's gain comes out as when a person does it (EmulatorOperator with no board:
    # it only says yes).
    config = BoardConfig(seed=4, sensor_gain=0.97, hang_load_n=9.81)
    cal, _ = _run(config, CalibrationPlan(load_n=9.81), operator_board=False)
    assert cal.force_gain == pytest.approx(0.97, rel=0.002)
    assert cal.force_offset_n == pytest.approx(1.5, abs=0.01)
    # The hand itself: nothing while the motor is on or off the stop; on the stop with the
    # motor off, the load from 1 s to 4 s of the rest, then never again in that stay.
    lone = EmulatedBoard(BoardConfig(hang_load_n=5.0, x0_m=0.2995))
    loads = [lone._hung_load(k * 0.001) for k in range(6000)]
    assert loads[:999] == [0.0] * 999
    assert set(loads[1001:3999]) == {5.0}
    assert loads[4001:] == [0.0] * (6000 - 4001)
    away = EmulatedBoard(BoardConfig(hang_load_n=5.0, x0_m=0.1))
    assert {away._hung_load(k * 0.001) for k in range(3000)} == {0.0}
