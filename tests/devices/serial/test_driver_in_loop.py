"""The agent's 1 kHz loop (:class:`~devices.agent.haptic_loop.HapticLoop`) on the serial driver
and the emulator process: a whole trial, as ``haptinet agent --device serial:PATH`` runs one.

Judged in messages and states: the trial completes, the terminal publishes, the board was active
and rendered the terminal's commands during it, and the report says the motor was on.
"""

from __future__ import annotations

import time
from dataclasses import fields
from pathlib import Path

import pytest

from devices.agent import messages as m
from devices.agent.device_spec import parse_device_spec
from devices.agent.haptic_loop import HapticLoop
from devices.serial import protocol as p
from devices.serial.driver import SerialDriver
from game.protocol import Start
from tests.devices.serial.driver_kit import (
    PATIENCE_S,
    calibration,
    emulator,
    home,
    save_calibration_dir,
)


def test_a_solo_trial_runs_on_the_board_through_the_agents_loop(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    directory = save_calibration_dir(tmp_path / "calibration", calibration(1))
    monkeypatch.setenv("HAPTINET_CALIBRATION_DIR", str(directory))
    with emulator("--person", "healthy") as (_, path):
        home(path)
        warnings: list[str] = []
        driver = SerialDriver(parse_device_spec(f"serial:{path}"), warn=warnings.append)
        driver.host.record = []
        out: list[m.Msg] = []
        core = HapticLoop(driver, out.append, device_text=f"serial:{path}", report_period_s=0.5)
        now = time.monotonic()
        core.handle((m.WELCOME, "R1", 0, 1), now)
        core.handle((m.OFFSET, 0.0), now)
        core.handle((m.LINK, True), now)
        start = Start(
            trial=1, t0=now + 0.3, seconds=2.0, condition="solo", users=1, slot=0,
            resistance_n=10.0, predictor="cvmp", trajectory="multisine", trajectory_seed=3,
            x0=0.0,
        )  # fmt: skip
        core.handle((m.START, *(getattr(start, f.name) for f in fields(start))), now)
        k = 0
        deadline = time.monotonic() + PATIENCE_S
        t_next = time.monotonic()
        while not any(x[0] == m.ENDED for x in out):
            assert time.monotonic() < deadline, "the trial never ended"
            k += 1
            if k % 25 == 0:
                core.handle((m.HB,), time.monotonic())
            t_next += 0.001
            delay = t_next - time.monotonic()
            if delay > 0:
                time.sleep(delay)
            core.tick(t_next, max(0.0, time.monotonic() - t_next))
        core.shutdown()
    ended = [x for x in out if x[0] == m.ENDED]
    assert ended == [(m.ENDED, 1, "complete")]
    assert len([x for x in out if x[0] == m.STATE]) > 150  # 100 Hz for 2 s, less a late tick
    reports = [x for x in out if x[0] == m.REPORT]
    assert any(r[-1] for r in reports)  # "motors enabled" while the trial ran
    states = driver.host.record
    assert states is not None
    active = [s for s in states if s.status & p.ST_ACTIVE]
    assert len(active) > 1500 and not any(s.faults for s in states)
    # The terminal's forces reached the motor: the board rendered non-zero commands.
    assert sum(1 for s in active if s.applied_force_n != 0.0) > 500
    assert not driver.device.enabled  # shut down: motor off
    assert driver.refusal is None and not [w for w in warnings if "fault" in w]
