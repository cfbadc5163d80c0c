"""The room as a sans-IO state machine: lifecycle, relay delay, STOP, drops — no sockets."""

from __future__ import annotations

import orjson
import pytest

from game import protocol as p
from game.conditions import Condition
from server.config import ConfigError, Phase, RoomConfig
from server.record_ops import ProgressSaved, TrialEnded, TrialStarted
from server.room import Room, RoomError, RoomEvent, RoomState, next_state


def _room(**kw: object) -> Room:
    base: dict[str, object] = {"users": 3, "countdown_s": 0.0, "seconds": 3.0, "predictor": "cvmp"}
    base.update(kw)
    return Room("r1", RoomConfig(**base), now_s=1000.0)  # type: ignore[arg-type]


def _sent(room: Room) -> list[tuple[int, dict[str, object]]]:
    out = [(k, orjson.loads(b)) for k, b in room.outbox]
    room.outbox.clear()
    return out


def _join_all(room: Room, t: float = 1000.0) -> None:
    for i in range(room.config.users):
        room.on_join(i, 100 + i, t)


def _last_end(room: Room) -> TrialEnded:
    """The last trial end handed to the records (a complete trial's progress follows it)."""
    ends = [op for op in room.records if isinstance(op, TrialEnded)]
    assert ends, room.records
    return ends[-1]


S, E = RoomState, RoomEvent
#: The lifecycle as a room must follow it, written out here rather than read from server.room:
#: (state, event) → next state; every pair not listed must be refused.
LIFECYCLE = {
    (S.CREATED, E.OPENED): S.LOBBY,
    (S.LOBBY, E.ALL_TERMINALS_PRESENT): S.READY,
    (S.READY, E.TERMINAL_MISSING): S.LOBBY,
    (S.READY, E.TRIAL_STARTED): S.RUNNING,
    (S.RESULTS, E.TRIAL_STARTED): S.RUNNING,
    (S.RUNNING, E.TRIAL_COMPLETED): S.RESULTS,
    (S.RUNNING, E.STOPPED): S.RESULTS,
    (S.RUNNING, E.THERAPIST_PAUSED): S.RESULTS,
    (S.RUNNING, E.TERMINAL_DROPPED): S.LOBBY,
    (S.CREATED, E.CLOSED): S.CLOSED,
    (S.LOBBY, E.CLOSED): S.CLOSED,
    (S.READY, E.CLOSED): S.CLOSED,
    (S.RUNNING, E.CLOSED): S.CLOSED,
    (S.RESULTS, E.CLOSED): S.CLOSED,
}


@pytest.mark.parametrize("state", list(RoomState))
@pytest.mark.parametrize("event", list(RoomEvent))
def test_every_state_and_event_moves_as_the_lifecycle_says_or_is_refused(
    state: RoomState, event: RoomEvent
) -> None:
    expected = LIFECYCLE.get((state, event))
    if expected is None:
        with pytest.raises(RoomError, match=f"room that is {state.value} cannot take"):
            next_state(state, event)
    else:
        assert next_state(state, event) is expected


def test_room_is_ready_only_when_every_terminal_is_present() -> None:
    room = _room()
    assert room.state is RoomState.LOBBY
    room.on_join(0, 100, 1000.0)
    room.on_join(1, 101, 1000.0)
    with pytest.raises(RoomError, match="waiting for terminals"):
        room.start_trial(1000.0)
    room.on_join(2, 102, 1000.0)
    assert room.state is RoomState.READY
    room.on_drop(1, 101, 1000.1)
    assert room.state is RoomState.LOBBY


def test_start_sends_each_terminal_its_slot_and_a_common_t0() -> None:
    room = _room(countdown_s=3.0)
    _join_all(room)
    _sent(room)
    number = room.start_trial(1000.0)
    starts = [m for _, m in _sent(room) if m["type"] == "start"]
    assert number == 1 and room.state is RoomState.RUNNING
    assert sorted(m["slot"] for m in starts) == [0, 1, 2]
    assert {m["t0"] for m in starts} == {1003.0}
    assert isinstance(room.records[0], TrialStarted)


