"""The Redis room directory: two nodes, shared rooms and tokens, presence by heartbeat."""

from __future__ import annotations

import asyncio
import contextlib
import hashlib
import itertools
import time

import pytest

from tests.server.cluster import require_modules

require_modules("redis")

from server.cluster.directory import (  # noqa: E402 (after the dependency check)
    RoomDirectory,
    RoomLocation,
    SavedRoom,
    TokenLocation,
    honour_cancel,
)
from server.records import TokenRecord  # noqa: E402
from tests.server.cluster.services import (  # noqa: E402
    RedisService,
)

_namespaces = itertools.count()


@pytest.fixture
def ns() -> str:
    """A namespace of its own per test, so tests share the server but no keys."""
    return f"test{next(_namespaces)}"


def _h(label: str) -> str:
    return hashlib.sha256(label.encode()).hexdigest()


async def _wait_until(predicate: object, timeout_s: float) -> float:
    """Seconds until the async predicate held; fails after timeout_s."""
    assert callable(predicate)
    t0 = time.monotonic()
    while time.monotonic() - t0 < timeout_s:
        if await predicate():
            return time.monotonic() - t0
        await asyncio.sleep(0.05)
    raise AssertionError(f"not within {timeout_s} s")


@pytest.mark.asyncio
async def test_two_nodes_list_each_others_rooms(redis_srv: RedisService, ns: str) -> None:
    async with (
        RoomDirectory.from_url(redis_srv.url, namespace=ns) as a,
        RoomDirectory.from_url(redis_srv.url, namespace=ns) as b,
    ):
        await a.register_node("node-a", "http://10.0.0.1:8080")
        await b.register_node("node-b", "http://10.0.0.2:8080")
        await a.add_room("r1", "node-a", {"name": "A's room", "state": "lobby", "users": 3})
        await b.add_room("r2", "node-b", {"name": "B's room", "state": "running"})
        await b.add_room("r0", "node-b", {"name": "another", "state": "lobby"})
        expected = [
            {"name": "A's room", "state": "lobby", "users": 3, "id": "r1", "node_id": "node-a",
             "base_url": "http://10.0.0.1:8080"},
            {"name": "another", "state": "lobby", "id": "r0", "node_id": "node-b",
             "base_url": "http://10.0.0.2:8080"},
            {"name": "B's room", "state": "running", "id": "r2", "node_id": "node-b",
             "base_url": "http://10.0.0.2:8080"},
        ]  # fmt: skip
        assert await a.rooms() == expected
        assert await b.rooms() == expected
        assert [n.node_id for n in await a.nodes()] == ["node-a", "node-b"]
        assert await a.node_alive("node-b") and not await a.node_alive("node-c")
        assert await b.locate_room("r1") == RoomLocation("r1", "node-a", "http://10.0.0.1:8080")
        assert await b.locate_room("nope") is None

        # add_room again updates the listing; remove_room unlists.
        await a.add_room("r1", "node-a", {"name": "A's room", "state": "running"})
        assert (await b.rooms())[0]["state"] == "running"
        await b.remove_room("r1")  # any node may unlist; the node is found from the room
        assert [r["id"] for r in await a.rooms()] == ["r0", "r2"]
        assert await a.locate_room("r1") is None


@pytest.mark.asyncio
async def test_token_registered_on_a_is_located_from_b(redis_srv: RedisService, ns: str) -> None:
    async with (
        RoomDirectory.from_url(redis_srv.url, namespace=ns) as a,
        RoomDirectory.from_url(redis_srv.url, namespace=ns) as b,
    ):
        await a.register_node("node-a", "http://a:8080")
        await b.register_node("node-b", "http://b:8080")
        await a.add_room("r1", "node-a", {"state": "lobby"})
        expires = time.time() + 3600
        await a.add_tokens(
            "node-a",
            {
                _h("terminal-0"): TokenRecord("r1", "terminal", 0, expires),
                _h("viewer"): TokenRecord("r1", "viewer", -1, expires),
            },
        )
        await a.add_token(_h("soon"), "r1", "node-a", "patient", 1, time.time() + 0.3)
        assert await b.locate_token(_h("terminal-0")) == TokenLocation(
            "r1", "node-a", "http://a:8080", "terminal", 0, expires
        )
        located = await b.locate_token(_h("viewer"))
        assert located is not None and (located.role, located.slot) == ("viewer", -1)
        assert await b.locate_token(_h("unknown")) is None
        assert await b.locate_token(_h("soon")) is not None
        await asyncio.sleep(0.4)
        assert await b.locate_token(_h("soon")) is None  # expired with the token
        with pytest.raises(ValueError, match="SHA-256"):
            await a.add_token("not-a-hash", "r1", "node-a", "viewer", -1, expires)

        # Closing the room forgets its tokens.
        await a.remove_room("r1", "node-a")
        assert await b.locate_token(_h("terminal-0")) is None
        assert await b.locate_token(_h("viewer")) is None


