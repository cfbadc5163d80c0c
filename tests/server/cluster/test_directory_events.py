"""The room directory's events on its pub/sub channel, read with a plain redis client: what is
published for a room created, changed and closed, a node joining, dying, coming back and
leaving, and that nothing is published when nothing changed."""

from __future__ import annotations

import asyncio
import contextlib
import itertools
import json
import time
from collections.abc import AsyncIterator
from typing import Any

import pytest

from tests.server.cluster import require_modules

require_modules("redis")

import redis.asyncio as aioredis  # noqa: E402 (after the dependency check)

from server.cluster.directory import RoomDirectory  # noqa: E402
from tests.server.cluster.services import (  # noqa: E402
    RedisService,
)

_namespaces = itertools.count()
#: Every wait below is bounded by this; events on loopback arrive in milliseconds.
WAIT_S = 5.0


@pytest.fixture
def ns() -> str:
    return f"events{next(_namespaces)}"


class Channel:
    """The events of one namespace as a plain subscriber reads them."""

    def __init__(self, pubsub: Any, client: aioredis.Redis, name: str) -> None:
        self.pubsub, self.client, self.name = pubsub, client, name

    async def next(self) -> dict[str, Any]:
        deadline = time.monotonic() + WAIT_S
        while time.monotonic() < deadline:
            msg = await self.pubsub.get_message(ignore_subscribe_messages=True, timeout=0.2)
            if msg is not None and msg["type"] == "message":
                data: dict[str, Any] = json.loads(msg["data"])
                return data
        raise AssertionError(f"no event on {self.name} within {WAIT_S} s")

    async def marker(self, label: str) -> None:
        """Publish a marker and read up to it: asserts that nothing was published before it
        (since the last read), without waiting for an absence."""
        await self.client.publish(self.name, json.dumps({"type": "marker", "label": label}))
        assert await self.next() == {"type": "marker", "label": label}


@contextlib.asynccontextmanager
async def channel(srv: RedisService, ns: str) -> AsyncIterator[Channel]:
    client = aioredis.Redis.from_url(srv.url, decode_responses=True)
    pubsub = client.pubsub()
    name = f"{ns}:events"
    await pubsub.subscribe(name)
    try:
        yield Channel(pubsub, client, name)
    finally:
        await pubsub.aclose()
        await client.aclose()


def _no_t(event: dict[str, Any]) -> dict[str, Any]:
    assert isinstance(event.pop("t_s"), float)
    return event


@pytest.mark.asyncio
async def test_a_room_is_told_when_created_changed_and_closed_and_not_otherwise(
    redis_srv: RedisService, ns: str
) -> None:
    async with (
        channel(redis_srv, ns) as ch,
        RoomDirectory.from_url(redis_srv.url, namespace=ns) as a,
    ):
        await a.register_node("node-a", "http://a:8080")
        assert _no_t(await ch.next()) == {
            "type": "node_joined",
            "node_id": "node-a",
            "base_url": "http://a:8080",
            "rooms": [],
        }
        lobby = {"name": "morning", "state": "lobby", "users": 2, "trials_done": 0}
        await a.add_room("r1", "node-a", lobby)
        assert _no_t(await ch.next()) == {
            "type": "room_created",
            "room": {**lobby, "id": "r1", "node_id": "node-a"},
        }
        # The once-a-second re-announcement of an unchanged room is silent ...
        await a.add_room("r1", "node-a", dict(lobby))
        await ch.marker("unchanged")
        # ... and any field that changes is a change.
        running = {**lobby, "state": "running"}
        await a.add_room("r1", "node-a", running)
        assert _no_t(await ch.next()) == {
            "type": "room_changed",
            "room": {**running, "id": "r1", "node_id": "node-a"},
        }
        await a.add_room("r1", "node-a", {**running, "trials_done": 1})
        assert (await ch.next())["room"]["trials_done"] == 1

        await a.remove_room("r1", "node-a")
        assert _no_t(await ch.next()) == {
            "type": "room_closed",
            "room_id": "r1",
            "node_id": "node-a",
        }
        await a.remove_room("r1", "node-a")  # not listed any more: nothing to tell
        await ch.marker("closed once")
        # The writes still happened as before (the events are beside them, not instead).
        assert await a.rooms() == []


@pytest.mark.asyncio
async def test_a_redis_that_lost_the_listing_hears_the_room_as_created_again(
    redis_srv: RedisService, ns: str
) -> None:
    async with (
        channel(redis_srv, ns) as ch,
        RoomDirectory.from_url(redis_srv.url, namespace=ns) as a,
    ):
        await a.register_node("node-a", "http://a:8080")
        await a.add_room("r1", "node-a", {"state": "lobby"})
        assert [(await ch.next())["type"] for _ in range(2)] == ["node_joined", "room_created"]
        await ch.client.delete(f"{ns}:node:node-a:rooms")  # as after a restart without data
        await a.add_room("r1", "node-a", {"state": "lobby"})
        assert (await ch.next())["type"] == "room_created"


