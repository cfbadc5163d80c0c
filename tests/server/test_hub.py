"""The hub's records work, driven without sockets: a room's typed record operations reach the
records in order, and expired sessions and tokens are purged on the records writer's timer."""

from __future__ import annotations

import math
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import pytest

from game import protocol as p
from server.config import RoomConfig
from server.hub import Hub
from server.record_ops import RecordOp
from server.records import LogRow, Store
from server.records_writer import PURGE_PERIOD_S, RecordsWriter
from server.room import Room
from tests.server.test_records import _bits, _h, _stored_log, _token_row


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
async def test_a_trial_s_states_are_stored_as_blocks_and_read_back_as_received(
    tmp_path: Path,
) -> None:
    """The server's path: each state into the room's flat buffer (Trial.observe), one block a
    flush (flush_ops), written as it is by the records writer; read back, the same rows as the
    packets sent, bit for bit."""
    store = Store(tmp_path / "records.sqlite")
    hub = Hub(store)
    try:
        config = RoomConfig(users=3, countdown_s=0.0, seconds=5.0, predictor="cvmp")
        room, _tokens = hub.create_room(config, None)
        now = hub.now()
        for slot in range(3):
            room.on_join(slot, slot + 1, now)
        room.start_trial(now)
        assert room.trial is not None
        t0 = room.trial.t0_s
        hub.drain(room)
        sent: list[LogRow] = []
        for k in range(250):  # 2.5 s: flushed at 1 s, 2 s and at the stop
            t = now + 0.01 * (k + 1)
            for slot in range(3):
                # Awkward values on purpose (-0.0, subnormals, thirds): only an exact store
                # keeps them. Received 3 ms after it was sent.
                msg = p.State(
                    k + 1,
                    t,
                    math.sin(k + slot) / 3,
                    -0.0 if k % 7 == 0 else k / 3e4,
                    5e-324 * k,
                    -1 / (k + 3),
                    math.pi * slot,
                    k % 4,
                )
                room.on_state(slot, msg, t + 0.003)
                sent.append(
                    LogRow(slot, msg.seq, msg.t, msg.t - t0, t + 0.003, msg.x, msg.v, msg.bx,
                           msg.bv, msg.f, msg.flags)
                )  # fmt: skip
            room.tick(t + 0.005)
        room.stop(now + 2.6)
        hub.drain(room)
        await hub.flush_records()

        [trial] = store.list_trials(room_id=room.id)
        blocks, old_rows = _stored_log(store, trial.id)
        assert old_rows == 0 and len(blocks) == 3
        assert sum(n for n, _size in blocks) == 750
        assert _bits(store.trial_log(trial.id)) == _bits(sent)
    finally:
        await hub.shutdown()
        store.close()