@pytest.mark.asyncio
async def test_a_node_without_heartbeat_is_forgotten_within_seconds(
    redis_srv: RedisService, ns: str
) -> None:
    async with (
        RoomDirectory.from_url(redis_srv.url, namespace=ns) as a,
        RoomDirectory.from_url(redis_srv.url, namespace=ns) as b,
    ):
        ttl = 1.5
        await a.register_node("node-a", "http://a:8080", ttl, heartbeat_s=0.2)
        await b.register_node("node-b", "http://b:8080", ttl, heartbeat_s=0.2)
        await a.add_room("ra", "node-a", {"state": "running"})
        await b.add_room("rb", "node-b", {"state": "lobby"})
        await a.add_token(_h("ta"), "ra", "node-a", "terminal", 0, time.time() + 60)
        # The heartbeat keeps both alive well past their TTL.
        await asyncio.sleep(2 * ttl)
        assert [r["id"] for r in await b.rooms()] == ["ra", "rb"]

        await a.stop_heartbeat("node-a")  # as if node A had crashed

        async def a_gone() -> bool:
            return [r["id"] for r in await b.rooms()] == ["rb"]

        took = await _wait_until(a_gone, timeout_s=4 * ttl)
        assert took <= ttl + 0.5
        assert not await b.node_alive("node-a")
        assert await b.locate_token(_h("ta")) is None  # its join links lead nowhere now
        assert await b.locate_room("ra") is None
        assert await b.node_alive("node-b")
        assert [n.node_id for n in await b.nodes()] == ["node-b"]


@pytest.mark.asyncio
async def test_a_dead_nodes_room_is_claimed_by_exactly_one_node_and_rebuilt_from_what_was_kept(
    redis_srv: RedisService, ns: str
) -> None:
    async with (
        RoomDirectory.from_url(redis_srv.url, namespace=ns) as a,
        RoomDirectory.from_url(redis_srv.url, namespace=ns) as b,
        RoomDirectory.from_url(redis_srv.url, namespace=ns) as c,
    ):
        await a.register_node("node-a", "http://a:8080", 1.0, heartbeat_s=0.2)
        await b.register_node("node-b", "http://b:8080", 1.0, heartbeat_s=0.2)
        await c.register_node("node-c", "http://c:8080", 1.0, heartbeat_s=0.2)
        assert await a.add_room("ra", "node-a", {"state": "running"})
        plan0 = {"index": 0, "complete": 0, "done": [0], "answered": {}}
        await a.save_room("ra", "node-a", "A's room", {"users": 2}, 7, 1.5, 0, plan0)
        expires = time.time() + 60
        await a.add_tokens(
            "node-a",
            {
                _h("t0"): TokenRecord("ra", "terminal", 0, expires),
                _h("soon"): TokenRecord("ra", "patient", 1, time.time() + 0.2),
            },
        )
        plan1 = {"index": 0, "complete": 1, "done": [1], "answered": {}}
        assert await a.save_progress("ra", "node-a", 2, plan1)
        assert not await b.save_progress("ra", "node-b", 9, plan0)  # only the host writes
        assert not await b.claim_room("ra", "node-a", "node-b")  # node A is alive
        assert await b.orphans() == [] and not await b.token_in_transit(_h("t0"))

        await a.stop_heartbeat("node-a")  # as if node A had crashed

        async def a_dead() -> bool:
            return not await b.node_alive("node-a")

        await _wait_until(a_dead, timeout_s=5.0)
        await asyncio.sleep(0.3)  # the short-lived patient token expires meanwhile
        # Not an orphan before a live node declared node A dead (its node_dead told first).
        assert await b.orphans() == []
        assert await b.declare_dead_nodes() == ["node-a"]
        assert await b.orphans() == [("ra", "node-a")]
        # Its tokens now say "wait": the room is known and has an owner, but no live host.
        assert await b.locate_token(_h("t0")) is None and await b.token_in_transit(_h("t0"))
        assert not await b.token_in_transit(_h("unknown"))
        # B and C both try: exactly one wins, whatever the order their scripts run in.
        won = await asyncio.gather(
            b.claim_room("ra", "node-a", "node-b"), c.claim_room("ra", "node-a", "node-c")
        )
        assert sorted(won) == [False, True]
        winner, loser = (b, c) if won[0] else (c, b)
        wid = "node-b" if won[0] else "node-c"
        assert await winner.orphans() == []  # it left the dead node's list
        assert await winner.token_in_transit(_h("t0"))  # claimed, not listed by the winner yet
        saved = await winner.saved_room("ra")
        assert saved == SavedRoom(
            "ra", "A's room", {"users": 2}, 7, 1.5, 2, plan1,
            {_h("t0"): TokenRecord("ra", "terminal", 0, expires)},
        )  # fmt: skip
        assert await winner.add_room("ra", wid, {"state": "lobby"})
        assert not await loser.add_room("ra", "node-a", {"state": "running"})  # A, back: refused
        assert await a.listed_by("node-a") == []
        loc = await loser.locate_token(_h("t0"))
        assert loc is not None and loc.node_id == wid and not await loser.token_in_transit(_h("t0"))
        assert await winner.save_progress("ra", wid, 3, plan1)
        assert (await winner.saved_room("ra")).trials_done == 3  # type: ignore[union-attr]
        await winner.remove_room("ra", wid)
        assert await winner.saved_room("ra") is None
        assert not await winner.token_in_transit(_h("t0"))


