"""The hub: the server's service layer over its live state. The I/O shell of the sans-IO rooms.

What the HTTP API (``server.api``), the sockets (``server.sockets``) and the lab view call is a
method here; the state itself lives in parts with one job each:

* ``server.registry`` — the live rooms and their join tokens, in memory;
* ``server.records_writer`` — the one DB thread (room records in order, the API's queries,
  expired sessions purged); the queries the API awaits are ``server.record_queries``;
* ``server.transport`` — frames onto the sockets, never blocking the relay;
* ``server.ticker`` — the 100 Hz tick and the per-room relay timers;
* ``server.clock`` — the server clock every wire time refers to;
* ``server.dash_stream`` — the dashboards' push stream of room-list events, which
  ``server.dash_events.ListingWatch`` finds four times a second (or a cluster's directory tells).

Rooms (``server.room``) are sans-IO; the hub calls their hooks with the server clock and then
:meth:`Hub.drain` moves what they produced onto sockets and into the records. Every call into a
room goes through :meth:`Hub.guard`: an exception in one room closes that room, records its trial
as aborted, and leaves the server and the other rooms running.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import time
from collections.abc import Callable, Mapping, Sequence
from typing import TYPE_CHECKING, Any, Protocol, TypeVar

from aiohttp import web

from game import protocol as p
from server import auth, room_views
from server.clock import ServerClock
from server.config import RoomConfig
from server.dash_events import ListingWatch, RoomClosed
from server.dash_stream import DashStream
from server.gc_policy import Collections, tune_gc
from server.record_ops import RecordOp, TrialEnded
from server.record_queries import RecordQueries
from server.records import OpenRoomRecord, Store, TokenRecord
from server.records_writer import RecordsWriter
from server.registry import RoomRegistry, Tokens
from server.room import Room, RoomError
from server.ticker import RelayTimers, Ticker
from server.transport import Conn, Transport

if TYPE_CHECKING:
    from server.cluster.directory import TokenLocation

__all__ = ["ClusterNodeLike", "Conn", "Hub", "Tokens", "tune_gc"]

log = logging.getLogger("haptinet.server")
T = TypeVar("T")

#: How often the rooms' summaries are compared with what was last listed: a change reaches the
#: dashboards within this (a summary is a few fields read from the room: cheap).
LISTING_WATCH_S = 0.25
#: Clustered, every this many rounds each live room is listed again whether or not it changed:
#: a Redis that restarted without its data gets the room list back within a second (the
#: directory then tells every node's dashboards the rooms as created).
RELIST_ROUNDS = 4


class ClusterNodeLike(Protocol):
    """What the server needs of ``server.cluster.node.ClusterNode`` (imported only when the
    server runs clustered, so the default install needs no Redis client)."""

    @property
    def node_id(self) -> str: ...

    async def room_created(
        self,
        room: Room,
        therapist_id: int | None,
        created_s: float,
        summary: dict[str, Any],
        tokens: Mapping[str, TokenRecord],
    ) -> None: ...

    async def room_listed(self, room_id: str, summary: dict[str, Any]) -> None:
        """List (again) a room whose summary may have changed; never raises."""
        ...

    async def room_closed(self, room_id: str) -> None: ...

    def saw_records(self, ops: Sequence[RecordOp]) -> None: ...

    async def locate(self, token_hash: str) -> TokenLocation | None: ...

    async def in_transit(self, token_hash: str) -> bool: ...

    async def rooms(self) -> list[dict[str, Any]]: ...

    async def node_urls(self) -> list[str]: ...


class Hub(RecordQueries):
    """One server process's live state behind the methods its handlers call (the records'
    queries are inherited from :class:`~server.record_queries.RecordQueries`)."""

    def __init__(self, store: Store) -> None:
        self.clock = ServerClock()
        self.registry = RoomRegistry()
        self.writer = RecordsWriter(store, self.clock.wall)
        self.transport = Transport()
        self.ticker = Ticker(self._tick)
        #: The scheduled full collections of the cyclic GC (server.gc_policy).
        self.collections = Collections()
        #: Room id → the ticker slice it ticks in (assigned at its first tick, to the emptiest).
        self._tick_slice: dict[str, int] = {}
        self._slice_load = [0] * self.ticker.slices
        self.relay_timers = RelayTimers(self.clock, self._relay_due)
        #: Rooms closed by an exception in one of their hooks.
        self.crashes = 0
        #: Set when the server runs as a node of a cluster (``serve --redis-url``).
        self.cluster: ClusterNodeLike | None = None
        #: The connected dashboards; what they are told of this server's rooms is ``listing``.
        self.dashboards = DashStream()
        self.listing = ListingWatch()
        # One writer of the listings at a time, so a room's close is never overtaken by an older
        # listing of it (which would list a closed room again, in the directory too).
        self._listing_lock = asyncio.Lock()
        self._listing_task: asyncio.Task[None] | None = None
        self._background: set[asyncio.Task[None]] = set()
        #: Live room id → the therapists who may read it besides the administrators (its owner
        #: and those it is shared with: server.access). Listed with the room, so each dashboard
        #: is pushed only the rooms it may read, whichever node hosts them.
        self.readers: dict[str, frozenset[int]] = {}

    def now(self) -> float:
        """The server clock (seconds; every wire time refers to it)."""
        return self.clock.now()

    # -- rooms -----------------------------------------------------------------------------------

    def create_room(self, config: RoomConfig, therapist_id: int | None) -> tuple[Room, Tokens]:
        """A new live room on this server (recorded, with its join tokens, on the DB thread)."""
        room, tokens, records = self.registry.create(config, self.clock.now(), time.time())
        self.readers[room.id] = frozenset(() if therapist_id is None else (therapist_id,))
        self.writer.add_room(room.id, config.name, config.to_json(), therapist_id, records)
        self.writer.write([room.progress()])  # from now on the room can be reopened
        return room, tokens

    async def open_room(self, config: RoomConfig, therapist_id: int | None) -> tuple[Room, Tokens]:
        """:meth:`create_room`, listed for the dashboards at once; clustered, announced to the
        directory with its tokens before this returns (so a join link works on any node)."""
        room, tokens = self.create_room(config, therapist_id)
        if self.cluster is None:
            await self.sync_listings()
            return room, tokens
        async with self._listing_lock:
            # The directory tells every node's dashboards (room_created), and keeps what an
            # adopter needs if this node dies.
            summary = self.listing.mark(room.id, self.room_summaries()[room.id])
            records = self.registry.token_records(room.id)
            await self.cluster.room_created(room, therapist_id, time.time(), summary, records)
        return room, tokens

    async def reopen_rooms(self) -> list[Room]:
        """Reopen the rooms these records say are open (the server was killed, or restarted,
        while they were live): each between trials, with its join tokens."""
        found = await self.writer.call(self.writer.store.open_rooms, time.time())
        return [room for rec in found if (room := await self.reopen_room(rec)) is not None]

    async def reopen_room(self, rec: OpenRoomRecord) -> Room | None:
        """A room rebuilt from its saved state: a trial the records still have running (its
        server died in it) is recorded as aborted at its last flush. None, and logged, if the
        saved state does not make a room (the records are left as they are)."""
        # The trial counter goes on after the last trial the records have (a saved progress
        # may be a step behind them), so no number is used twice.
        trials = await self.writer.call(self.writer.store.list_trials, rec.room.id)
        done = max([rec.trials_done, *(t.number for t in trials)])
        try:
            config = RoomConfig.from_json(rec.room.config)
            room = self.registry.reopen(
                rec.room.id, config, self.clock.now(), done, rec.plan, rec.tokens
            )
        except (ValueError, KeyError, TypeError) as exc:  # ConfigError is a ValueError
            log.error("room %s cannot be reopened from its saved state: %s", rec.room.id, exc)
            return None
        readers = await self.writer.call(self.writer.store.room_readers, room.id)
        self.readers[room.id] = readers or frozenset()
        aborted = await self.writer.call(self.writer.store.abort_unfinished, time.time(), room.id)
        log.warning(
            "room %s reopened after trial %d%s; it waits for its terminals and a Start",
            room.id,
            room.trials_done,
            f" (trial(s) {aborted} recorded as aborted)" if aborted else "",
        )
        return room

    def live_room(self, room_id: str) -> Room | None:
        return self.registry.get(room_id)

    def is_live(self, room: Room) -> bool:
        """False once the room was closed (or crashed): its sockets should end."""
        return room.id in self.registry.rooms  # once per received frame: no further call

    def lookup_token(self, token: str) -> TokenRecord | None:
        """The record of a live room's join token on this server (None: unknown or expired)."""
        return self.registry.lookup(token, time.time())

    def lookup_closed_upload(self, token: str) -> TokenRecord | None:
        """The record of a terminal token whose room closed on this server less than
        ``UPLOAD_GRACE_S`` ago (None otherwise): it may still upload recordings."""
        return self.registry.lookup_closed_upload(token, time.time())

    async def in_transit(self, token: str) -> bool:
        """Is this token's room between cluster nodes (its node died, and the node adopting it
        is not serving it yet)? False when not clustered."""
        return self.cluster is not None and await self.cluster.in_transit(auth.token_hash(token))

    async def adopt_room(self, rec: OpenRoomRecord) -> Room | None:
        """A cluster node adopting a dead node's room (server.cluster.adoption): rebuilt as
        :meth:`reopen_room` does, then listed at once, as this node's, so its join links lead
        here. A room already live here (an earlier attempt got that far) is only listed. None
        if these records do not hold the room open (they are not the dead node's)."""
        room = self.registry.get(rec.room.id)
        if room is None:
            recorded = await self.writer.call(self.writer.store.room, rec.room.id)
            if recorded is None or recorded.closed_s is not None:
                # Its trials would be recorded nowhere (or it was closed after all): a node
                # adopts only what its records hold open, i.e. records shared with the dead node.
                log.error(
                    "room %s cannot be adopted: these records do not hold it open (the nodes "
                    "of a cluster must share their records: --records postgresql://…)",
                    rec.room.id,
                )
                return None
            room = await self.reopen_room(rec)
        if room is not None:
            await self.sync_listings()
        return room

    def release_room(self, room_id: str) -> None:
        """Another node of the cluster hosts this room now (this one was taken for dead and the
        room adopted): motors off, its connections told to go there, and it is forgotten here
        without a record — the room and its records go on at its new host."""
        room = self.registry.get(room_id)
        if room is None:
            return
        with contextlib.suppress(Exception):
            room.close(self.clock.now(), "the room moved to another node", "redirect")
        room.records.clear()
        self.drain(room)
        self._forget_room(room, closed=False)

    async def locate_elsewhere(self, token: str) -> TokenLocation | None:
        """The node of the cluster that hosts this token's room (None: not clustered, or no
        node has it)."""
        if self.cluster is None:
            return None
        return await self.cluster.locate(auth.token_hash(token))

    def join_tokens(self, room_id: str) -> Tokens | None:
        """The plain join tokens of a live room (None: no such live room)."""
        return self.registry.join_tokens(room_id)

    def room_status(self, room: Room, now_s: float | None = None) -> dict[str, Any]:
        """The room's status JSON at ``now_s`` (default: now)."""
        return room_views.status(room, self.clock.now() if now_s is None else now_s)

    def room_statuses(self, now_s: float, room_id: str | None = None) -> list[dict[str, Any]]:
        """The status of every live room on this server (or of ``room_id``'s only)."""
        return [
            room_views.status(r, now_s)
            for r in self.registry.live()
            if room_id is None or r.id == room_id
        ]

    async def listed_rooms(self) -> list[dict[str, Any]]:
        """The live rooms' statuses; clustered, every node's (other nodes' marked ``remote``)."""
        live = self.room_statuses(self.clock.now())
        if self.cluster is not None:
            # Every node's live rooms, from the directory: a dashboard on any node sees them all.
            here = {r["id"] for r in live}
            node = self.cluster.node_id
            for r in live:
                r["node_id"] = node
            try:
                remote = await self.cluster.rooms()
            except Exception:  # Redis away: this node's own rooms are still worth listing
                log.warning("cannot read the cluster's room directory", exc_info=True)
                remote = []
            live += [{**r, "remote": True} for r in remote if r["id"] not in here]
        return live

    def room_summaries(self) -> dict[str, dict[str, Any]]:
        """Each live room's entry in the dashboards' room list (and the cluster directory),
        with who may read it (``readers``: server.access)."""
        return {
            room_id: {**summary, "readers": sorted(self.readers.get(room_id, ()))}
            for room_id, summary in self.registry.summaries().items()
        }

    async def share_room(self, room_id: str, username: str) -> frozenset[int]:
        """Share a room with another therapist (RecordsError: no such room or account); a
        live room here is listed again at once, so the new reader's dashboard is pushed it."""
        readers = await self.writer.call(self.writer.store.share_room, room_id, username)
        if room_id in self.readers:
            self.readers[room_id] = readers
            await self.sync_listings()
        return readers

    async def share_patient(self, code: str, username: str) -> frozenset[int]:
        w = self.writer
        return await w.call(w.store.share_patient, code, username)

    # -- the dashboards' room list ---------------------------------------------------------------

    async def sync_listings(self, relist: bool = False) -> None:
        """Tell what changed in this server's room list since the last call: a lone server
        tells its dashboards; a node writes the directory, which tells every node's dashboards
        (``relist``: every room, changed or not)."""
        async with self._listing_lock:
            events = self.listing.diff(self.room_summaries())
            if self.cluster is None:
                for event in events:
                    self.dashboards.publish(event)
                return
            listed = self.listing.listed()
            for event in events:
                if isinstance(event, RoomClosed):
                    await self.cluster.room_closed(event.room_id)
                elif not relist:
                    await self.cluster.room_listed(event.room_id, listed[event.room_id])
            if relist:
                for room_id, summary in listed.items():
                    await self.cluster.room_listed(room_id, summary)

    async def _watch_listings(self) -> None:
        rounds = 0
        while True:
            await asyncio.sleep(LISTING_WATCH_S)
            rounds += 1
            try:
                await self.sync_listings(relist=rounds % RELIST_ROUNDS == 0)
            except Exception:  # a bug here must not stop the room list for good
                log.exception("the dashboards' room list could not be brought up to date")

    # -- therapist actions on a room (RoomError: not now, and why) -------------------------------

    def start_trials(self, room: Room, skip_questionnaires: bool = False) -> int | None:
        """Start: the next trial now, and the plan runs on by itself after it."""
        number = self.guard(room, room.start_trial, self.clock.now(), skip_questionnaires)
        room.run_plan()
        return number

    def next_trial(self, room: Room, skip_questionnaires: bool = False) -> int | None:
        return self.guard(room, room.start_trial, self.clock.now(), skip_questionnaires)

    def pause(self, room: Room) -> None:
        self.guard(room, room.pause, self.clock.now())

    def stop(self, room: Room, reason: str) -> float:
        """STOP to every terminal of the room; the server time it was sent at."""
        now = self.clock.now()
        self.guard(room, room.stop, now, reason)
        return now

    def close_room(self, room: Room, reason: str) -> None:
        self.guard(room, room.close, self.clock.now(), reason)
        self._forget_room(room)

    # -- calling into rooms ----------------------------------------------------------------------

    def guard(self, room: Room, fn: Callable[..., T], *args: Any) -> T | None:
        """Run ``fn(*args)`` (a room hook); an exception closes this room only. RoomError passes
        through, after the room's outputs are drained."""
        try:
            result = fn(*args)
        except RoomError:
            self.drain(room)
            raise
        except Exception as exc:
            self.crash_room(room, exc)
            return None
        self.drain(room)
        return result

    def crash_room(self, room: Room, exc: BaseException) -> None:
        self.crashes += 1
        log.error("room %s failed and is closed: %r", room.id, exc, exc_info=exc)
        trial = room.trial
        try:
            room.close(self.clock.now(), f"internal error: {type(exc).__name__}")
        except Exception:
            log.exception("room %s: closing after a failure failed too", room.id)
            room.outbox.clear()
            room.records.clear()
            for s in room.slots:
                if s.key is not None:
                    room.to_close.append(
                        (
                            s.key,
                            1011,
                            b'{"type":"error","code":"room_closed","message":"internal error"}',
                        )
                    )
        if trial is not None and not any(isinstance(op, TrialEnded) for op in room.records):
            room.records.append(
                TrialEnded(room.id, trial.number, self.clock.now(), "aborted", {}, [])
            )
        self.drain(room)
        self._forget_room(room)

    def _forget_room(self, room: Room, closed: bool = True) -> None:
        """The room is gone from this server; ``closed``: in the records too (not when another
        node took it over, where it lives on)."""
        # A closed room's terminals may still upload its last trial's recordings for a while.
        self.registry.forget(room.id, time.time() if closed else None)
        self.readers.pop(room.id, None)
        self.relay_timers.cancel(room.id)
        s = self._tick_slice.pop(room.id, None)
        if s is not None:
            self._slice_load[s] -= 1
        if closed:
            self.writer.close_room(room.id)
        # The dashboards hear it now (and clustered, the directory unlists it), not at the next
        # round of the watch. (Without a running loop, as in a sans-IO test, the watch would.)
        with contextlib.suppress(RuntimeError):
            task = asyncio.get_running_loop().create_task(self.sync_listings())
            self._background.add(task)  # held: the loop keeps only a weak reference
            task.add_done_callback(self._background.discard)

    def drain(self, room: Room) -> None:
        """Move what the room produced onto the sockets and into the records; set its relay
        timer for the next packet held in its links."""
        if room.outbox:
            conns = self.transport.conns
            send = self.transport.send
            for key, frame in room.outbox:
                c = conns.get(key)
                if c is not None:
                    send(c, frame)
            room.outbox.clear()
        if room.to_close:
            conns = self.transport.conns
            for key, code, frame in room.to_close:
                c = conns.get(key)
                if c is not None:
                    self.transport.close_conn(c, code, frame)
            room.to_close.clear()
        if room.records:
            if self.cluster is not None:
                self.cluster.saw_records(room.records)  # progress goes to the directory too
            self.writer.write(room.records)
            room.records = []
        self.relay_timers.schedule(room)

    def _relay_due(self, room: Room) -> None:
        if self.registry.is_live(room):
            self.guard(room, room.poll, self.clock.now())

    def _tick(self, k: int) -> None:
        """Slice ``k`` of the 100 Hz tick: the rooms of that slice (server.ticker.TICK_SLICES)."""
        now = self.clock.now()
        slices = self._tick_slice
        for room in self.registry.live():
            s = slices.get(room.id)
            if s is None:
                load = self._slice_load
                s = load.index(min(load))
                load[s] += 1
                slices[room.id] = s
            if s == k:
                self.guard(room, room.tick, now)
        if k == 0:
            # In the first slice: the rooms of this slice have just ticked, so a collection's
            # pause delays states by at most itself, never a room's tick past its own slice.
            self.collections.run_if_due(now)
        # After shutdown() the DB thread takes no work; the rooms' ticks must not die of it.
        with contextlib.suppress(RuntimeError):
            self.writer.purge_if_due(time.time())

    # -- connections -----------------------------------------------------------------------------

    def add_conn(
        self, ws: web.WebSocketResponse, transport: asyncio.BaseTransport | None = None
    ) -> Conn:
        return self.transport.add_conn(ws, transport)

    async def remove_conn(self, c: Conn) -> None:
        await self.transport.remove_conn(c)

    def send(self, c: Conn, frame: bytes) -> None:
        self.transport.send(c, frame)

    def close_conn(self, c: Conn, code: int, error_frame: bytes | None) -> None:
        self.transport.close_conn(c, code, error_frame)

    # -- the server as /api/status shows it ------------------------------------------------------

    def connection_count(self) -> int:
        return len(self.transport.conns)

    def crash_count(self) -> int:
        """Rooms closed by an exception in one of their hooks since the server started."""
        return self.crashes

    def tick_stats(self) -> dict[str, Any]:
        """Lateness of the recent 100 Hz ticks against their deadlines (ms), for /api/status,
        with how frames reached the sockets (for the load test)."""
        stats = self.ticker.stats()
        if stats["window"]:
            tr = self.transport
            stats["direct_frames"] = tr.direct_frames
            stats["direct_writes"] = tr.direct_writes
            stats["queued_frames"] = tr.queued_frames
            stats["gc"] = self.collections.stats()
        return stats

    # -- start and stop --------------------------------------------------------------------------

    async def flush_records(self) -> None:
        """Wait until every record handed to the DB thread so far is written."""
        await self.writer.flush()

    def start(self) -> None:
        tune_gc()
        self.ticker.start()
        self._listing_task = asyncio.get_running_loop().create_task(
            self._watch_listings(), name="listing-watch"
        )

    async def shutdown(self) -> None:
        self.ticker.cancel()
        if self._listing_task is not None:
            self._listing_task.cancel()
        now = self.clock.now()
        for room in self.registry.live():
            if room.trial is not None:
                # Motors off first, then the trial is recorded as stopped by the shutdown.
                self.guard(room, room.stop, now, "server shutting down")
        err = p.encode(p.Error("server_shutdown", "the server is stopping"))
        await self.transport.close_all(p.CLOSE_CODES["server_shutdown"], err, 2.0)
        await self.dashboards.close_all(1.0)
        await self.flush_records()
        self.writer.shutdown()
