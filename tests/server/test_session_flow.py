"""Where the session is (the room's one source of truth the dashboard and the patient page read),
and the questionnaires keyed by (phase, slot): one answer each, only after a phase that ended."""

from __future__ import annotations

import asyncio
from pathlib import Path
from typing import Any

import aiohttp
import pytest

from game.conditions import Condition
from server.config import Phase, RoomConfig
from server.room import Room, RoomError
from server.trial_run import QuestionnaireRefused
from tests.server.harness import (
    create_room,
    hello,
    recv_until,
    running_server,
    state_frame,
    therapist_session,
)

PLAN = (
    Phase("baseline", Condition.SOLO, 1),
    Phase("training", Condition.HAPTIC, 2),
    Phase("post-test", Condition.SOLO, 1),
)


def _room() -> Room:
    cfg = RoomConfig(users=2, countdown_s=0.0, seconds=2.0, predictor="cvmp", plan=PLAN)
    room = Room("r1", cfg, now_s=1000.0)
    for i in range(2):
        room.on_join(i, 100 + i, 1000.0)
    return room


class Clock:
    t = 1000.0


def _run_to_end(room: Room, clock: Clock) -> None:
    """Tick the room at 100 Hz until its trial has ended (a 2-s trial: ~200 ticks)."""
    for _ in range(400):
        clock.t += 0.01
        room.tick(clock.t)
        if room.trial is None:
            return
    raise AssertionError("the trial did not end within 400 ticks")


def _where(room: Room, clock: Clock) -> dict[str, Any]:
    session: dict[str, Any] = room.status(clock.t)["session"]
    # The patient page reads the same object from the viewers' frame.
    assert room.view_frame(clock.t)["session"] == session
    return session


def _shown(s: dict[str, Any]) -> tuple[Any, ...] | None:
    t = s["trial"]
    return None if t is None else (t["phase"], t["number"], t["of"], t["status"])


def _next(s: dict[str, Any]) -> tuple[Any, ...] | None:
    n = s["next"]
    return None if n is None else (n["phase"], n["number"], n["of"])


def test_the_session_position_is_right_at_every_step_of_a_three_phase_plan() -> None:
    room, clock = _room(), Clock()
    s = _where(room, clock)
    assert (_shown(s), _next(s), s["done"], s["total"], s["trials_left"]) == (
        None,
        ("baseline", 1, 1),
        0,
        4,
        4,
    )
    assert [p["state"] for p in s["phases"]] == ["now", "next", "next"]

    room.start_trial(clock.t)
    s = _where(room, clock)
    assert _shown(s) == ("baseline", 1, 1, "running") and s["next"] is None
    _run_to_end(room, clock)
    s = _where(room, clock)
    assert _shown(s) == ("baseline", 1, 1, "complete")
    assert _next(s) == ("training", 1, 2) and (s["done"], s["trials_left"]) == (1, 3)
    assert [p["state"] for p in s["phases"]] == ["done", "now", "next"]
    assert [(q["phase"], q["answered"], q["waiting"]) for q in s["questionnaires"]] == [
        ("baseline", [], [0, 1])
    ]

    # Next while the patients answer is refused with who is missing; nothing starts.
    with pytest.raises(RoomError, match=r"baseline questionnaire from slot\(s\) 0, 1"):
        room.start_trial(clock.t)
    assert room.trial is None
    room.answered("baseline", 0)
    with pytest.raises(QuestionnaireRefused, match="already answered") as dup:
        room.check_answer("baseline", 0)
    assert dup.value.kind == "duplicate"
    for phase in ("training", "no-such-phase"):
        with pytest.raises(QuestionnaireRefused) as unknown:
            room.check_answer(phase, 1)
        assert unknown.value.kind == "unknown"
    with pytest.raises(RoomError, match=r"from slot\(s\) 1\."):
        room.start_trial(clock.t)
    room.answered("baseline", 1)
    assert _where(room, clock)["questionnaires"] == []

    # Training: trial 1 of 2 stopped, re-run as trial 1 of 2 again, then 2 of 2.
    room.start_trial(clock.t)
    assert _shown(_where(room, clock)) == ("training", 1, 2, "running")
    room.stop(clock.t)
    s = _where(room, clock)
    assert _shown(s) == ("training", 1, 2, "stopped") and s["stopped"] is True
    assert _next(s) == ("training", 1, 2) and s["trials_left"] == 3
    room.start_trial(clock.t)
    s = _where(room, clock)
    assert _shown(s) == ("training", 1, 2, "running") and s["stopped"] is False
    _run_to_end(room, clock)
    assert _next(_where(room, clock)) == ("training", 2, 2)
    room.start_trial(clock.t)
    assert _shown(_where(room, clock)) == ("training", 2, 2, "running")
    _run_to_end(room, clock)
    s = _where(room, clock)
    assert _next(s) == ("post-test", 1, 1) and s["phases"][1]["done"] == 2
    assert [q["phase"] for q in s["questionnaires"]] == ["training"]

    # Started anyway: the training questionnaire stays awaited through the post-test.
    room.start_trial(clock.t, skip_questionnaires=True)
    assert _shown(_where(room, clock)) == ("post-test", 1, 1, "running")
    _run_to_end(room, clock)
    s = _where(room, clock)
    assert s["complete"] is True and s["next"] is None and s["phase"] is None
    assert (s["done"], s["total"], s["trials_left"]) == (4, 4, 0)
    assert _shown(s) == ("post-test", 1, 1, "complete")
    assert [p["state"] for p in s["phases"]] == ["done", "done", "done"]
    assert [(q["phase"], q["waiting"]) for q in s["questionnaires"]] == [
        ("training", [0, 1]),
        ("post-test", [0, 1]),
    ]
    with pytest.raises(RoomError, match="plan is complete"):
        room.start_trial(clock.t, skip_questionnaires=True)