@pytest.mark.asyncio
async def test_each_flush_reaches_the_records_in_one_call(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """The records writer hands a flush (block, frames, its time) to the store as one call, one
    transaction (Store.append_flush), never piece by piece."""
    store = Store(tmp_path / "records.sqlite")
    calls: list[str] = []
    for name in ("append_flush", "append_log_block", "append_frames", "mark_flushed"):
        real = getattr(store, name)

        def spy(*args: Any, _name: str = name, _real: Any = real) -> Any:
            calls.append(_name)
            return _real(*args)

        monkeypatch.setattr(store, name, spy)
    hub = Hub(store)
    try:
        config = RoomConfig(users=1, countdown_s=0.0, seconds=5.0, predictor="cvmp")
        room, _tokens = hub.create_room(config, None)
        now = hub.now()
        room.on_join(0, 1, now)
        room.start_trial(now)
        for k in range(250):  # 2.5 s: flushed at 1 s and 2 s
            t = now + 0.01 * (k + 1)
            room.on_state(0, p.State(k + 1, t, 0.0, 0.0, 0.0, 0.0, 1.0, 0), t)
            room.tick(t)
            hub.drain(room)
        await hub.flush_records()
        assert calls == ["append_flush", "append_flush"]
        [trial] = store.list_trials(room_id=room.id)
        assert len(store.trial_log(trial.id)) == 200  # the rows up to the second flush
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
async def test_the_tick_slices_tick_every_room_once_per_period_and_spread_them(
    tmp_path: Path,
) -> None:
    """Slice k of the 100 Hz tick runs only its own rooms; over the five slices of one period
    every live room ticks exactly once, the rooms spread evenly, and a closed room's place is
    given to the next room."""
    store = Store(tmp_path / "records.sqlite")
    hub = Hub(store)
    try:
        rooms = [hub.create_room(RoomConfig(users=1), None)[0] for _ in range(12)]
        ticked: list[str] = []
        for r in rooms:
            r.tick = lambda _now, rid=r.id: ticked.append(rid)  # type: ignore[method-assign]
        n = hub.ticker.slices
        assert n == 5
        per_slice = []
        for k in range(n):
            before = len(ticked)
            hub._tick(k)
            per_slice.append(len(ticked) - before)
        assert sorted(ticked) == sorted(r.id for r in rooms)  # each once
        assert max(per_slice) - min(per_slice) <= 1  # 12 rooms over 5 slices: 3,3,2,2,2
        # The next period ticks the same rooms in the same slices.
        again: list[list[str]] = []
        for k in range(n):
            start = len(ticked)
            hub._tick(k)
            again.append(ticked[start:])
        first: list[list[str]] = []
        pos = 0
        for c in per_slice:
            first.append(ticked[pos : pos + c])
            pos += c
        assert again == first
        # A closed room frees its slice: a new room takes the emptiest one.
        emptiest = per_slice.index(min(per_slice))
        freed = next(i for i, ids in enumerate(first) if ids and i != emptiest)
        hub.close_room(rooms[[r.id for r in rooms].index(first[freed][0])], "test")
        new, _ = hub.create_room(RoomConfig(users=1), None)
        new.tick = lambda _now: ticked.append(new.id)  # type: ignore[method-assign]
        loads = list(per_slice)
        loads[freed] -= 1
        expected = loads.index(min(loads))
        slice_of_new = []
        for k in range(n):
            start = len(ticked)
            hub._tick(k)
            if new.id in ticked[start:]:
                slice_of_new.append(k)
        assert slice_of_new == [expected]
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


def test_the_server_event_loop_choice(monkeypatch: pytest.MonkeyPatch) -> None:
    import sys

    import uvloop

    from server.cli import event_loop_factory

    assert event_loop_factory("auto") is uvloop.new_event_loop
    assert event_loop_factory("uvloop") is uvloop.new_event_loop
    assert event_loop_factory("asyncio") is None
    monkeypatch.setitem(sys.modules, "uvloop", None)  # as if it were not installed
    assert event_loop_factory("auto") is None  # falls back to asyncio's own loop
    with pytest.raises(SystemExit, match="uvloop is not installed"):
        event_loop_factory("uvloop")


class _FakeCluster:
    """What the hub tells a cluster node about its rooms, in order (server.hub.ClusterNodeLike)."""

    node_id = "node-a"

    def __init__(self) -> None:
        self.calls: list[tuple[str, str, object]] = []

    async def room_created(
        self, room: Room, therapist_id: int | None, created_s: float, summary: dict[str, Any],
        tokens: Any,
    ) -> None:  # fmt: skip
        self.calls.append(("created", room.id, (summary["state"], len(tokens))))

    async def room_listed(self, room_id: str, summary: dict[str, Any]) -> None:
        self.calls.append(("listed", room_id, summary["state"]))

    async def room_closed(self, room_id: str) -> None:
        self.calls.append(("closed", room_id, None))

    def saw_records(self, ops: Sequence[RecordOp]) -> None:
        pass

    async def locate(self, token_hash: str) -> None:
        return None

    async def in_transit(self, token_hash: str) -> bool:
        return False

    async def rooms(self) -> list[dict[str, Any]]:
        return []

    async def node_urls(self) -> list[str]:
        return []


@pytest.mark.asyncio
async def test_clustered_the_hub_lists_a_room_when_it_changes_and_every_room_on_a_relist(
    tmp_path: Path,
) -> None:
    store = Store(tmp_path / "records.sqlite")
    hub = Hub(store)
    fake = _FakeCluster()
    hub.cluster = fake
    try:
        room, _ = await hub.open_room(RoomConfig(users=1), None)
        other, _ = await hub.open_room(RoomConfig(users=1), None)
        # With its tokens (terminal, patient, viewer), and not listed again as a change.
        assert fake.calls == [
            ("created", room.id, ("lobby", 3)),
            ("created", other.id, ("lobby", 3)),
        ]
        await hub.sync_listings()
        assert len(fake.calls) == 2  # nothing changed: nothing written
        room.on_join(0, 1, hub.now())  # the room is ready now
        await hub.sync_listings()
        assert fake.calls[2:] == [("listed", room.id, "ready")]
        await hub.sync_listings(relist=True)  # a Redis that forgot gets every room back
        assert sorted(fake.calls[3:]) == sorted(
            [("listed", room.id, "ready"), ("listed", other.id, "lobby")]
        )
        del fake.calls[:]
        hub.close_room(room, "done")
        await hub.sync_listings()  # with the close's own sync: told once, whichever runs first
        assert fake.calls == [("closed", room.id, None)]
    finally:
        await hub.shutdown()
        store.close()
