"""The hub's records work, driven without sockets: a room's typed record operations reach the
records in order, and expired sessions and tokens are purged on the records writer's timer."""

from __future__ import annotations

from pathlib import Path

import pytest

from game import protocol as p
from server.config import RoomConfig
from server.hub import Hub
from server.records import Store
from server.records_writer import PURGE_PERIOD_S, RecordsWriter
from tests.server.test_records import _h, _token_row


@pytest.mark.asyncio
async def test_a_trial_s_record_operations_reach_the_records_in_order(tmp_path: Path) -> None:
    store = Store(tmp_path / "records.sqlite")
    hub = Hub(store)
    try:
        config = RoomConfig(users=2, countdown_s=0.0, seconds=5.0, predictor="cvmp")
        room, _tokens = hub.create_room(config, None)
        now = hub.now()
        room.on_join(0, 1, now)
        room.on_join(1, 2, now)
        room.start_trial(now)
        hub.drain(room)
        for k in range(30):
            t = now + 0.01 * (k + 1)
            for slot in (0, 1):
                room.on_state(slot, p.State(k, t, 0.01 * slot, 0.0, 0.0, 0.0, 1.5, 0), t)
            room.tick(t)
        room.stop(now + 0.5)
        hub.drain(room)
        await hub.flush_records()

        [trial] = store.list_trials(room_id=room.id)
        assert (trial.number, trial.users, trial.status) == (1, 2, "stopped")
        # The room speaks server-clock seconds; the records keep wall-clock dates.
        assert trial.started_s == pytest.approx(hub.clock.wall(now))
        assert trial.ended_s == pytest.approx(hub.clock.wall(now + 0.5))
        log = store.trial_log(trial.id)
        assert len(log) == 60 and {row.slot for row in log} == {0, 1}
        assert [row.seq for row in log if row.slot == 1] == list(range(30))
        assert store.trial_frames(trial.id) != []
        assert store.trial_metrics(trial.id)["users"][1]["packets"] == 30
    finally:
        await hub.shutdown()
        store.close()


@pytest.mark.asyncio
async def test_expired_sessions_and_tokens_are_purged_once_a_period(tmp_path: Path) -> None:
    store = Store(tmp_path / "records.sqlite")
    t = store.add_therapist("ana", "scrypt$hash", 1.0)
    store.add_session(_h("old"), t.id, expires_s=100.0)
    store.add_session(_h("new"), t.id, expires_s=10_000.0)
    store.add_room("r1", "room", {}, None, 1.0)
    store.add_token(_h("tok-old"), "r1", "viewer", -1, 100.0)
    writer = RecordsWriter(store, wall=lambda t: t)
    try:
        # A session is still a row when asked about at a time before it expires.
        def held(label: str) -> bool:
            return store.session(_h(label), now_s=0.0) is not None

        assert writer.purge_if_due(50.0)  # the first tick purges at once; nothing has expired
        await writer.flush()
        assert held("old") and held("new")
        assert not writer.purge_if_due(50.0 + PURGE_PERIOD_S - 1.0)  # "old" expired, not yet due
        await writer.flush()
        assert held("old")
        assert writer.purge_if_due(50.0 + PURGE_PERIOD_S)
        await writer.flush()
        assert not held("old") and held("new")
        assert _token_row(store, _h("tok-old")) is None
    finally:
        writer.shutdown()
        store.close()


@pytest.mark.asyncio
async def test_a_room_another_node_adopted_is_let_go_without_a_record(tmp_path: Path) -> None:
    """This node was taken for dead and its room adopted elsewhere: the room ends here (motors
    off, its connections told to go on elsewhere) and writes nothing more — its trial's end is
    the adopter's to record (it was aborted there)."""
    store = Store(tmp_path / "records.sqlite")
    hub = Hub(store)
    try:
        config = RoomConfig(users=1, countdown_s=0.0, seconds=5.0, predictor="cvmp")
        room, tokens = hub.create_room(config, None)
        now = hub.now()
        room.on_join(0, 1, now)
        room.start_trial(now)
        hub.drain(room)
        await hub.flush_records()
        hub.release_room(room.id)
        await hub.flush_records()
        assert hub.live_room(room.id) is None and hub.lookup_token(tokens.terminals[0]) is None
        assert room.closed_reason == "the room moved to another node"
        [trial] = store.list_trials(room_id=room.id)
        assert trial.status == "running"  # no "stopped" end written here
        rec = store.room(room.id)
        assert rec is not None and rec.closed_s is None  # the room is not closed: it lives on
        hub.release_room(room.id)  # twice: nothing to do
    finally:
        await hub.shutdown()
        store.close()


@pytest.mark.asyncio
async def test_a_hub_on_the_records_of_a_killed_one_reopens_its_room(tmp_path: Path) -> None:
    store = Store(tmp_path / "records.sqlite")
    first = Hub(store)
    config = RoomConfig(users=1, countdown_s=0.0, seconds=5.0, predictor="cvmp")
    room, tokens = first.create_room(config, None)
    now = first.now()
    room.on_join(0, 1, now)
    room.start_trial(now)
    for k in range(150):  # 1.5 s of states: one flush at 1 s, the rest never handed over
        t = now + 0.01 * (k + 1)
        room.on_state(0, p.State(k, t, 0.0, 0.0, 0.0, 0.0, 1.0, 0), t)
        room.tick(t)
        first.drain(room)
    await first.flush_records()
    first.writer.shutdown()  # the process died here: no STOP, no end, no close

    second = Hub(store)
    try:
        [again] = await second.reopen_rooms()
        assert again.id == room.id and again.config == config and again.trials_done == 1
        assert again.trial is None and not again.autostart
        rec = second.lookup_token(tokens.terminals[0])
        assert rec is not None and (rec.room_id, rec.role, rec.slot) == (room.id, "terminal", 0)
        assert second.join_tokens(room.id) is None  # only the hashes were kept
        [trial] = store.list_trials(room_id=room.id)
        log = store.trial_log(trial.id)
        assert 95 <= len(log) <= 105  # the first second's rows: up to the flush, no further
        # Aborted at that flush, which took the rows received up to its tick.
        assert trial.status == "aborted"
        assert trial.ended_s == pytest.approx(first.clock.wall(max(r.rx_s for r in log)))
        again.on_join(0, 7, second.now())
        assert again.start_trial(second.now()) == 2
    finally:
        await second.shutdown()
        store.close()
