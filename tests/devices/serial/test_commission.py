"""probe, check and jog on the emulated board in virtual time.

``check`` must pass a healthy board and fail, with the sentence that names the broken rule, a
board that breaks each rule on purpose (``FaultKnobs.violations``). Figures asserted are the
board's own (its clock, its ticks, the limits check configured), so none depends on this PC.
"""

from __future__ import annotations

import pytest

from devices.serial import protocol as p
from devices.serial.board import BoardConfig, EmulatedBoard, FaultKnobs
from devices.serial.commission import (
    CommissionError,
    EmulatorOperator,
    NotConfirmed,
    Session,
    VirtualLink,
)
from devices.serial.commission_check import FORCE_LIMIT_N, NAMES, run_check
from devices.serial.commission_jog import JogController, JogGains, jog
from devices.serial.commission_probe import probe
from devices.serial.firmware import VIOLATIONS, BoardIdentity


def _session(
    violations: frozenset[str] = frozenset(), yes: bool = True, **cfg: object
) -> tuple[Session, EmulatedBoard]:
    board = EmulatedBoard(BoardConfig(knobs=FaultKnobs(violations=violations), **cfg))  # type: ignore[arg-type]
    return Session(VirtualLink(board), EmulatorOperator(board, yes=yes)), board


def test_probe_reports_identity_rate_and_round_trip() -> None:
    s, _ = _session(identity=BoardIdentity(serial_number=77, firmware_version=(1 << 16) | 0x0203))
    r = probe(s, port="virtual")
    assert (r.device_id, r.serial_number, r.firmware, r.protocol_version) == (
        "HN-LIN600",
        77,
        "1.2.3",
        1,
    )
    assert set(r.capabilities) == {"homing mode", "tare", "end-stop switches"}
    assert r.measured_rate_hz == pytest.approx(1000.0, rel=1e-3)
    assert r.lost_states == 0
    # Virtual time has no transport delay: a command is carried by the state of the next tick.
    assert r.round_trip_ms_max <= 2.0
    assert r.actuation_age_us_max <= 1000
    assert r.faults == "none"


def test_probe_measures_a_lossy_link() -> None:
    s, _ = _lossy()
    r = probe(s)
    # 5 % of ~1000 states lost: far from none, far from all.
    assert 10 < r.lost_states < 150


def _lossy() -> tuple[Session, EmulatedBoard]:
    board = EmulatedBoard(BoardConfig(knobs=FaultKnobs(frame_loss_rate=0.05)))
    return Session(VirtualLink(board), EmulatorOperator(board)), board


def test_check_passes_a_healthy_board() -> None:
    s, board = _session(x0_m=0.02)
    report = run_check(s)
    assert report.passed, "\n".join(report.lines())
    assert [i.name for i in report.items] == list(NAMES)
    assert report.lines()[-1] == "The board passes every check."
    assert (
        "cut 51.0 ms after the last command (configured 50 ms)" in report.item("watchdog").sentence
    )
    # It leaves the motor off.
    assert board.firmware.applied_n == 0.0
    assert not board.firmware.status & p.ST_ACTIVE


#: Each violation → the check that must fail, and words its sentence must say.
EXPECTED = {
    "watchdog_disabled": ("watchdog", "did not cut it"),
    "no_force_limit": ("force limit", f"against a configured limit of {FORCE_LIMIT_N:g} N"),
    "no_slew_limit": ("slew limit", "against a configured slew limit"),
    "faults_not_latched": ("fault latching", "stay latched until ClearFaults"),
    "moves_while_inactive": ("inactive", "rendered while INACTIVE"),
    "force_at_power_up": ("power-up force", "before any Enable"),
    "keeps_force_on_unplug": ("unplug", "stayed ACTIVE"),
    "wrong_protocol_version": ("handshake", "speaks protocol version 2"),
    "bad_crc": ("handshake", "failed their CRC"),
}


def test_every_violation_has_an_expectation() -> None:
    assert set(EXPECTED) == VIOLATIONS | {"bad_crc"}


@pytest.mark.parametrize("rule", sorted(EXPECTED))
def test_check_fails_each_violated_rule_with_its_sentence(rule: str) -> None:
    s, board = _session(frozenset({rule}))
    report = run_check(s)
    name, words = EXPECTED[rule]
    item = report.item(name)
    assert item.passed is False, "\n".join(report.lines())
    assert words in item.sentence
    assert not report.passed
    assert "FAILS" in report.lines()[-1]
    if rule in ("wrong_protocol_version", "bad_crc"):
        # Refused at the handshake: the motor was never enabled.
        assert "motor was not enabled" in item.sentence
        assert all(i.passed is None for i in report.items[1:])
        assert board.firmware.lifecycle.name != "ACTIVE"


def test_check_without_confirmation_moves_nothing() -> None:
    s, board = _session(yes=False, x0_m=0.03)
    s.logging = True
    with pytest.raises(NotConfirmed):
        run_check(s)
    s.wait(0.2)
    assert s.log
    assert all(st.applied_force_n == 0.0 and not st.status & p.ST_ACTIVE for _, st in s.log)
    assert board.robot.x_m == 0.03
    assert board.firmware.applied_n == 0.0


def test_check_can_clear_faults_latched_from_before() -> None:
    s, _ = _session()
    s.handshake()
    s.link.send(p.ForceCommand(1, float("nan")))
    s.wait(0.01)
    assert s.last is not None and s.last.faults == p.F_BAD_COMMAND
    refused = run_check(Session(s.link, s.operator))
    assert "faults are latched (non-finite force command)" in refused.item("watchdog").sentence
    cleared = run_check(Session(s.link, s.operator), clear_faults=True)
    assert cleared.passed, "\n".join(cleared.lines())


# -- jog ------------------------------------------------------------------------------------------
def test_jog_controller_keys_move_and_clip_the_target() -> None:
    ctl = JogController(1000.0, 0.0, (-0.05, 0.05))
    assert ctl.key("right") and ctl.target_m == pytest.approx(0.01)
    ctl.key("]")
    ctl.key("+")
    assert ctl.target_m == pytest.approx(0.05)  # clipped to the bound
    ctl.key("[")
    ctl.key("[")
    ctl.key("-")
    assert ctl.target_m == pytest.approx(0.045)
    assert not ctl.key("q")


def test_jog_follows_the_keys_gently_and_disables_on_quit() -> None:
    s, board = _session(x0_m=0.0)
    script = [["right"]] * 5 + [[]] * 300 + [["-"]] * 2 + [[]] * 200 + [["q"]]
    s.logging = True
    ctl = jog(s, lambda: script.pop(0) if script else ["q"])
    # 5 × 10 mm right, then 2 × 10 mm back: 30 mm, reached within 1 mm, 3 N at most.
    assert ctl.target_m == pytest.approx(0.03)
    assert board.robot.x_m == pytest.approx(0.03, abs=0.001)
    assert max(abs(st.applied_force_n) for _, st in s.log) <= JogGains().limit_n
    assert not board.firmware.status & p.ST_ACTIVE
    assert board.firmware.applied_n == 0.0


def test_jog_refuses_a_faulted_board() -> None:
    s, _ = _session()
    s.handshake()
    s.link.send(p.ForceCommand(1, float("inf")))
    s.wait(0.01)
    with pytest.raises(CommissionError, match="--clear-faults"):
        jog(Session(s.link, s.operator), lambda: [])
