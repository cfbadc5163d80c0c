"""The hub's records work, driven without sockets: a room's typed record operations reach the
records in order, and expired sessions and tokens are purged on the records writer's timer."""

from __future__ import annotations

from pathlib import Path
from typing import Any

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


class _FakeCluster:
    """What the hub tells a cluster node about its rooms, in order (server.hub.ClusterNodeLike)."""

    node_id = "node-a"

    def __init__(self) -> None:
        self.calls: list[tuple[str, str, object]] = []

    async def room_created(self, room_id: str, summary: dict[str, Any], tokens: Any) -> None:
        self.calls.append(("created", room_id, (summary["state"], len(tokens))))

    async def room_listed(self, room_id: str, summary: dict[str, Any]) -> None:
        self.calls.append(("listed", room_id, summary["state"]))

    async def room_closed(self, room_id: str) -> None:
        self.calls.append(("closed", room_id, None))

    async def locate(self, token_hash: str) -> None:
        return None

    async def rooms(self) -> list[dict[str, Any]]:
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