def test_relay_waits_for_the_emulated_delay_of_each_link() -> None:
    room = _room(latency="30ms", pair_latency=[[0, 2, "50ms"]])
    _join_all(room)
    room.start_trial(1000.0)
    _sent(room)
    room.on_state(0, p.State(1, 1000.0, 0.01, 0.0, 0.01, 0.0, 1.0, 0), 1000.0)
    assert _sent(room) == []  # nothing goes out before the delay
    assert room.next_due() == pytest.approx(1000.030)
    room.poll(1000.029)
    assert _sent(room) == []
    room.poll(1000.0300)
    got = _sent(room)
    assert [(k, m["type"], m["slot"]) for k, m in got] == [(101, "partner", 0)]
    room.poll(1000.0499)
    assert [k for k, _ in _sent(room)] == [102]  # slot 2 is 50 ms away


def test_a_terminal_never_receives_its_own_state() -> None:
    room = _room()
    _join_all(room)
    room.start_trial(1000.0)
    _sent(room)
    room.on_state(1, p.State(1, 1000.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0), 1000.0)
    assert sorted(k for k, _ in _sent(room)) == [100, 102]


def test_stop_reaches_every_terminal_at_once_and_ends_the_autostart_loop() -> None:
    room = _room(latency="50ms", autostart=True)
    _join_all(room)
    room.tick(1000.0)  # autostart
    assert room.state is RoomState.RUNNING
    _sent(room)
    room.stop(1000.5)
    stops = [k for k, m in _sent(room) if m["type"] == "stop"]
    assert sorted(stops) == [100, 101, 102]  # no emulated delay on STOP
    assert room.state is RoomState.RESULTS
    assert _last_end(room).status == "stopped"
    room.tick(1010.0)
    assert room.state is RoomState.RESULTS  # a timer must not undo a therapist's STOP


def test_a_room_of_six_relays_each_state_to_the_five_partners_and_scores_them_all() -> None:
    room = _room(users=6, seconds=2.0)
    _join_all(room)
    assert room.state is RoomState.READY
    room.start_trial(1000.0)
    starts = [m for _, m in _sent(room) if m["type"] == "start"]
    assert sorted(m["slot"] for m in starts) == list(range(6))
    assert {m["users"] for m in starts} == {6}
    t = 1000.0
    for k in range(1, 220):
        t = 1000.0 + k * 0.01
        for i in range(6):
            room.on_state(i, p.State(k, t, 0.0, 0.0, 0.0, 0.0, 1.0 + i, 0), t)
        room.poll(t)
        if k == 1:
            got = _sent(room)
            partners = sorted((k_, m["slot"]) for k_, m in got if m["type"] == "partner")
            # Every terminal hears the five others, never itself.
            assert partners == sorted((100 + j, i) for i in range(6) for j in range(6) if j != i)
        room.tick(t)
        if room.state is RoomState.RESULTS:
            break
    end = _last_end(room)
    assert [u["applied_force_n"] for u in end.user_metrics] == [1.0, 2.0, 3.0, 4.0, 5.0, 6.0]
    assert end.room_metrics["resultant_force_n"] == pytest.approx(21.0)


def test_trial_completes_with_metrics_and_the_loop_starts_the_next_after_rest() -> None:
    room = _room(autostart=True, rest_s=1.0, seconds=2.0)
    _join_all(room)
    room.tick(1000.0)
    t = 1000.0
    for k in range(1, 220):
        t = 1000.0 + k * 0.01
        for i in range(3):
            room.on_state(i, p.State(k, t, 0.0, 0.0, 0.0, 0.0, 2.0, 0), t)
        room.tick(t)
        if room.state is RoomState.RESULTS:
            break
    assert room.state is RoomState.RESULTS
    end = _last_end(room)
    assert end.status == "complete"
    room_m, user_m = end.room_metrics, end.user_metrics
    assert [u["applied_force_n"] for u in user_m] == [2.0, 2.0, 2.0]
    assert room_m["resultant_force_n"] == pytest.approx(6.0)
    room.tick(t + 0.5)
    assert room.state is RoomState.RESULTS
    room.tick(t + 1.01)
    assert room.state is RoomState.RUNNING and room.trial is not None
    assert room.trial.number == 2