@pytest.mark.asyncio
async def test_duplicate_and_unknown_phase_answers_are_refused_and_nothing_is_stored(
    tmp_path: Path,
) -> None:
    async with running_server(tmp_path) as srv, therapist_session(srv.base) as s:
        room = await create_room(
            s,
            users=2,
            countdown_s=0,
            seconds=2,
            predictor="cvmp",
            plan=[
                {"phase": "baseline", "condition": "solo", "trials": 1},
                {"phase": "training", "condition": "haptic", "trials": 1},
            ],
        )
        rid = room["room"]["id"]
        conns = [(await hello(srv.ws_base, t))[0] for t in room["tokens"]["terminals"]]
        assert (await s.post(f"/api/rooms/{rid}/start", json={})).status == 200
        starts = [await recv_until(c, "start") for c in conns]
        # Until the baseline trial has ended (2 s of server time; the bound is generous).
        for k in range(1, 1500):
            now = srv.hub.now()
            for c in conns:
                await c.send(state_frame(k, now))
            st = await (await s.get(f"/api/rooms/{rid}")).json()
            if st["trial"] is None:
                break
            await asyncio.sleep(0.02)
        assert st["last_result"]["trial"] == starts[0]["trial"]
        assert st["session"]["questionnaires"][0]["waiting"] == [0, 1]

        patients = room["tokens"]["patients"]
        base = {"engagement": 4, "haptic_realism": 3}

        async def answer(slot: int, phase: str) -> tuple[int, str]:
            async with aiohttp.ClientSession(srv.base) as anon:
                r = await anon.post(
                    "/api/questionnaire",
                    json={"phase": phase, **base},
                    headers={"Authorization": f"Bearer {patients[slot]}"},
                )
                body = await r.json()
                return r.status, str(body.get("error", ""))

        assert (await answer(0, "baseline"))[0] == 201
        status, error = await answer(0, "baseline")
        assert status == 409 and "slot 0 has already answered the baseline" in error
        status, error = await answer(1, "no-such-phase")
        assert status == 400 and "no phase 'no-such-phase'" in error and "baseline" in error
        status, error = await answer(1, "training")  # a phase of the plan that has not ended
        assert status == 400 and "has not ended" in error
        res = await (await s.get(f"/api/rooms/{rid}/results")).json()
        stored = [(q["phase"], q["slot"]) for ph in res["phases"] for q in ph["questionnaires"]]
        assert stored == [("baseline", 0)]
        st = await (await s.get(f"/api/rooms/{rid}")).json()
        assert st["session"]["questionnaires"][0]["answered"] == [0]
        # Next while slot 1 answers: refused with a sentence; started once it says so.
        r = await s.post(f"/api/rooms/{rid}/next", json={})
        assert r.status == 409 and "slot(s) 1" in (await r.json())["error"]
        r = await s.post(f"/api/rooms/{rid}/next", json={"skip_questionnaires": True})
        assert r.status == 200
        assert (await answer(1, "baseline"))[0] == 201
        for c in conns:
            await c.close()


def test_the_autostart_loop_waits_for_the_answers_of_open_patient_screens_only() -> None:
    cfg = RoomConfig(
        users=2,
        countdown_s=0.0,
        seconds=2.0,
        predictor="cvmp",
        autostart=True,
        rest_s=0.0,
        plan=PLAN,
    )
    room, clock = Room("r1", cfg, now_s=1000.0), Clock()
    for i in range(2):
        room.on_join(i, 100 + i, clock.t)
    room.add_viewer(7, patient_slot=1)  # slot 1's patient screen
    room.add_viewer(8)  # a therapist's viewer: no answers to wait for
    assert room.status(clock.t)["patient_screens"] == [0, 1]
    room.tick(clock.t)  # the loop starts the baseline
    _run_to_end(room, clock)
    for _ in range(50):  # half a second of ticks: slot 1's screen owes the baseline answers
        clock.t += 0.01
        room.tick(clock.t)
    assert room.trial is None and _where(room, clock)["questionnaires"][0]["waiting"] == [0, 1]
    room.answered("baseline", 1)  # slot 0 has no screen open: the loop does not wait for it
    clock.t += 0.01
    room.tick(clock.t)
    assert room.trial is not None and room.trial.phase.name == "training"
    room.remove_viewer(7)
    assert room.status(clock.t)["patient_screens"] == [0, 0]