@pytest.mark.asyncio
async def test_a_node_that_leaves_hands_its_rooms_on_at_once(
    redis_srv: RedisService, ns: str
) -> None:
    async with (
        RoomDirectory.from_url(redis_srv.url, namespace=ns) as a,
        RoomDirectory.from_url(redis_srv.url, namespace=ns) as b,
    ):
        await a.register_node("node-a", "http://a:8080", ttl_s=60)
        await a.add_room("r1", "node-a", {})
        await a.add_token(_h("t"), "r1", "node-a", "viewer", -1, time.time() + 60)
        await a.leave("node-a")
        assert not await b.node_alive("node-a")  # now, not after its 60-s TTL
        assert await b.orphans() == [("r1", "node-a")] and await b.token_in_transit(_h("t"))
        # Its former incarnation's list is what a restart under the same id takes back.
        assert await b.listed_by("node-a") == ["r1"]
        assert await b.claim_room("r1", "node-a", "node-a")  # its own: alive or not


@pytest.mark.asyncio
async def test_reregistering_a_node_starts_without_rooms(redis_srv: RedisService, ns: str) -> None:
    async with RoomDirectory.from_url(redis_srv.url, namespace=ns) as a:
        await a.register_node("node-a", "http://a:8080")
        await a.add_room("r1", "node-a", {})
        await a.add_token(_h("t"), "r1", "node-a", "viewer", -1, time.time() + 60)
    # The process restarts with the same node id: its rooms were in memory and are gone.
    async with RoomDirectory.from_url(redis_srv.url, namespace=ns) as a2:
        await a2.register_node("node-a", "http://a:9090")
        assert await a2.rooms() == []
        assert await a2.locate_token(_h("t")) is None
        await a2.add_room("r2", "node-a", {})
        assert [(r["id"], r["base_url"]) for r in await a2.rooms()] == [("r2", "http://a:9090")]


@pytest.mark.asyncio
async def test_unregister_removes_a_node_at_once(redis_srv: RedisService, ns: str) -> None:
    async with (
        RoomDirectory.from_url(redis_srv.url, namespace=ns) as a,
        RoomDirectory.from_url(redis_srv.url, namespace=ns) as b,
    ):
        await a.register_node("node-a", "http://a:8080", ttl_s=60)
        await a.add_room("r1", "node-a", {})
        await a.add_token(_h("t"), "r1", "node-a", "viewer", -1, time.time() + 60)
        await a.unregister_node("node-a")
        assert not await b.node_alive("node-a")
        assert await b.rooms() == []
        assert await b.locate_token(_h("t")) is None
        assert await b.nodes() == []


@pytest.mark.asyncio
async def test_ids_cannot_reach_into_other_keys(redis_srv: RedisService, ns: str) -> None:
    async with RoomDirectory.from_url(redis_srv.url, namespace=ns) as a:
        with pytest.raises(ValueError, match="without ':'"):
            await a.register_node("node:a", "http://a")
        with pytest.raises(ValueError, match="without ':'"):
            await a.add_room("r:1", "node-a", {})
        with pytest.raises(ValueError, match="positive"):
            await a.register_node("node-a", "http://a", ttl_s=0)


@pytest.mark.asyncio
async def test_a_loop_over_a_client_that_swallows_its_cancellation_still_stops() -> None:
    """redis-py's asyncio client sometimes returns normally from a command its task was
    cancelled in; the node's loops call honour_cancel at each turn, so they stop anyway."""
    turns = 0

    async def swallowing_command() -> None:
        with contextlib.suppress(asyncio.CancelledError):  # as the client library does
            await asyncio.sleep(0.01)

    async def loop() -> None:
        nonlocal turns
        while True:
            honour_cancel()
            turns += 1
            await swallowing_command()

    task = asyncio.create_task(loop())
    await asyncio.sleep(0.05)
    task.cancel()
    done, _ = await asyncio.wait([task], timeout=1.0)
    assert done == {task} and task.cancelled()
    assert turns >= 2