def test_drop_pauses_or_continues_as_configured_and_reconnect_resumes() -> None:
    paused = _room(on_drop="pause")
    _join_all(paused)
    paused.start_trial(1000.0)
    paused.on_drop(1, 101, 1000.5)
    assert paused.state is RoomState.LOBBY
    assert _last_end(paused).status == "paused"

    going = _room(on_drop="continue")
    _join_all(going)
    going.start_trial(1000.0)
    _sent(going)
    going.on_drop(1, 101, 1000.5)
    assert going.state is RoomState.RUNNING
    events = [m for _, m in _sent(going) if m["type"] == "event"]
    assert {m["kind"] for m in events} == {"partner_dropped"}
    going.on_join(1, 201, 1001.0)  # the same slot back on a new connection
    got = _sent(going)
    resumed = [m for k, m in got if k == 201 and m["type"] == "start"]
    assert resumed and resumed[0]["trial"] == 1 and going.slots[1].reconnects == 1


def test_reconnect_window_expiry_frees_the_slot() -> None:
    room = _room(reconnect_window_s=5.0)
    _join_all(room)
    room.on_drop(2, 102, 1000.0)
    room.tick(1004.0)
    assert room.slots[2].dropped_at_s is not None
    room.tick(1005.5)
    assert room.slots[2].dropped_at_s is None and not room.slots[2].present


def test_a_second_connection_for_a_slot_replaces_the_first() -> None:
    room = _room()
    room.on_join(0, 100, 1000.0)
    room.on_join(0, 200, 1001.0)
    assert [(k, c) for k, c, _ in room.to_close] == [(100, 4000)]
    assert room.slots[0].key == 200
    room.on_drop(0, 100, 1001.1)  # the old socket's close must not drop the new one
    assert room.slots[0].present


def test_closed_room_refuses_everything() -> None:
    room = _room()
    _join_all(room)
    room.close(1000.0)
    assert room.state is RoomState.CLOSED
    assert sorted(k for k, _, _ in room.to_close) == [100, 101, 102]
    with pytest.raises(RoomError):
        room.on_join(0, 300, 1001.0)
    with pytest.raises(RoomError):
        room.start_trial(1001.0)


@pytest.mark.parametrize(
    ("field", "value", "needle"),
    [
        ("users", 0, "users"),
        ("users", 7, "users"),
        ("users", 2.0, "users"),
        ("latency", "fast", "latency"),
        ("predictor", "magic", "predictor"),
        ("seconds", float("nan"), "seconds"),
        ("on_drop", "explode", "on_drop"),
        (
            "plan",
            [
                {"phase": "a", "condition": "solo", "trials": 0},
                {"phase": "b", "condition": "haptic", "trials": 1},
            ],
            "plan",
        ),
        ("plan", [{"phase": "a", "condition": "telepathic", "trials": 1}], "plan"),
    ],
)
def test_room_config_names_the_bad_field(field: str, value: object, needle: str) -> None:
    with pytest.raises(ConfigError, match=needle):
        RoomConfig.from_json({field: value})


def test_room_config_round_trips_through_json() -> None:
    cfg = RoomConfig(
        users=2, latency="intercity-ab", pair_latency=((0, 1, "10ms"),), patients=("P01", "")
    )
    assert RoomConfig.from_json(orjson.loads(orjson.dumps(cfg.to_json()))) == cfg
    assert cfg.link_profile(1, 0).delay_ms == 10.0
    assert cfg.patient(1) is None and cfg.patient(0) == "P01"


def test_a_session_plan_runs_its_phases_in_order_with_parallel_solo_games() -> None:
    room = _room(
        autostart=True,
        rest_s=0.0,
        seconds=2.0,
        users=2,
        plan=(Phase("baseline", Condition.SOLO, 1), Phase("training", Condition.HAPTIC, 1)),
    )
    _join_all(room)
    phases: list[tuple[str, str, int, int]] = []
    events: list[str] = []
    t = 1000.0
    for k in range(1, 700):
        t = 1000.0 + k * 0.01
        room.tick(t)
        for key, m in _sent(room):
            if m["type"] == "start" and key == 100:
                phases.append((room.trial.phase.name, m["condition"], m["users"], m["slot"]))  # type: ignore[union-attr]
            if m["type"] == "event" and key == 100:
                events.append(m["kind"])
        if room.trial is not None:
            for i in range(2):
                # Slot 0 sits on the target, slot 1 far away: in solo games they score apart.
                x = room.trial.referees[0].target.position(t - room.trial.t0_s) if i == 0 else 0.25
                room.on_state(i, p.State(k, t, x, 0.0, x, 0.0, 1.0, 0), t)
            relayed = [m for _, m in _sent(room) if m["type"] == "partner"]
            if room.trial is not None and room.trial.phase.name == "baseline":
                assert relayed == []  # solo games: no coupling, no relay
        if room.phase is None:
            break
    assert phases == [("baseline", "solo", 1, 0), ("training", "haptic", 2, 0)]
    assert events.count("phase_end") == 2 and room.phase is None
    with pytest.raises(RoomError, match="plan is complete"):
        room.start_trial(t + 1.0)
    ends = [op for op in room.records if isinstance(op, TrialEnded)]
    baseline_users = ends[0].user_metrics
    assert baseline_users[0]["score"] > baseline_users[1]["score"]
    starts = [op.phase for op in room.records if isinstance(op, TrialStarted)]
    assert starts == ["baseline", "training"]


