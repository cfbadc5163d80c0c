"""Cluster nodes (server.cluster.node) with their hubs, in one process, on a private Redis and
shared PostgreSQL records: what happens to a room when its node crashes, stalls, restarts or
stops cleanly. No sockets: the rooms are driven through the hub as the handlers would."""

from __future__ import annotations

import asyncio
import time
from collections.abc import AsyncIterator, Awaitable, Callable

import pytest
import pytest_asyncio

from tests.server.cluster import require_modules

require_modules("redis", "psycopg")

from server.cluster.node import NODE_TTL_S, ClusterConfig, ClusterNode  # noqa: E402
from server.cluster.pg_records import PgStore  # noqa: E402
from server.config import RoomConfig  # noqa: E402
from server.hub import Hub  # noqa: E402
from server.room import Room  # noqa: E402
from tests.server.cluster.services import (  # noqa: E402
    PostgresService,
    RedisService,
)

#: Every wait is bounded by this: a dead node's TTL, a sweep or two, and a slow machine.
WAIT_S = 4 * NODE_TTL_S


class Nodes:
    """Hubs on the same records, each joined to the cluster as a node."""

    def __init__(self, redis: RedisService, pg: PostgresService, schema: str) -> None:
        self.redis, self.pg, self.schema = redis, pg, schema
        self.live: list[tuple[Hub, ClusterNode, PgStore]] = []

    async def start(self, node_id: str) -> Hub:
        store = PgStore(self.pg.dsn, schema=self.schema)
        hub = Hub(store)
        node = ClusterNode(ClusterConfig(self.redis.url, node_id, f"http://{node_id}:8080"))
        await node.start(
            hub.dashboards.publish, hub.dashboards.set_live, hub.adopt_room, hub.release_room
        )
        hub.cluster = node
        self.live.append((hub, node, store))
        return hub

    def _find(self, hub: Hub) -> tuple[Hub, ClusterNode, PgStore]:
        return next(entry for entry in self.live if entry[0] is hub)

    async def crash(self, hub: Hub) -> None:
        """The process dies: no goodbye, its heartbeat simply stops."""
        entry = self._find(hub)
        self.live.remove(entry)
        _hub, node, store = entry
        for task in node._tasks:
            task.cancel()
        await asyncio.gather(*node._tasks, return_exceptions=True)
        if node._subscriber is not None:
            await node._subscriber.stop()
        await node.directory.close()
        hub.writer.shutdown()
        store.close()

    async def stop(self, hub: Hub) -> None:
        """A clean stop, as ``haptinet serve`` does it on Ctrl-C."""
        entry = self._find(hub)
        self.live.remove(entry)
        _hub, node, store = entry
        await hub.shutdown()
        await node.stop()
        store.close()

    async def close(self) -> None:
        for hub, node, store in list(self.live):
            await hub.shutdown()
            await node.stop()
            store.close()
        self.live.clear()
        # The next test starts on an empty directory.
        import redis.asyncio as aioredis

        client = aioredis.Redis.from_url(self.redis.url)
        await client.flushdb()
        await client.aclose()


@pytest_asyncio.fixture
async def nodes(redis_srv: RedisService, pg: PostgresService, schema: str) -> AsyncIterator[Nodes]:
    n = Nodes(redis_srv, pg, schema)
    try:
        yield n
    finally:
        await n.close()


async def _until(what: str, pred: Callable[[], Awaitable[bool] | bool]) -> float:
    """Wait for ``pred``; how long it took."""
    t0 = time.monotonic()
    while True:
        got = pred()
        if not isinstance(got, bool):
            got = await got
        if got:
            return time.monotonic() - t0
        assert time.monotonic() - t0 < WAIT_S, f"timed out waiting for {what}"
        await asyncio.sleep(0.05)


async def _room_in_a_trial(hub: Hub) -> Room:
    room, _tokens = await hub.open_room(RoomConfig(users=1, countdown_s=0.0, seconds=30.0), None)
    room.on_join(0, 1, hub.now())
    assert hub.start_trials(room) == 1
    hub.drain(room)
    await hub.flush_records()
    return room


@pytest.mark.asyncio
async def test_a_crashed_nodes_room_is_adopted_and_the_stalled_node_lets_it_go(
    nodes: Nodes,
) -> None:
    a = await nodes.start("node-a")
    b = await nodes.start("node-b")
    room = await _room_in_a_trial(a)
    # Node A stalls: its heartbeat and its sweeps stop; its memory, room included, stays.
    node_a = a.cluster
    assert isinstance(node_a, ClusterNode)
    await node_a.directory.stop_heartbeat("node-a")
    for task in node_a._tasks:
        task.cancel()
    took = await _until("B to adopt the room", lambda: b.live_room(room.id) is not None)
    assert took < 2 * NODE_TTL_S, took
    adopted = b.live_room(room.id)
    assert adopted is not None and adopted.trials_done == 1 and adopted.trial is None
    store = b.writer.store
    [trial] = store.list_trials(room_id=room.id)
    assert trial.status == "aborted"  # by B, in the shared records

    # A comes back: its next listing of the room is refused, and it lets the room go —
    # without writing its end (B owns the room and its records now).
    await node_a.directory.register_node("node-a", "http://node-a:8080", NODE_TTL_S)
    await a.sync_listings(relist=True)
    assert a.live_room(room.id) is None
    assert room.closed_reason == "the room moved to another node"
    await a.flush_records()
    [trial] = store.list_trials(room_id=room.id)
    assert trial.status == "aborted"
    rec = store.room(room.id)
    assert rec is not None and rec.closed_s is None
    assert b.live_room(room.id) is adopted
    listed = await node_a.rooms()
    assert [(r["id"], r["node_id"]) for r in listed] == [(room.id, "node-b")]


@pytest.mark.asyncio
async def test_a_node_restarted_under_its_id_takes_its_rooms_back_at_once(
    nodes: Nodes,
) -> None:
    a = await nodes.start("node-a")
    b = await nodes.start("node-b")
    room = await _room_in_a_trial(a)
    await nodes.crash(a)
    again = await nodes.start("node-a")  # before its old heartbeat has even expired
    took = await _until("the restart to reopen it", lambda: again.live_room(room.id) is not None)
    assert took < NODE_TTL_S, took  # not adopted by B after the TTL: taken back
    assert b.live_room(room.id) is None
    reopened = again.live_room(room.id)
    assert reopened is not None and reopened.trials_done == 1
    node = again.cluster
    assert node is not None
    assert [(r["id"], r["node_id"]) for r in await node.rooms()] == [(room.id, "node-a")]


@pytest.mark.asyncio
async def test_a_node_stopped_cleanly_hands_its_rooms_on_without_waiting_for_its_ttl(
    nodes: Nodes,
) -> None:
    a = await nodes.start("node-a")
    b = await nodes.start("node-b")
    room = await _room_in_a_trial(a)
    await nodes.stop(a)
    took = await _until("B to adopt the room", lambda: b.live_room(room.id) is not None)
    assert took < NODE_TTL_S, took
    [trial] = b.writer.store.list_trials(room_id=room.id)
    assert trial.status == "stopped"  # the clean stop ended it; B found nothing running
    adopted = b.live_room(room.id)
    assert adopted is not None and adopted.trials_done == 1