@pytest.mark.asyncio
async def test_a_dead_node_is_declared_once_and_announced_again_when_it_beats(
    redis_srv: RedisService, ns: str
) -> None:
    async with (
        channel(redis_srv, ns) as ch,
        RoomDirectory.from_url(redis_srv.url, namespace=ns) as a,
        RoomDirectory.from_url(redis_srv.url, namespace=ns) as b,
        RoomDirectory.from_url(redis_srv.url, namespace=ns) as c,
    ):
        # A's heartbeat task beats far less often than its key lives: it lapses, as if A hung.
        await a.register_node("node-a", "http://a:8080", ttl_s=0.3, heartbeat_s=3600)
        await b.register_node("node-b", "http://b:8080")
        await a.add_room("ra", "node-a", {"state": "running"})
        assert [(await ch.next())["type"] for _ in range(3)] == [
            "node_joined",
            "node_joined",
            "room_created",
        ]
        # While A's key lives nobody declares it; a node never declares itself.
        assert await b.declare_dead_nodes() == [] and await a.declare_dead_nodes() == []
        deadline = time.monotonic() + WAIT_S
        while await a.node_alive("node-a"):
            assert time.monotonic() < deadline
            await asyncio.sleep(0.02)
        # B and C both sweep; exactly one of them tells.
        declared = await b.declare_dead_nodes() + await c.declare_dead_nodes()
        assert declared == ["node-a"]
        assert await b.declare_dead_nodes() == [] and await c.declare_dead_nodes() == []
        assert _no_t(await ch.next()) == {"type": "node_dead", "node_id": "node-a"}
        await ch.marker("declared once")

        # A beats again: it says it is back, with the rooms it still lists.
        await a.heartbeat("node-a")
        assert _no_t(await ch.next()) == {
            "type": "node_joined",
            "node_id": "node-a",
            "base_url": "http://a:8080",
            "rooms": [{"state": "running", "id": "ra", "node_id": "node-a"}],
        }
        await a.heartbeat("node-a")  # an ordinary beat tells nothing
        await ch.marker("ordinary beat")


@pytest.mark.asyncio
async def test_a_clean_shutdown_closes_the_rooms_then_says_the_node_left(
    redis_srv: RedisService, ns: str
) -> None:
    async with (
        channel(redis_srv, ns) as ch,
        RoomDirectory.from_url(redis_srv.url, namespace=ns) as a,
    ):
        await a.register_node("node-a", "http://a:8080")
        await a.add_room("r1", "node-a", {})
        await a.add_room("r2", "node-a", {})
        assert [(await ch.next())["type"] for _ in range(3)] == ["node_joined"] + 2 * [
            "room_created"
        ]
        await a.unregister_node("node-a")
        told = [_no_t(await ch.next()) for _ in range(3)]
        assert told == [
            {"type": "room_closed", "room_id": "r1", "node_id": "node-a"},
            {"type": "room_closed", "room_id": "r2", "node_id": "node-a"},
            {"type": "node_left", "node_id": "node-a"},
        ]
        # Gone cleanly: not declared dead later.
        async with RoomDirectory.from_url(redis_srv.url, namespace=ns) as b:
            assert await b.declare_dead_nodes() == []


@pytest.mark.asyncio
async def test_an_adopted_room_is_told_as_its_adopters_after_the_dead_nodes_death(
    redis_srv: RedisService, ns: str
) -> None:
    """What the dashboards hear of a failover: the dead node's death (which drops its rooms
    from their lists), then its room created as the adopter's; the dead node, back, cannot
    list or close it any more, and says nothing trying."""
    async with (
        channel(redis_srv, ns) as ch,
        RoomDirectory.from_url(redis_srv.url, namespace=ns) as a,
        RoomDirectory.from_url(redis_srv.url, namespace=ns) as b,
    ):
        await a.register_node("node-a", "http://a:8080", ttl_s=0.5, heartbeat_s=0.1)
        await b.register_node("node-b", "http://b:8080", ttl_s=60.0)
        summary = {"name": "morning", "state": "running", "trials_done": 1}
        await a.add_room("r1", "node-a", summary)
        for _ in range(3):  # the two joins and the room
            await ch.next()
        await a.stop_heartbeat("node-a")  # as if it were killed
        deadline = time.monotonic() + WAIT_S
        while await b.node_alive("node-a"):
            assert time.monotonic() < deadline
            await asyncio.sleep(0.05)
        assert await b.orphans() == []  # not before it is declared dead ...
        assert await b.declare_dead_nodes() == ["node-a"]
        assert _no_t(await ch.next()) == {"type": "node_dead", "node_id": "node-a"}
        assert await b.orphans() == [("r1", "node-a")]  # ... and then it is B's to take
        assert await b.claim_room("r1", "node-a", "node-b")
        await ch.marker("a claim is silent: the room is not anybody's listing yet")
        reopened = {**summary, "state": "ready"}
        assert await b.add_room("r1", "node-b", reopened)
        assert _no_t(await ch.next()) == {
            "type": "room_created",
            "room": {**reopened, "id": "r1", "node_id": "node-b"},
        }
        # Node A was only stalled: back, it cannot list the room, nor close it for B.
        assert not await a.add_room("r1", "node-a", summary)
        assert not await a.remove_room("r1", "node-a")
        await ch.marker("the old host's attempts are silent")
        assert [r["node_id"] for r in await b.rooms()] == ["node-b"]


@pytest.mark.asyncio
async def test_a_node_that_leaves_its_rooms_to_the_cluster_is_told_as_left(
    redis_srv: RedisService, ns: str
) -> None:
    async with (
        channel(redis_srv, ns) as ch,
        RoomDirectory.from_url(redis_srv.url, namespace=ns) as a,
        RoomDirectory.from_url(redis_srv.url, namespace=ns) as b,
    ):
        await a.register_node("node-a", "http://a:8080", ttl_s=60.0)
        await a.add_room("r1", "node-a", {"state": "ready"})
        for _ in range(2):
            await ch.next()
        await a.leave("node-a")
        # No room_closed (the room lives on), and declared at once: nobody declares it again.
        assert _no_t(await ch.next()) == {"type": "node_left", "node_id": "node-a"}
        assert await b.declare_dead_nodes() == []
        await ch.marker("left once")
        assert await b.orphans() == [("r1", "node-a")]
