"""The room directory shared by the server processes ("nodes") of one deployment, in Redis.

A room lives in the memory of exactly one node; the directory tells every node which rooms exist,
which node hosts each, and where a join token leads, so a dashboard on any node lists all rooms
and a join link opened on the wrong node can be redirected to the right one. Every change to the
room list is also published on one pub/sub channel, so the nodes can push it to their dashboards
instead of having them poll (:mod:`server.cluster.subscriber`).

Presence: a node writes ``haptinet:node:<id>`` with a TTL and refreshes it every ~1 s (the
heartbeat task that :meth:`RoomDirectory.register_node` starts). A node that dies stops
refreshing, its key expires within ``ttl_s``, and from then on no reader leads anyone to it.
Registering a node id again starts a new incarnation with no rooms listed (what its former
incarnation listed can be read first, :meth:`RoomDirectory.listed_by`, and taken back).

Failover: each room's config, its progress (trials started, the plan's position) and its tokens'
hashes are kept here too, so a dead node's rooms can be rebuilt elsewhere. They stay in the dead
node's ``node:<node>:rooms`` list; once the node is declared dead (:meth:`declare_dead_nodes`,
its ``node_dead`` event told first) :meth:`RoomDirectory.orphans` finds them, and a live node
takes one over with :meth:`RoomDirectory.claim_room`, an atomic compare-and-set of
``room:<room>`` from the dead node to itself (a Lua script), so exactly one node adopts each
room. A token whose room waits for its adopter says so (:meth:`RoomDirectory.token_in_transit`)
instead of leading nowhere. Only the room's owner (``room:<room>``) lists, unlists or saves the
progress of a room (:meth:`add_room`, :meth:`remove_room` and :meth:`save_progress` refuse any
other node), so a node taken for dead that comes back finds out, and cannot undo its adopter.

Keys (all under ``<namespace>:``, ``haptinet`` by default):

=============================  ======  =========================================================
``node:<node>``                string  JSON ``{"node_id", "base_url", "registered_s"}``; TTL
``nodes``                      set     node ids ever registered (dead ones pruned by rooms())
``node:<node>:rooms``          hash    room id → the room's summary JSON (what the dashboard
                                       lists); its TTL (``stale_after_s``) is refreshed by the
                                       heartbeat, so a dead node's rooms go away by themselves
``room:<room>``                string  the hosting node id: the room's one owner, moved only by
                                       claim_room (compare-and-set) when its node is dead
``room:<room>:config``         string  JSON ``{"name", "config", "therapist_id", "created_s"}``:
                                       the room as created (``config``: RoomConfig.to_json())
``room:<room>:progress``       string  JSON ``{"trials_done", "plan"}``: trials started and the
                                       plan's position (SessionPlan.snapshot()), on each change
``room:<room>:tokens``         set     the token hashes registered for the room
``token:<sha256>``             string  JSON ``{"room_id", "node_id", "role", "slot",
                                       "expires_s"}``, expiring when the token does;
                                       ``node_id`` is the node that created it (the host is
                                       ``room:<room>``, which an adoption moves)
``node:<node>:dead``           string  set (NX) by the live node that declares the node dead, so
                                       it is declared once; deleted when the node beats again
``events``                     pubsub  one JSON event per change of the room list (below)
=============================  ======  =========================================================

Events on ``<namespace>:events``, JSON objects whose ``type`` is one of (payloads in full in
:mod:`server.dash_events`; ``t_s`` is the publisher's wall clock):

* ``room_created`` / ``room_changed`` ``{"room": listing}``: published by :meth:`add_room` when
  the room was not listed before / when its summary differs from the one listed (compared in
  Redis, in the same script that writes it, so re-announcing an unchanged room is silent and a
  Redis that lost its data hears every room again as created). A listing is the summary plus
  ``id`` and ``node_id``. A room adopted from a dead node is ``room_created`` by its adopter
  (after the dead node's ``node_dead``, which dropped it from the lists): it is the adopter's.
* ``room_closed`` ``{"room_id", "node_id"}``: :meth:`remove_room`, if the room was listed.
* ``node_joined`` ``{"node_id", "base_url", "rooms": [listing]}``: :meth:`register_node` (rooms
  empty), or a heartbeat of a node that had been declared dead (the rooms it still lists).
* ``node_dead`` ``{"node_id"}``: :meth:`declare_dead_nodes`, which every node runs about once a
  second: a node whose key has expired is declared dead once, by whichever node gets there first.
* ``node_left`` ``{"node_id"}``: :meth:`unregister_node`, after its rooms' ``room_closed``; or
  :meth:`leave`, a clean stop that hands its rooms on (no ``room_closed``: their adopter lists
  them next).

Each event is published in the same script or transaction as the write it reports. Pub/sub keeps
nothing: a subscriber that was disconnected must read the list again (:meth:`rooms`).

Only token *hashes* (server.auth.token_hash) are stored, as in the records.

Everything is ``async`` on ``redis.asyncio``; a client must be made with
``decode_responses=True`` (:meth:`RoomDirectory.from_url` does that).

Why one module of ~750 lines: it is one class over the one key layout above, whose writers
(registration, heartbeat, rooms, saved state, claims, tokens), readers and events must change
together with that layout. Reading the events (subscribing, reconnecting) is
:mod:`server.cluster.subscriber`; what a node does with a dead node's rooms (when to adopt, how
to rebuild a room) is :mod:`server.cluster.adoption`.
"""