def _phases_run(room: Room, clock: Clock, ticks: int, after: int = 0) -> list[tuple[str, int]]:
    """Tick the room at 100 Hz for ``ticks``; the (phase, trial number) of each trial seen
    running whose number is above ``after``."""
    started: list[tuple[str, int]] = []
    for _ in range(ticks):
        clock.t += 0.01
        room.tick(clock.t)
        tr = room.trial
        if tr is not None and tr.number > after and (not started or started[-1][1] != tr.number):
            started.append((tr.phase.name, tr.number))
    return started


@pytest.mark.parametrize("pause_between_phases", [False, True])
def test_start_runs_the_plan_by_itself_holding_between_phases_when_asked(
    pause_between_phases: bool,
) -> None:
    # No patient screen is open, so the run awaits no answers (a therapist's Start does).
    cfg = RoomConfig(
        users=2,
        countdown_s=0.0,
        seconds=2.0,
        predictor="cvmp",
        rest_s=0.5,
        plan=PLAN,
        pause_between_phases=pause_between_phases,
    )
    room, clock = Room("r1", cfg, now_s=1000.0), Clock()
    for i in range(2):
        room.on_join(i, 100 + i, clock.t)
    assert _phases_run(room, clock, 300) == []  # no autostart: nothing runs before Start
    # Start (the hub's start_trials): the next trial now, then the plan runs on.
    room.start_trial(clock.t)
    room.run_plan()
    # 4 trials of 2 s with 0.5-s rests fit in 12 s of ticks many times over.
    runs = _phases_run(room, clock, 1200)
    if not pause_between_phases:
        assert runs == [("baseline", 1), ("training", 2), ("training", 3), ("post-test", 4)]
        assert room.plan.finished and not room.held_between_phases
        return
    # Held after the baseline: the status says so, and the next Start runs the training phase
    # (both its trials, by themselves), then holds again before the final test.
    assert runs == [("baseline", 1)]
    st = room.status(clock.t)
    assert (st["autostart"], st["held_between_phases"]) == (False, True)
    for slot in range(2):
        room.answered("baseline", slot)
    room.start_trial(clock.t)
    room.run_plan()
    assert not room.held_between_phases
    assert _phases_run(room, clock, 1200, after=1) == [("training", 2), ("training", 3)]
    assert room.held_between_phases and room.phase is not None
    room.start_trial(clock.t, skip_questionnaires=True)
    room.run_plan()
    _run_to_end(room, clock)
    # The plan is complete: no hold is shown for a phase that does not exist.
    assert room.plan.finished and not room.held_between_phases


def test_stop_ends_the_plans_run_and_a_refused_start_does_not_begin_one() -> None:
    room, clock = _room(), Clock()
    room.start_trial(clock.t)
    room.run_plan()
    room.stop(clock.t)
    assert not room.autostart
    assert _phases_run(room, clock, 600) == []  # a timer never undoes a STOP
    # The stopped baseline is re-run with Next (one trial): the run stays off after it.
    room.start_trial(clock.t)
    _run_to_end(room, clock)
    assert _phases_run(room, clock, 600) == []
    # Patients owe the baseline questionnaire on open screens: Start is refused, nothing runs.
    room.add_viewer(7, patient_slot=0)
    with pytest.raises(RoomError, match="still answering"):
        room.start_trial(clock.t)
    assert not room.autostart and room.trial is None


def test_the_hardware_a_terminal_says_is_recorded_for_each_trial_it_runs() -> None:
    from game import protocol as p
    from server.record_ops import DeviceReported
    from server.records import TrialDevice

    room, clock = _room(), Clock()
    board = p.Hardware("haptinet-linear-v1", "42", "1.2.0", "2026-12-15")
    room.start_trial(clock.t)
    room.records.clear()
    # Slot 0's agent says so during the first trial's countdown: recorded for that trial.
    room.on_hardware(0, board, clock.t)
    room.on_hardware(0, board, clock.t)  # said again (a reconnect): recorded once
    assert room.records == [
        DeviceReported("r1", 1, TrialDevice(0, "haptinet-linear-v1", "42", "1.2.0", "2026-12-15"))
    ]
    assert room.status(clock.t)["terminals"][0]["hardware"] == {
        "device_id": "haptinet-linear-v1",
        "serial_number": "42",
        "firmware": "1.2.0",
        "calibrated": "2026-12-15",
    }
    _run_to_end(room, clock)
    # The next trial records it at its start, without being told again; slot 1 never said.
    room.records.clear()
    room.start_trial(clock.t, skip_questionnaires=True)
    ops = [op for op in room.records if isinstance(op, DeviceReported)]
    assert [(op.number, op.device.slot, op.device.serial_number) for op in ops] == [(2, 0, "42")]
    # A new connection in the slot (another agent, maybe another board) must say it again.
    room.on_join(0, 555, clock.t)
    assert room.status(clock.t)["terminals"][0]["hardware"] is None
