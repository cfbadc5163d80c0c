"""The server's live state: rooms, connections, the clock, the records thread. The I/O shell.

Rooms (``server.room``) are sans-IO; the hub calls their hooks with the server clock and then
:meth:`Hub.drain` moves what they produced onto sockets (written straight to the transport, one
write per connection per event-loop iteration, while the socket keeps up; otherwise through the
connection's queue and writer task, so a slow client never blocks the relay) and into the
records (one DB thread, in order, so a trial's rows always follow its start). Every call into a
room goes through :meth:`Hub.guard`: an exception in one room closes that room, records its trial
as aborted, and leaves the server and the other rooms running.
"""

from __future__ import annotations

import asyncio
import contextlib
import gc
import itertools
import logging
import secrets
import time
from collections import deque
from collections.abc import Callable, Mapping
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any, Protocol, TypeVar, assert_never

from aiohttp import WSMsgType, web

from server import auth
from server.config import RoomConfig
from server.record_ops import FramesAppended, LogAppended, RecordOp, TrialEnded, TrialStarted
from server.records import Store, TokenRecord
from server.room import RELAY_BATCH_S, Room, RoomError

if TYPE_CHECKING:
    from server.cluster.directory import TokenLocation

log = logging.getLogger("haptinet.server")
T = TypeVar("T")

#: A connection whose unsent frames pile up beyond this is too slow to be useful (and would eat
#: memory): it is closed. A terminal normally has < 5 queued.
MAX_QUEUED_FRAMES = 2000
TICK_S = 0.010
#: A frame goes straight into the socket's transport while the transport holds less than this
#: unsent (and nothing is queued before it); beyond, frames wait in the connection's queue for its
#: writer task, which honours aiohttp's flow control.
DIRECT_WRITE_MAX_BUFFERED = 65536
#: The referee tick's lateness statistics cover the last this many ticks (10 s at 100 Hz).
TICK_WINDOW = 1000
#: The server clock starts here so that no client can get away with assuming it equals its own.
SERVER_CLOCK_ORIGIN_S = 1000.0
#: Expired therapist sessions and join tokens are deleted from the records this often (wall
#: clock). Logins refuse an expired session anyway; this only keeps the tables from growing.
PURGE_PERIOD_S = 60.0


def tune_gc() -> None:
    """Keep the cyclic garbage collector from stalling the relay.

    Under load the server allocates ~10 objects per relayed packet (frames, messages, log rows),
    so CPython's default thresholds (700, 10, 10) run a young collection every few hundred
    packets and a full one every few seconds, and a full collection walks every live object: a
    measured 20–80 ms stall at 90–150 terminals, which is the p99. Everything alive at start-up
    (modules, the app) is moved out of the collector's sight, and collections run 100× less often;
    almost nothing the relay allocates is cyclic, so memory is still freed by reference counting.
    """
    gc.freeze()
    gc.set_threshold(100_000, 50, 100)


class ServerClock:
    """Monotonic seconds with an arbitrary origin: the clock every wire time refers to."""

    def __init__(self) -> None:
        self.offset_s = SERVER_CLOCK_ORIGIN_S - time.monotonic()
        self._wall_minus_server_s = time.time() - self.now()

    def now(self) -> float:
        return time.monotonic() + self.offset_s

    def wall(self, t_server_s: float) -> float:
        """The Unix time of a server time (for dates in the records)."""
        return t_server_s + self._wall_minus_server_s

    def loop_time(self, t_server_s: float) -> float:
        """``loop.time()`` is ``time.monotonic()``: the event loop's time of a server time."""
        return t_server_s - self.offset_s


class ClusterNodeLike(Protocol):
    """What the server needs of ``server.cluster.node.ClusterNode`` (imported only when the
    server runs clustered, so the default install needs no Redis client)."""

    @property
    def node_id(self) -> str: ...

    async def room_created(
        self, room_id: str, summary: dict[str, Any], tokens: Mapping[str, TokenRecord]
    ) -> None: ...

    async def room_closed(self, room_id: str) -> None: ...

    async def locate(self, token_hash: str) -> TokenLocation | None: ...

    async def rooms(self) -> list[dict[str, Any]]: ...