from __future__ import annotations

import asyncio
import contextlib
import json
import logging
import math
import time
from collections.abc import Mapping
from dataclasses import dataclass
from types import TracebackType
from typing import Any, NamedTuple

import redis.asyncio as aioredis
from redis.asyncio.client import PubSub
from redis.exceptions import RedisError

from server.dash_events import DashEvent, NodeGone, NodeJoined, RoomClosed, RoomListed, encode
from server.dash_events import listing as room_listing
from server.records import TokenRecord

log = logging.getLogger(__name__)

DEFAULT_NAMESPACE = "haptinet"
#: A node is forgotten this long after its last heartbeat.
DEFAULT_NODE_TTL_S = 5.0
#: How often the heartbeat refreshes the node's key (at most; a third of the TTL if shorter).
HEARTBEAT_S = 1.0
#: A dead node's room list is deleted by Redis this long after its last heartbeat. Readers
#: ignore it as soon as the node is dead; this only stops a crashed node's keys piling up. It is
#: long so a node cut off from Redis for a while finds its rooms still listed when it is back.
STALE_AFTER_S = 3600.0


class NodeInfo(NamedTuple):
    node_id: str
    base_url: str
    registered_s: float  # wall clock (time.time()) of the node's register_node


# The scripts write and publish in one step, so an event is never told without its write (or the
# other way round), and whether a room "changed" is decided against what Redis holds.

#: KEYS: the node's rooms hash, room:<room>. ARGV: room id, summary JSON, the hash's TTL (ms),
#: node id, channel, the room_created event, the room_changed event. -1, nothing written: another
#: node owns the room (it adopted it while this one was taken for dead).
_LIST_ROOM = """
local owner = redis.call('GET', KEYS[2])
if owner and owner ~= ARGV[4] then return -1 end
local old = redis.call('HGET', KEYS[1], ARGV[1])
redis.call('HSET', KEYS[1], ARGV[1], ARGV[2])
redis.call('PEXPIRE', KEYS[1], ARGV[3])
redis.call('SET', KEYS[2], ARGV[4])
if not old then
  redis.call('PUBLISH', ARGV[5], ARGV[6])
  return 1
end
if old ~= ARGV[2] then
  redis.call('PUBLISH', ARGV[5], ARGV[7])
  return 2
end
return 0
"""

#: KEYS: the node's rooms hash, room:<room>, then the other keys to delete (the room's saved
#: state, its token set, its tokens). ARGV: room id, channel, the room_closed event, node id.
#: A node that no longer owns the room only drops it from its own list: the room, its tokens
#: and its saved state are its adopter's.
_UNLIST_ROOM = """
local owner = redis.call('GET', KEYS[2])
if owner and owner ~= ARGV[4] then
  redis.call('HDEL', KEYS[1], ARGV[1])
  return -1
end
local n = redis.call('HDEL', KEYS[1], ARGV[1])
for i = 2, #KEYS do redis.call('DEL', KEYS[i]) end
if n == 1 then redis.call('PUBLISH', ARGV[2], ARGV[3]) end
return n
"""

