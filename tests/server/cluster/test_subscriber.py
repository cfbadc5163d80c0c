"""A node's subscription to the directory's events (server.cluster.subscriber) against a private
redis-server: events arrive typed and in order; a dropped subscription and a restarted Redis are
each logged and subscribed to again, and events flow again afterwards."""

from __future__ import annotations

import asyncio
import contextlib
import itertools
import logging
import time
from collections.abc import AsyncIterator, Callable

import pytest

from tests.server.cluster import missing, require_modules

require_modules("redis")

import redis.asyncio as aioredis  # noqa: E402 (after the dependency check)

from server.cluster import subscriber  # noqa: E402
from server.cluster.directory import RoomDirectory  # noqa: E402
from server.cluster.subscriber import EventSubscriber  # noqa: E402
from server.dash_events import DashEvent, NodeJoined, RoomClosed, RoomListed  # noqa: E402
from tests.server.cluster.services import (  # noqa: E402
    RedisService,
    ServiceUnavailable,
    redis_service,
)

_namespaces = itertools.count()
#: Every wait is bounded by this. A drop is noticed at once on loopback (the socket closes), a
#: silent one after server.cluster.subscriber.SILENT_S (3 s); the retry backoff is at most 2 s.
WAIT_S = 8.0


@pytest.fixture
def ns() -> str:
    return f"sub{next(_namespaces)}"


class Heard:
    def __init__(self) -> None:
        self.events: list[DashEvent] = []
        self.live: list[bool] = []

    async def until(self, pred: Callable[[], bool], what: str) -> None:
        deadline = time.monotonic() + WAIT_S
        while not pred():
            assert time.monotonic() < deadline, f"not within {WAIT_S} s: {what}"
            await asyncio.sleep(0.01)


@contextlib.asynccontextmanager
async def subscribed(url: str, ns: str) -> AsyncIterator[tuple[EventSubscriber, Heard]]:
    heard = Heard()
    directory = RoomDirectory.from_url(url, namespace=ns)
    sub = EventSubscriber(directory, heard.events.append, heard.live.append)
    sub.start()
    try:
        await heard.until(lambda: sub.live, "subscribed")
        yield sub, heard
    finally:
        await sub.stop()
        await directory.close()


@pytest.mark.asyncio
async def test_events_arrive_typed_and_in_order_and_junk_is_left_out(
    redis_srv: RedisService, ns: str, caplog: pytest.LogCaptureFixture
) -> None:
    async with (
        subscribed(redis_srv.url, ns) as (sub, heard),
        RoomDirectory.from_url(redis_srv.url, namespace=ns) as a,
    ):
        assert heard.live == [True]
        await a.register_node("node-a", "http://a:8080")
        await a.add_room("r1", "node-a", {"name": "x", "state": "lobby"})
        # Someone else's junk on the channel: logged and not handed on.
        raw = aioredis.Redis.from_url(redis_srv.url, decode_responses=True)
        await raw.publish(a.events_channel, '{"type": "room_created", "room": "no"}')
        await raw.publish(a.events_channel, "not json")
        await raw.aclose()
        await a.add_room("r1", "node-a", {"name": "x", "state": "running"})
        await a.remove_room("r1", "node-a")
        await heard.until(lambda: len(heard.events) == 4, "four events")
        joined, created, changed, closed = heard.events
        assert joined == NodeJoined("node-a", "http://a:8080", (), joined.t_s)
        assert isinstance(created, RoomListed) and created.kind == "room_created"
        assert created.room == {"name": "x", "state": "lobby", "id": "r1", "node_id": "node-a"}
        assert isinstance(changed, RoomListed) and changed.kind == "room_changed"
        assert changed.room["state"] == "running"
        assert closed == RoomClosed("r1", "node-a", closed.t_s)
        assert sum("malformed directory event" in r.message for r in caplog.records) == 2
        assert sub.subscriptions == 1 and heard.live == [True]