@dataclass
class Conn:
    key: int
    ws: web.WebSocketResponse
    role: str = ""
    room_id: str | None = None
    slot: int = -1
    queue: asyncio.Queue[tuple[bytes, int | None]] = field(default_factory=asyncio.Queue)
    writer: asyncio.Task[None] | None = None
    closing: bool = False
    #: The socket's transport, for the direct-write fast path of :meth:`Hub.send` (None: always
    #: through the queue).
    transport: asyncio.WriteTransport | None = None
    #: Framed bytes for the transport, written together at the end of this loop iteration.
    pending: list[bytes] = field(default_factory=list)


def _ws_text_header(n: int) -> bytes:
    """RFC 6455 header of one unmasked, final text frame of ``n`` payload bytes (n < 2^16)."""
    if n < 126:
        return bytes((0x81, n))
    return bytes((0x81, 126, n >> 8, n & 0xFF))


@dataclass
class Tokens:
    terminals: list[str]
    patients: list[str]
    viewer: str


class Hub:
    def __init__(self, store: Store) -> None:
        self.store = store
        self.clock = ServerClock()
        self.rooms: dict[str, Room] = {}
        self.conns: dict[int, Conn] = {}
        self._keys = itertools.count(1)
        self._db = ThreadPoolExecutor(max_workers=1, thread_name_prefix="haptinet-db")
        #: (room id, trial number) → records trial id; touched only by the DB thread.
        self._trial_ids: dict[tuple[str, int], int] = {}
        #: token hash → its record, for live rooms (also persisted; the hub answers hellos from
        #: memory so a join never waits for the disk).
        self.tokens: dict[str, TokenRecord] = {}
        #: The plain tokens of each live room, so the dashboard can show its join links again
        #: (the records keep only hashes; a server restart ends the rooms anyway).
        self.room_tokens: dict[str, Tokens] = {}
        self._relay_timers: dict[str, tuple[float, asyncio.TimerHandle]] = {}
        self._ticker: asyncio.Task[None] | None = None
        self.crashes = 0
        #: Set when the server runs as a node of a cluster (``serve --redis-url``).
        self.cluster: ClusterNodeLike | None = None
        #: Lateness (s) of the last :data:`TICK_WINDOW` referee ticks against their deadlines.
        self.tick_lateness: deque[float] = deque(maxlen=TICK_WINDOW)
        self.ticks = 0
        #: Frames written straight to a transport vs through a writer task (for the load test).
        self.direct_frames = 0
        self.queued_frames = 0
        self.direct_writes = 0
        #: Connections with framed bytes in ``pending``; flushed once per loop iteration.
        self._dirty: list[Conn] = []
        #: Wall-clock time of the next purge of expired sessions (0: at the first tick).
        self._next_purge_s = 0.0

    # -- records thread --------------------------------------------------------------------------

    async def db(self, fn: Callable[..., T], *args: Any) -> T:
        return await asyncio.get_running_loop().run_in_executor(self._db, fn, *args)

    def _submit_records(self, ops: list[RecordOp]) -> None:
        if ops:
            self._db.submit(self._apply_records, ops)

    def _apply_records(self, ops: list[RecordOp]) -> None:
        for op in ops:
            try:
                self._apply_record(op)
            except Exception:  # a records failure must not kill the DB thread for everyone
                log.exception(
                    "records: %s for room %s trial %s failed",
                    type(op).__name__,
                    op.room_id,
                    op.number,
                )

    def _apply_record(self, op: RecordOp) -> None:
        key = (op.room_id, op.number)
        # Records keep wall-clock dates; the room speaks server-clock seconds.
        match op:
            case TrialStarted():
                rec = self.store.start_trial(
                    op.room_id,
                    op.number,
                    op.condition,
                    op.resistance_n,
                    op.predictor,
                    op.latency_profile,
                    op.users,
                    op.seconds,
                    op.trajectory,
                    op.trajectory_seed,
                    self.clock.wall(op.started_s),
                    op.patients,
                    op.phase,
                )
                self._trial_ids[key] = rec.id
            case LogAppended():
                self.store.append_log(self._trial_ids[key], op.rows)
            case FramesAppended():
                self.store.append_frames(self._trial_ids[key], op.rows)
            case TrialEnded():
                self.store.finish_trial(
                    self._trial_ids[key],
                    self.clock.wall(op.ended_s),
                    op.status,
                    op.room_metrics,
                    op.user_metrics,
                )
            case _:
                assert_never(op)

    def purge_if_due(self, wall_s: float) -> bool:
        """Hand a purge of expired sessions and join tokens to the DB thread if the last one is
        :data:`PURGE_PERIOD_S` old (the ticker calls this with ``time.time()``). True if it did."""
        if wall_s < self._next_purge_s:
            return False
        self._next_purge_s = wall_s + PURGE_PERIOD_S
        self._db.submit(self._purge, wall_s)
        return True

    def _purge(self, wall_s: float) -> None:
        try:
            n = self.store.purge_expired(wall_s)
        except Exception:  # the records may be away for a moment: the next period tries again
            log.exception("records: purging expired sessions and join tokens failed")
            return
        if n:
            log.info("records: purged %d expired sessions and join tokens", n)

    async def flush_records(self) -> None:
        """Wait until every record handed to the DB thread so far is written."""
        await self.db(lambda: None)

    # -- rooms -----------------------------------------------------------------------------------

    def create_room(self, config: RoomConfig, therapist_id: int | None) -> tuple[Room, Tokens]:
        room_id = secrets.token_hex(5)
        now = self.clock.now()
        room = Room(room_id, config, now, link_seed=len(self.rooms) + 1)
        self.rooms[room_id] = room
        expires = time.time() + config.token_ttl_s
        tokens = Tokens(
            terminals=[auth.new_token() for _ in range(config.users)],
            patients=[auth.new_token() for _ in range(config.users)],
            viewer=auth.new_token(),
        )
        records: list[TokenRecord] = []
        for role, slot, tok in (
            *(("terminal", i, t) for i, t in enumerate(tokens.terminals)),
            *(("patient", i, t) for i, t in enumerate(tokens.patients)),
            ("viewer", -1, tokens.viewer),
        ):
            rec = TokenRecord(room_id, role, slot, expires)
            self.tokens[auth.token_hash(tok)] = rec
            records.append(rec)
        hashes = [auth.token_hash(t) for t in (*tokens.terminals, *tokens.patients, tokens.viewer)]
        self.room_tokens[room_id] = tokens

        def persist() -> None:
            self.store.add_room(room_id, config.name, config.to_json(), therapist_id, time.time())
            for h, rec in zip(hashes, records, strict=True):
                self.store.add_token(h, rec.room_id, rec.role, rec.slot, rec.expires_s)

        self._db.submit(persist)
        return room, tokens

    def lookup_token(self, token: str) -> TokenRecord | None:
        rec = self.tokens.get(auth.token_hash(token))
        if rec is None or rec.expires_s < time.time():
            return None
        return rec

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

    def close_room(self, room: Room, reason: str) -> None:
        self.guard(room, room.close, self.clock.now(), reason)
        self._forget_room(room)

    def _forget_room(self, room: Room) -> None:
        self.rooms.pop(room.id, None)
        self.room_tokens.pop(room.id, None)
        for h in [h for h, rec in self.tokens.items() if rec.room_id == room.id]:
            del self.tokens[h]
        timer = self._relay_timers.pop(room.id, None)
        if timer:
            timer[1].cancel()
        rid = room.id
        self._db.submit(lambda: self.store.close_room(rid, time.time()))
        if self.cluster is not None:
            asyncio.get_running_loop().create_task(self.cluster.room_closed(rid))

    def room_summaries(self) -> dict[str, dict[str, Any]]:
        """What the cluster directory lists for each live room (any node's dashboard shows it)."""
        now = self.clock.now()
        out = {}
        for room in self.rooms.values():
            st = room.status(now)
            out[room.id] = {
                "name": st["name"],
                "state": st["state"],
                "users": room.config.users,
                "trials_done": st["trials_done"],
                "phase": st["phase"],
            }
        return out

    def room_token_records(self, room_id: str) -> dict[str, TokenRecord]:
        return {h: rec for h, rec in self.tokens.items() if rec.room_id == room_id}

    # -- moving bytes ----------------------------------------------------------------------------

    def drain(self, room: Room) -> None:
        if room.outbox:
            conns = self.conns
            for key, frame in room.outbox:
                c = conns.get(key)
                if c is not None:
                    self.send(c, frame)
            room.outbox.clear()
        if room.to_close:
            for key, code, frame in room.to_close:
                c = self.conns.get(key)
                if c is not None:
                    self.close_conn(c, code, frame)
            room.to_close.clear()
        if room.records:
            self._submit_records(room.records)
            room.records = []
        self._schedule_relay(room)

    def send(self, c: Conn, frame: bytes) -> None:
        if c.closing:
            return
        tr = c.transport
        if (
            tr is not None
            and c.queue.empty()
            and len(frame) < 65536
            and not tr.is_closing()
            and not c.ws.closed
            and tr.get_write_buffer_size() < DIRECT_WRITE_MAX_BUFFERED
        ):
            # Nothing is queued before this frame and the socket keeps up: no queue and no task
            # switch. The frame joins the connection's pending bytes, which go to the transport in
            # one write at the end of this event-loop iteration (:meth:`_flush_pending`), so the
            # frames a connection gets in one iteration cost one system call.
            if not c.pending:
                if not self._dirty:
                    asyncio.get_running_loop().call_soon(self._flush_pending)
                self._dirty.append(c)
            c.pending.append(_ws_text_header(len(frame)))
            c.pending.append(frame)
            self.direct_frames += 1
            return
        if c.pending:
            self._flush_conn(c)  # keep the order: what is pending goes before anything queued
        self.queued_frames += 1
        if c.queue.qsize() > MAX_QUEUED_FRAMES:
            self.close_conn(
                c,
                1008,
                b'{"type":"error","code":"flood","message":'
                b'"client too slow: outbound queue overflow"}',
            )
            return
        c.queue.put_nowait((frame, None))

    def _flush_conn(self, c: Conn) -> None:
        data = b"".join(c.pending)
        c.pending.clear()
        tr = c.transport
        # Never after a close frame (aiohttp answers a client's close by itself): dropped, as the
        # writer task's send would have been.
        if tr is not None and not tr.is_closing() and not c.ws.closed:
            tr.write(data)
            self.direct_writes += 1

    def _flush_pending(self) -> None:
        dirty, self._dirty = self._dirty, []
        for c in dirty:
            if c.pending:
                self._flush_conn(c)

    def close_conn(self, c: Conn, code: int, error_frame: bytes | None) -> None:
        if c.closing:
            return
        if c.pending:
            self._flush_conn(c)
        c.closing = True
        if error_frame is not None:
            c.queue.put_nowait((error_frame, None))
        c.queue.put_nowait((b"", code))

    def add_conn(
        self, ws: web.WebSocketResponse, transport: asyncio.BaseTransport | None = None
    ) -> Conn:
        c = Conn(next(self._keys), ws)
        if isinstance(transport, asyncio.WriteTransport):
            c.transport = transport
        c.writer = asyncio.get_running_loop().create_task(self._writer(c))
        self.conns[c.key] = c
        return c

    async def remove_conn(self, c: Conn) -> None:
        self.conns.pop(c.key, None)
        if c.pending:
            self._flush_conn(c)
        if c.writer is not None and not c.writer.done():
            if not c.closing:
                c.closing = True
                c.queue.put_nowait((b"", 1000))
            try:
                await asyncio.wait_for(c.writer, 2.0)
            except (TimeoutError, asyncio.CancelledError):
                c.writer.cancel()

    async def _writer(self, c: Conn) -> None:
        ws = c.ws
        q = c.queue
        try:
            while True:
                frame, close_code = await q.get()
                if close_code is not None:
                    await ws.close(code=close_code)
                    return
                await ws.send_frame(frame, WSMsgType.TEXT)
        except (ConnectionError, RuntimeError, asyncio.CancelledError):
            return

    # -- relay timing ----------------------------------------------------------------------------

    def _schedule_relay(self, room: Room) -> None:
        due = room.next_due()
        if due is None:
            return
        current = self._relay_timers.get(room.id)
        if current is not None and current[0] <= due:
            return
        if current is not None:
            current[1].cancel()
        loop = asyncio.get_running_loop()
        # epoll rounds a timeout up to the next millisecond, so a timer fires 0–1 ms late: aim
        # half a batch early, and the room hands out everything due within the batch.
        handle = loop.call_at(self.clock.loop_time(due - RELAY_BATCH_S), self._relay_due, room)
        self._relay_timers[room.id] = (due, handle)

    def _relay_due(self, room: Room) -> None:
        self._relay_timers.pop(room.id, None)
        if room.id in self.rooms:
            self.guard(room, room.poll, self.clock.now())

    # -- the 100 Hz tick -------------------------------------------------------------------------

    def start(self) -> None:
        tune_gc()
        self._ticker = asyncio.get_running_loop().create_task(self._tick_forever())

    async def _tick_forever(self) -> None:
        next_t = time.monotonic()
        while True:
            next_t += TICK_S
            delay = next_t - time.monotonic()
            if delay < -0.1:
                next_t = time.monotonic()  # a long stall: do not fire a burst of catch-up ticks
            await asyncio.sleep(max(0.0, delay))
            self.tick_lateness.append(time.monotonic() - next_t)
            self.ticks += 1
            now = self.clock.now()
            for room in list(self.rooms.values()):
                self.guard(room, room.tick, now)
            # After shutdown() the DB thread takes no work; the rooms' ticks must not die of it.
            with contextlib.suppress(RuntimeError):
                self.purge_if_due(time.time())

    def tick_stats(self) -> dict[str, Any]:
        """Lateness of the recent 100 Hz ticks against their deadlines (ms), for /api/status."""
        late = sorted(self.tick_lateness)
        if not late:
            return {"ticks": self.ticks, "window": 0, "p99_ms": None, "max_ms": None}
        p99 = late[min(len(late) - 1, int(0.99 * len(late)))]
        return {
            "ticks": self.ticks,
            "window": len(late),
            "p99_ms": round(p99 * 1e3, 3),
            "max_ms": round(late[-1] * 1e3, 3),
            "direct_frames": self.direct_frames,
            "direct_writes": self.direct_writes,
            "queued_frames": self.queued_frames,
        }

    async def shutdown(self) -> None:
        if self._ticker is not None:
            self._ticker.cancel()
        now = self.clock.now()
        for room in list(self.rooms.values()):
            if room.trial is not None:
                # Motors off first, then the trial is recorded as stopped by the shutdown.
                self.guard(room, room.stop, now, "server shutting down")
        err = b'{"type":"error","code":"server_shutdown","message":"the server is stopping"}'
        for c in list(self.conns.values()):
            self.close_conn(c, 1001, err)
        writers = [c.writer for c in self.conns.values() if c.writer is not None]
        if writers:
            await asyncio.wait(writers, timeout=2.0)
        await self.flush_records()
        self._db.shutdown(wait=True)