#: KEYS: node:<node>, node:<node>:dead. ARGV: the claim's TTL (ms), channel, the node_dead
#: event. Checking the key and claiming in one step: a node that beats in between is not dead.
_DECLARE_DEAD = """
if redis.call('EXISTS', KEYS[1]) == 1 then return 0 end
if not redis.call('SET', KEYS[2], '1', 'NX', 'PX', ARGV[1]) then return 0 end
redis.call('PUBLISH', ARGV[2], ARGV[3])
return 1
"""

#: KEYS: room:<room>, node:<dead>, node:<dead>:rooms. ARGV: the dead node id, the claiming node
#: id, room id. Moves the room's owner from the dead node to the claimant (0: the node is alive,
#: or the room is not its); a node may claim its own former incarnation's rooms, alive or not.
_CLAIM_ROOM = """
if ARGV[1] ~= ARGV[2] and redis.call('EXISTS', KEYS[2]) == 1 then return 0 end
if redis.call('GET', KEYS[1]) ~= ARGV[1] then return 0 end
redis.call('SET', KEYS[1], ARGV[2])
redis.call('HDEL', KEYS[3], ARGV[3])
return 1
"""

#: KEYS: room:<room>, room:<room>:progress. ARGV: node id, the progress JSON. Only the room's
#: owner writes it (0: refused).
_SAVE_PROGRESS = """
if redis.call('GET', KEYS[1]) ~= ARGV[1] then return 0 end
redis.call('SET', KEYS[2], ARGV[2])
return 1
"""


class RoomLocation(NamedTuple):
    room_id: str
    node_id: str
    base_url: str


class TokenLocation(NamedTuple):
    """Where a join token leads: its room, the live node hosting it, and the token's grant."""

    room_id: str
    node_id: str
    base_url: str
    role: str
    slot: int
    expires_s: float  # wall clock, as in server.records.TokenRecord


@dataclass(frozen=True)
class SavedRoom:
    """What the directory keeps of a room for an adopter to rebuild it: as created, where its
    session stood last, and its unexpired tokens (hash → record)."""

    room_id: str
    name: str
    config: dict[str, Any]
    therapist_id: int | None
    created_s: float
    trials_done: int
    plan: dict[str, Any]
    tokens: dict[str, TokenRecord]


def honour_cancel() -> None:
    """Raise CancelledError if the running task has been asked to stop.

    redis-py's asyncio client (seen with 8.2: more than half of the cancellations that arrive
    during a command) swallows the cancellation and returns as if nothing happened, so a task
    looping over Redis calls would never end; each such loop calls this at every turn instead of
    trusting its awaits to raise. ``Task.cancelling()`` still counts the request."""
    task = asyncio.current_task()
    if task is not None and task.cancelling():
        raise asyncio.CancelledError


def _str(value: Any) -> str:
    # Tolerates a client made without decode_responses rather than failing on bytes.
    return value.decode() if isinstance(value, bytes) else str(value)


def _check_id(value: str, what: str) -> str:
    # ':' would let one id reach into another key's namespace.
    if not isinstance(value, str) or not value or ":" in value or len(value) > 200:
        raise ValueError(f"{what} must be a non-empty string without ':', got {value!r}")
    return value


def _token_hash(value: str) -> str:
    if (
        not isinstance(value, str)
        or len(value) != 64
        or any(c not in "0123456789abcdef" for c in value)
    ):
        raise ValueError("token_hash must be a lowercase SHA-256 hex digest (server.auth)")
    return value


@dataclass
class _Heartbeat:
    base_url: str
    ttl_s: float
    registered_s: float
    task: asyncio.Task[None] | None = None