def test_pause_by_the_therapist_repeats_the_trial() -> None:
    room = _room(plan=(Phase("training", Condition.HAPTIC, 2),))
    _join_all(room)
    room.start_trial(1000.0)
    room.pause(1001.0)
    assert room.state is RoomState.RESULTS and room.plan.complete == 0
    assert _last_end(room).status == "paused"
    with pytest.raises(RoomError, match="no trial"):
        room.pause(1002.0)


# -- reopening (a restart, or a cluster node adopting a dead node's room) ----------------------


def _run_to_end(room: Room, t: float) -> float:
    """Tick the running trial until it ends (states from every slot); the time it ended."""
    k = 0
    while room.trial is not None:
        k += 1
        t += 0.01
        for i in range(room.config.users):
            room.on_state(i, p.State(k, t, 0.0, 0.0, 0.0, 0.0, 1.0, 0), t)
        room.tick(t)
        assert k < 1000, "the trial did not end"
    return t


def test_progress_is_handed_to_the_records_when_it_changes_and_a_room_reopens_there() -> None:
    plan = (Phase("baseline", Condition.SOLO, 1), Phase("training", Condition.HAPTIC, 2))
    room = _room(users=2, plan=plan, autostart=True, rest_s=0.0, seconds=2.0)
    _join_all(room)
    room.tick(1000.0)  # the plan runs by itself: trial 1 (baseline) starts
    started = [op for op in room.records if isinstance(op, ProgressSaved)]
    assert [(op.number, op.plan["index"], op.plan["complete"]) for op in started] == [(1, 0, 0)]
    t = _run_to_end(room, 1000.0)  # baseline complete: the plan moves on to training
    room.tick(t + 0.01)  # trial 2 starts
    room.answered("baseline", 0)
    t = _run_to_end(room, t + 0.01)
    room.stop(t)  # nothing running: STOP changes nothing the plan counts
    saved = [op for op in room.records if isinstance(op, ProgressSaved)]
    assert saved[-1] == room.progress()
    assert [(op.number, op.plan["index"], op.plan["complete"]) for op in saved] == [
        (1, 0, 0),
        (1, 1, 0),  # trial 1 complete, the baseline phase ended
        (2, 1, 0),  # trial 2 started
        (2, 1, 0),  # slot 0 answered the baseline questionnaire
        (2, 1, 1),  # trial 2 complete
    ]
    assert saved[-1].plan["answered"] == {"0": [0]}

    # The server died here: the room is rebuilt from the last progress the records have.
    last = saved[-1]
    again = Room.reopened("r1", room.config, 5.0, last.number, last.plan)
    assert again.state is RoomState.LOBBY and not again.autostart  # a person starts it
    assert again.plan.snapshot() == room.plan.snapshot() and again.trials_done == 2
    assert again.plan.waiting() == [(0, [1])]  # slot 1 still owes the baseline answers
    _join_all(again, 6.0)
    again.tick(6.0)
    assert again.trial is None  # no autostart after a reopen
    assert again.start_trial(6.1, skip_questionnaires=True) == 3
    assert again.trial is not None and again.trial.in_phase == 2  # training's second trial

    with pytest.raises(ValueError, match="does not have"):
        Room.reopened("r1", _room(users=2).config, 5.0, 2, last.plan)  # a one-phase plan