@pytest.mark.asyncio
async def test_a_dropped_subscription_is_logged_made_again_and_events_flow(
    redis_srv: RedisService, ns: str, caplog: pytest.LogCaptureFixture
) -> None:
    caplog.set_level(logging.WARNING, logger="haptinet.cluster")
    async with (
        subscribed(redis_srv.url, ns) as (sub, heard),
        RoomDirectory.from_url(redis_srv.url, namespace=ns) as a,
    ):
        await a.register_node("node-a", "http://a:8080")
        await heard.until(lambda: len(heard.events) == 1, "the join")
        # Redis drops every subscriber's connection (as it does to a client over its
        # output-buffer limit for pub/sub, or an operator does).
        raw = aioredis.Redis.from_url(redis_srv.url, decode_responses=True)
        killed = await raw.execute_command("CLIENT", "KILL", "TYPE", "pubsub")
        await raw.aclose()
        assert killed >= 1
        await heard.until(lambda: sub.subscriptions == 2 and sub.live, "subscribed again")
        assert heard.live == [True, False, True]
        messages = [r.message for r in caplog.records if r.name == "haptinet.cluster"]
        assert any("subscription is down" in m for m in messages), messages
        assert any("subscribed to the directory's events again" in m for m in messages)
        await a.add_room("r2", "node-a", {"state": "lobby"})
        await heard.until(lambda: len(heard.events) == 2, "an event after the drop")
        assert isinstance(heard.events[1], RoomListed) and heard.events[1].room_id == "r2"


@pytest.mark.asyncio
async def test_a_restarted_redis_is_subscribed_to_again(
    ns: str, caplog: pytest.LogCaptureFixture
) -> None:
    caplog.set_level(logging.WARNING, logger="haptinet.cluster")
    first = contextlib.ExitStack()
    try:
        srv = first.enter_context(redis_service())
    except ServiceUnavailable as e:
        missing(str(e))
    async with subscribed(srv.url, ns) as (sub, heard):
        first.close()  # Redis stops (SIGTERM, a clean shutdown: its sockets close)
        await heard.until(lambda: not sub.live, "the loss noticed")
        # The task survives Redis being away for a while and keeps retrying.
        await asyncio.sleep(0.5)
        assert not sub.live and heard.live == [True, False]
        with redis_service(port=srv.port) as again:
            await heard.until(lambda: sub.live, "subscribed to the restarted Redis")
            assert heard.live == [True, False, True] and sub.subscriptions == 2
            async with RoomDirectory.from_url(again.url, namespace=ns) as b:
                await b.register_node("node-b", "http://b:8080")
                await b.add_room("rb", "node-b", {"state": "lobby"})
                await heard.until(lambda: len(heard.events) == 2, "events after the restart")
        assert [type(e) for e in heard.events] == [NodeJoined, RoomListed]
        down = [r for r in caplog.records if "subscription is down" in r.message]
        assert len(down) == 1, "one line per outage, not one per retry"


@pytest.mark.asyncio
async def test_a_silent_redis_counts_as_lost(
    redis_srv: RedisService, ns: str, monkeypatch: pytest.MonkeyPatch
) -> None:
    # A link that dies without a word raises nothing: the pings find it. Shorter than in
    # production so the test is quick; the logic is the same.
    monkeypatch.setattr(subscriber, "PING_S", 0.1)
    monkeypatch.setattr(subscriber, "SILENT_S", 0.4)
    async with subscribed(redis_srv.url, ns) as (sub, heard):
        raw = aioredis.Redis.from_url(redis_srv.url, decode_responses=True)
        # Redis answers nobody for 1.5 s (the socket stays open): no error, only silence.
        await raw.execute_command("CLIENT", "PAUSE", "1500", "ALL")
        await raw.aclose()
        await heard.until(lambda: not sub.live, "the silence noticed")
        await heard.until(lambda: sub.live, "subscribed again once Redis answers")
        assert heard.live == [True, False, True] and sub.subscriptions == 2