class RoomDirectory:
    """Rooms, tokens and node presence of all nodes, over one Redis."""

    def __init__(
        self,
        client: aioredis.Redis,
        *,
        namespace: str = DEFAULT_NAMESPACE,
        stale_after_s: float = STALE_AFTER_S,
        owns_client: bool = False,
    ) -> None:
        self._r = client
        self._ns = _check_id(namespace, "namespace")
        self._stale_ms = max(1, int(stale_after_s * 1000))
        self._owns_client = owns_client
        self._nodes: dict[str, _Heartbeat] = {}
        self._list_room = client.register_script(_LIST_ROOM)
        self._unlist_room = client.register_script(_UNLIST_ROOM)
        self._declare_dead = client.register_script(_DECLARE_DEAD)
        self._claim_room = client.register_script(_CLAIM_ROOM)
        self._save_progress = client.register_script(_SAVE_PROGRESS)

    @classmethod
    def from_url(cls, url: str, *, namespace: str = DEFAULT_NAMESPACE) -> RoomDirectory:
        """A directory with its own client for ``redis://host:port/db`` (closed by close())."""
        client = aioredis.Redis.from_url(url, decode_responses=True)
        return cls(client, namespace=namespace, owns_client=True)

    async def close(self) -> None:
        """Stop this object's heartbeats (the nodes then expire) and close an owned client."""
        for node_id in list(self._nodes):
            await self.stop_heartbeat(node_id)
        if self._owns_client:
            await self._r.aclose()

    async def __aenter__(self) -> RoomDirectory:
        return self

    async def __aexit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        await self.close()

    # --- keys ---------------------------------------------------------------------------------

    def _k(self, *parts: str) -> str:
        return ":".join((self._ns, *parts))

    def _node_key(self, node_id: str) -> str:
        return self._k("node", node_id)

    def _rooms_key(self, node_id: str) -> str:
        return self._k("node", node_id, "rooms")

    def _dead_key(self, node_id: str) -> str:
        return self._k("node", node_id, "dead")

    @property
    def events_channel(self) -> str:
        """The pub/sub channel of the room list's events (``<namespace>:events``)."""
        return self._k("events")

    def pubsub(self) -> PubSub:
        """A pub/sub reader on a connection of its own (subscribe it to :attr:`events_channel`).

        A client made by :meth:`from_url` does not retry, so a lost connection reaches the
        reader as an error rather than being re-made quietly while events go by unheard."""
        return self._r.pubsub()

    # --- nodes --------------------------------------------------------------------------------

    async def register_node(
        self,
        node_id: str,
        base_url: str,
        ttl_s: float = DEFAULT_NODE_TTL_S,
        *,
        heartbeat_s: float | None = None,
    ) -> None:
        """Announce a node (a fresh incarnation: no rooms yet) and keep it alive in the
        background until stop_heartbeat/unregister_node/close. ``base_url`` is how browsers and
        agents reach the node (e.g. ``https://node-a.example:8080``), for redirects."""
        _check_id(node_id, "node_id")
        if not math.isfinite(ttl_s) or ttl_s <= 0:
            raise ValueError(f"ttl_s must be a positive number, got {ttl_s!r}")
        interval = heartbeat_s if heartbeat_s is not None else min(HEARTBEAT_S, ttl_s / 3)
        await self.stop_heartbeat(node_id)
        beat = _Heartbeat(base_url, ttl_s, time.time())
        self._nodes[node_id] = beat
        async with self._r.pipeline(transaction=True) as pipe:
            # Rooms live in memory: whatever an earlier process with this id listed is gone.
            pipe.delete(self._rooms_key(node_id))
            self._beat(pipe, node_id, beat)
            pipe.publish(self.events_channel, encode(NodeJoined(node_id, base_url)))
            await pipe.execute()
        beat.task = asyncio.create_task(
            self._heartbeat_forever(node_id, interval), name=f"directory-heartbeat-{node_id}"
        )

    def _beat(self, pipe: Any, node_id: str, beat: _Heartbeat) -> None:
        info = {"node_id": node_id, "base_url": beat.base_url, "registered_s": beat.registered_s}
        # SET (not PEXPIRE): a node whose key lapsed (Redis restarted, a long stall) comes back.
        pipe.set(self._node_key(node_id), json.dumps(info), px=max(1, int(beat.ttl_s * 1000)))
        pipe.sadd(self._k("nodes"), node_id)
        pipe.pexpire(self._rooms_key(node_id), self._stale_ms)
        pipe.delete(self._dead_key(node_id))  # last: heartbeat() reads whether it was there

    async def heartbeat(self, node_id: str) -> None:
        """Refresh a node registered through this object once (the background task does this).
        A node that had been declared dead announces itself again, with the rooms it lists."""
        beat = self._nodes.get(node_id)
        if beat is None:
            raise KeyError(f"node {node_id!r} is not registered through this directory")
        async with self._r.pipeline(transaction=True) as pipe:
            self._beat(pipe, node_id, beat)
            replies = await pipe.execute()
        if replies[-1]:
            # The others dropped its rooms from their lists when it was declared dead.
            rooms = await self._r.hgetall(self._rooms_key(node_id))
            listed = tuple(
                room_listing(_str(room_id), summary, node_id)
                for room_id, summary in _summaries(rooms)
            )
            event = NodeJoined(node_id, beat.base_url, listed)
            await self._r.publish(self.events_channel, encode(event))
            log.warning("directory: node %s was declared dead and is back", node_id)

    async def _heartbeat_forever(self, node_id: str, interval_s: float) -> None:
        while True:
            honour_cancel()
            await asyncio.sleep(interval_s)
            try:
                await self.heartbeat(node_id)
            except (RedisError, OSError) as e:
                # Keep trying: a Redis blip must not make a healthy node give up its rooms.
                log.warning("directory heartbeat of node %s failed: %s", node_id, e)

    async def stop_heartbeat(self, node_id: str) -> None:
        """Stop refreshing a node; other nodes see it dead within its TTL (as after a crash)."""
        beat = self._nodes.pop(node_id, None)
        if beat is not None and beat.task is not None:
            beat.task.cancel()
            with contextlib.suppress(asyncio.CancelledError):
                await beat.task

    async def unregister_node(self, node_id: str) -> None:
        """A clean shutdown: stop the heartbeat and remove the node, its rooms and their tokens
        now rather than when the TTL runs out."""
        await self.stop_heartbeat(node_id)
        rooms = await self._r.hkeys(self._rooms_key(node_id))
        for room_id in rooms:
            await self.remove_room(_str(room_id), node_id)
        async with self._r.pipeline(transaction=True) as pipe:
            pipe.delete(self._node_key(node_id), self._rooms_key(node_id), self._dead_key(node_id))
            pipe.srem(self._k("nodes"), node_id)
            pipe.publish(self.events_channel, encode(NodeGone("node_left", node_id)))
            await pipe.execute()

    async def leave(self, node_id: str) -> None:
        """A clean stop that hands the node's rooms on: its heartbeat stops and its presence
        ends now, declared dead at once (``node_left``), its rooms still listed, so that a live
        node adopts them now (where a crash waits for the TTL)."""
        await self.stop_heartbeat(node_id)
        async with self._r.pipeline(transaction=True) as pipe:
            pipe.delete(self._node_key(node_id))
            pipe.set(self._dead_key(node_id), "1", px=self._stale_ms)
            pipe.publish(self.events_channel, encode(NodeGone("node_left", node_id)))
            await pipe.execute()

    async def declare_dead_nodes(self) -> list[str]:
        """Declare dead, once each, the registered nodes whose heartbeat key has expired
        (``node_dead`` events); the ids declared by this call. Every node calls this about once
        a second; the claim key makes one of them the one that tells. Nodes registered through
        this object are alive by definition (this process runs them) and are never declared."""
        ids = sorted(_str(n) for n in await self._r.smembers(self._k("nodes")))
        if not ids:
            return []
        raws = await self._r.mget([self._node_key(n) for n in ids])
        declared = []
        for node_id, raw in zip(ids, raws, strict=True):
            if raw is not None or node_id in self._nodes:
                continue
            event = encode(NodeGone("node_dead", node_id))
            told = await self._declare_dead(
                keys=[self._node_key(node_id), self._dead_key(node_id)],
                args=[self._stale_ms, self.events_channel, event],
            )
            if told:
                declared.append(node_id)
        return declared

    async def node_alive(self, node_id: str) -> bool:
        return bool(await self._r.exists(self._node_key(node_id)))

    async def node(self, node_id: str) -> NodeInfo | None:
        """A live node's announcement, or None if it is unknown or dead."""
        raw = await self._r.get(self._node_key(node_id))
        return None if raw is None else _node_info(raw)

    async def nodes(self) -> list[NodeInfo]:
        """The live nodes, by id."""
        ids = sorted(_str(n) for n in await self._r.smembers(self._k("nodes")))
        if not ids:
            return []
        raws = await self._r.mget([self._node_key(n) for n in ids])
        return [_node_info(raw) for raw in raws if raw is not None]

    # --- rooms --------------------------------------------------------------------------------

    async def add_room(self, room_id: str, node_id: str, summary: Mapping[str, Any]) -> bool:
        """List (or update the listing of) a room hosted by ``node_id``. ``summary`` is what
        the dashboard shows for it (e.g. Room.status()): JSON data. False, and nothing written,
        if another node owns the room (it adopted it while this one was taken for dead)."""
        _check_id(room_id, "room_id")
        _check_id(node_id, "node_id")
        data = json.dumps(dict(summary), allow_nan=False)
        entry = room_listing(room_id, summary, node_id)
        created: DashEvent = RoomListed("room_created", entry)
        changed: DashEvent = RoomListed("room_changed", entry, created.t_s)
        done = await self._list_room(
            keys=[self._rooms_key(node_id), self._k("room", room_id)],
            args=[
                room_id,
                data,
                self._stale_ms,
                node_id,
                self.events_channel,
                encode(created),
                encode(changed),
            ],
        )
        return int(done) >= 0

    async def save_room(
        self,
        room_id: str,
        node_id: str,
        name: str,
        config: Mapping[str, Any],
        therapist_id: int | None,
        created_s: float,
        trials_done: int,
        plan: Mapping[str, Any],
    ) -> None:
        """Keep what a room was created with and where it starts, for an adopter (JSON data)."""
        _check_id(room_id, "room_id")
        _check_id(node_id, "node_id")
        created = {
            "name": name,
            "config": dict(config),
            "therapist_id": therapist_id,
            "created_s": float(created_s),
        }
        progress = {"trials_done": int(trials_done), "plan": dict(plan)}
        async with self._r.pipeline(transaction=True) as pipe:
            pipe.set(self._k("room", room_id, "config"), json.dumps(created, allow_nan=False))
            pipe.set(self._k("room", room_id, "progress"), json.dumps(progress, allow_nan=False))
            await pipe.execute()

    async def save_progress(
        self, room_id: str, node_id: str, trials_done: int, plan: Mapping[str, Any]
    ) -> bool:
        """Where the room's session stands now; False (nothing written) unless ``node_id``
        owns the room."""
        data = json.dumps({"trials_done": int(trials_done), "plan": dict(plan)}, allow_nan=False)
        keys = [self._k("room", room_id), self._k("room", room_id, "progress")]
        return bool(await self._save_progress(keys=keys, args=[node_id, data]))

    async def saved_room(self, room_id: str) -> SavedRoom | None:
        """What :meth:`save_room`, :meth:`save_progress` and :meth:`add_tokens` kept of a room
        (tokens expired by now left out); None if it was not kept, or not as JSON it wrote."""
        async with self._r.pipeline(transaction=False) as pipe:
            pipe.get(self._k("room", room_id, "config"))
            pipe.get(self._k("room", room_id, "progress"))
            pipe.smembers(self._k("room", room_id, "tokens"))
            raw_created, raw_progress, hashes = await pipe.execute()
        if raw_created is None or raw_progress is None:
            return None
        hashes = sorted(_str(h) for h in hashes)
        raws = await self._r.mget([self._k("token", h) for h in hashes]) if hashes else []
        now = time.time()
        tokens: dict[str, TokenRecord] = {}
        try:
            created, progress = json.loads(raw_created), json.loads(raw_progress)
            for h, raw in zip(hashes, raws, strict=True):
                if raw is None:
                    continue  # expired (its key with it)
                data = json.loads(raw)
                rec = TokenRecord(
                    room_id, str(data["role"]), int(data["slot"]), float(data["expires_s"])
                )
                if rec.expires_s >= now:
                    tokens[h] = rec
            therapist = created["therapist_id"]
            return SavedRoom(
                room_id,
                str(created["name"]),
                dict(created["config"]),
                None if therapist is None else int(therapist),
                float(created["created_s"]),
                int(progress["trials_done"]),
                dict(progress["plan"]),
                tokens,
            )
        except (ValueError, KeyError, TypeError):
            log.warning("directory: the saved state of room %s is not readable", room_id)
            return None

    async def orphans(self) -> list[tuple[str, str]]:
        """``(room id, node id)`` of every room still listed by a node declared dead (not one
        registered through this object): the rooms waiting for an adopter, by node, then room
        id. A node whose key lapsed but that nobody declared dead yet is left for the next
        round, so its ``node_dead`` is told before its rooms are listed elsewhere."""
        ids = sorted(_str(n) for n in await self._r.smembers(self._k("nodes")))
        ids = [n for n in ids if n not in self._nodes]
        if not ids:
            return []
        async with self._r.pipeline(transaction=False) as pipe:
            for n in ids:
                pipe.exists(self._node_key(n))
                pipe.exists(self._dead_key(n))
                pipe.hkeys(self._rooms_key(n))
            replies = await pipe.execute()
        out: list[tuple[str, str]] = []
        for i, node_id in enumerate(ids):
            alive, declared, listed = replies[3 * i : 3 * i + 3]
            if not alive and declared:
                out += [(_str(r), node_id) for r in sorted(listed, key=_str)]
        return out

    async def listed_by(self, node_id: str) -> list[str]:
        """The room ids ``node_id``'s list holds (e.g. a restarted node's former incarnation's,
        read before it registers again)."""
        return sorted(_str(r) for r in await self._r.hkeys(self._rooms_key(node_id)))

    async def claim_room(self, room_id: str, dead_node: str, node_id: str) -> bool:
        """Take a room over from ``dead_node`` (dead, or ``node_id``'s own former incarnation):
        atomically, so of several nodes claiming the room exactly one gets True. The room
        leaves the dead node's list; the caller rebuilds it and lists it with add_room."""
        _check_id(room_id, "room_id")
        _check_id(node_id, "node_id")
        _check_id(dead_node, "dead_node")
        keys = [self._k("room", room_id), self._node_key(dead_node), self._rooms_key(dead_node)]
        return bool(await self._claim_room(keys=keys, args=[dead_node, node_id, room_id]))

    async def remove_room(self, room_id: str, node_id: str | None = None) -> bool:
        """Unlist a room and forget its tokens and saved state (the room closed). ``node_id``
        defaults to the node the directory has for the room. False if another node owns the
        room: only ``node_id``'s own list is changed then."""
        _check_id(room_id, "room_id")
        if node_id is None:
            found = await self._r.get(self._k("room", room_id))
            if found is None:
                return True
            node_id = _str(found)
        hashes = [_str(h) for h in await self._r.smembers(self._k("room", room_id, "tokens"))]
        gone = [self._k("room", room_id)]
        gone += [self._k("room", room_id, part) for part in ("tokens", "config", "progress")]
        gone += [self._k("token", h) for h in hashes]
        closed = encode(RoomClosed(room_id, node_id))
        done = await self._unlist_room(
            keys=[self._rooms_key(node_id), *gone],
            args=[room_id, self.events_channel, closed, node_id],
        )
        return int(done) >= 0

    async def rooms(self) -> list[dict[str, Any]]:
        """The rooms of all live nodes: each its summary plus ``id``, ``node_id`` and
        ``base_url``; ordered by node, then room id. Rooms of dead nodes are left out."""
        ids = sorted(_str(n) for n in await self._r.smembers(self._k("nodes")))
        if not ids:
            return []
        async with self._r.pipeline(transaction=False) as pipe:
            for n in ids:
                pipe.get(self._node_key(n))
                pipe.hgetall(self._rooms_key(n))
            replies = await pipe.execute()
        out: list[dict[str, Any]] = []
        gone: list[str] = []
        for i, node_id in enumerate(ids):
            raw, listed = replies[2 * i], replies[2 * i + 1]
            if raw is None:
                if not listed:
                    gone.append(node_id)  # dead and its rooms expired: nothing left to revive
                continue
            base_url = _node_info(raw).base_url
            for room_id, summary in _summaries(listed):
                out.append(
                    {**summary, "id": _str(room_id), "node_id": node_id, "base_url": base_url}
                )
        if gone:
            await self._r.srem(self._k("nodes"), *gone)
        return out

    async def locate_room(self, room_id: str) -> RoomLocation | None:
        """The live node hosting a room, or None (unknown room, closed, or its node is dead)."""
        found = await self._r.get(self._k("room", room_id))
        if found is None:
            return None
        node_id = _str(found)
        base_url = await self._hosting(node_id, room_id)
        return None if base_url is None else RoomLocation(room_id, node_id, base_url)

    async def _hosting(self, node_id: str, room_id: str) -> str | None:
        """The node's base URL if it is alive and (still, in this incarnation) lists the room."""
        async with self._r.pipeline(transaction=False) as pipe:
            pipe.get(self._node_key(node_id))
            pipe.hexists(self._rooms_key(node_id), room_id)
            raw, listed = await pipe.execute()
        if raw is None or not listed:
            return None
        return _node_info(raw).base_url

    # --- join tokens --------------------------------------------------------------------------

    async def add_token(
        self, token_hash: str, room_id: str, node_id: str, role: str, slot: int, expires_s: float
    ) -> None:
        """Register a room's join token (by hash) so any node can resolve it until it expires."""
        await self.add_tokens(node_id, {token_hash: TokenRecord(room_id, role, slot, expires_s)})

    async def add_tokens(self, node_id: str, tokens: Mapping[str, TokenRecord]) -> None:
        """Register several tokens at once: token hash → its record (as
        ``server.registry.RoomRegistry.tokens`` holds them)."""
        _check_id(node_id, "node_id")
        items = [(_token_hash(h), rec) for h, rec in tokens.items()]
        if not items:
            return
        async with self._r.pipeline(transaction=True) as pipe:
            for h, rec in items:
                _check_id(rec.room_id, "room_id")
                data = {
                    "room_id": rec.room_id,
                    "node_id": node_id,
                    "role": rec.role,
                    "slot": int(rec.slot),
                    "expires_s": float(rec.expires_s),
                }
                # The key dies when the token does, so an expired link resolves nowhere.
                pipe.set(
                    self._k("token", h),
                    json.dumps(data),
                    pxat=max(1, math.ceil(float(rec.expires_s) * 1000)),
                )
                pipe.sadd(self._k("room", rec.room_id, "tokens"), h)
            await pipe.execute()

    async def locate_token(self, token_hash: str) -> TokenLocation | None:
        """Where a join token leads, or None if it is unknown, expired, its room is gone or the
        node hosting the room is dead (or has not listed the room it adopted yet)."""
        found = await self._token(token_hash)
        if found is None:
            return None
        rec, host = found
        base_url = None if host is None else await self._hosting(host, rec.room_id)
        if host is None or base_url is None:
            return None
        return TokenLocation(rec.room_id, host, base_url, rec.role, rec.slot, rec.expires_s)

    async def token_in_transit(self, token_hash: str) -> bool:
        """Is this a valid token of a room that no live node serves yet, but whose owner is
        set: its node died and the room waits for an adopter, or the adopter is rebuilding it?
        Such a token is worth presenting again in a moment (locate_token says None meanwhile)."""
        found = await self._token(token_hash)
        if found is None:
            return False
        rec, host = found
        return host is not None and await self._hosting(host, rec.room_id) is None

    async def _token(self, token_hash: str) -> tuple[TokenRecord, str | None] | None:
        """An unexpired token's record and its room's owner (None: the room is gone)."""
        raw = await self._r.get(self._k("token", token_hash))
        if raw is None:
            return None
        try:
            data = json.loads(raw)
            room_id = str(data["room_id"])
            role, slot, expires_s = str(data["role"]), int(data["slot"]), float(data["expires_s"])
        except (ValueError, KeyError, TypeError):
            return None
        if expires_s < time.time():  # Redis expiry is the backstop; the record is the truth
            return None
        owner = await self._r.get(self._k("room", room_id))
        host = None if owner is None else _str(owner)
        return TokenRecord(room_id, role, slot, expires_s), host


def _node_info(raw: Any) -> NodeInfo:
    data = json.loads(raw)
    return NodeInfo(str(data["node_id"]), str(data["base_url"]), float(data["registered_s"]))


def _summaries(listed: Mapping[Any, Any]) -> list[tuple[Any, dict[str, Any]]]:
    """A rooms hash's (room id, summary) pairs by room id, unreadable entries left out."""
    out = []
    for room_id in sorted(listed, key=_str):
        try:
            summary = json.loads(listed[room_id])
        except ValueError:
            continue
        if isinstance(summary, dict):
            out.append((room_id, summary))
    return out


__all__ = [
    "NodeInfo",
    "RoomDirectory",
    "RoomLocation",
    "SavedRoom",
    "TokenLocation",
    "honour_cancel",
]
