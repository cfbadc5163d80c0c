"""The records writer: the server's one DB thread.

Every touch of the records goes through this one thread, in order: the rooms' typed record
operations (``server.record_ops``, so a trial's rows always follow its start), the rooms and
tokens the hub creates and closes, the API's queries (:meth:`RecordsWriter.call`) and the purge of
expired sessions. The event loop never waits for the disk unless it asks for an answer, and a
records failure is logged without killing the thread for everyone else.
"""

from __future__ import annotations

import asyncio
import logging
import time
from collections.abc import Callable, Mapping
from concurrent.futures import Future, ThreadPoolExecutor
from typing import Any, TypeVar, assert_never

from server.record_ops import (
    DeviceReported,
    FramesAppended,
    LogAppended,
    ProgressSaved,
    RecordOp,
    TrialEnded,
    TrialFlushed,
    TrialStarted,
)
from server.records import Store, TokenRecord

log = logging.getLogger("haptinet.server")
T = TypeVar("T")

#: Expired therapist sessions and join tokens are deleted from the records this often (wall
#: clock). Logins refuse an expired session anyway; this only keeps the tables from growing.
PURGE_PERIOD_S = 60.0


class RecordsWriter:
    """The DB thread over ``store``; ``wall`` turns a server time into a Unix time."""

    def __init__(self, store: Store, wall: Callable[[float], float]) -> None:
        self.store = store
        self._wall = wall
        self._db = ThreadPoolExecutor(max_workers=1, thread_name_prefix="haptinet-db")
        #: (room id, trial number) → records trial id; touched only by the DB thread.
        self._trial_ids: dict[tuple[str, int], int] = {}
        #: Wall-clock time of the next purge of expired sessions (0: at the first tick).
        self._next_purge_s = 0.0
        #: Jobs handed to the DB thread and jobs it finished, each counted by one thread only
        #: (the event loop, the DB thread): their difference is the queue's depth (``/metrics``).
        self.submitted = 0
        self.done = 0

    @property
    def queue_depth(self) -> int:
        """Jobs handed to the DB thread and not finished yet."""
        return self.submitted - self.done

    def _submit(self, fn: Callable[..., T], *args: Any) -> Future[T]:
        self.submitted += 1
        return self._db.submit(self._counted, fn, *args)

    def _counted(self, fn: Callable[..., T], *args: Any) -> T:
        try:
            return fn(*args)
        finally:
            self.done += 1

    async def call(self, fn: Callable[..., T], *args: Any) -> T:
        """``fn(*args)`` on the DB thread, after everything handed to it before; its result."""
        return await asyncio.wrap_future(self._submit(fn, *args))

    # -- writes, in order, nobody waiting --------------------------------------------------------

    def write(self, ops: list[RecordOp]) -> None:
        """Apply a room's record operations (in this order, after everything before)."""
        if ops:
            self._submit(self._apply_records, ops)

    def add_room(
        self,
        room_id: str,
        name: str,
        config: dict[str, Any],
        therapist_id: int | None,
        tokens: Mapping[str, TokenRecord],
    ) -> None:
        """Record a new room and its join tokens (token hash → record)."""
        items = list(tokens.items())

        def persist() -> None:
            self.store.add_room(room_id, name, config, therapist_id, time.time())
            for h, rec in items:
                self.store.add_token(h, rec.room_id, rec.role, rec.slot, rec.expires_s)

        self._submit(persist)

    def close_room(self, room_id: str) -> None:
        """Record a room as closed now (its join tokens are revoked with it)."""
        self._submit(lambda: self.store.close_room(room_id, time.time()))

    def _apply_records(self, ops: list[RecordOp]) -> None:
        # A flush (server.trial_run.flush_ops: the log block, the frames, then TrialFlushed) is
        # held back until its TrialFlushed and written in one transaction with it, so that a
        # kill between them cannot leave rows past the trial's last recorded flush.
        held: dict[tuple[str, int], list[LogAppended | FramesAppended]] = {}
        for op in ops:
            key = (op.room_id, op.number)
            if isinstance(op, LogAppended | FramesAppended):
                held.setdefault(key, []).append(op)
                continue
            parts = held.pop(key, [])
            if isinstance(op, TrialFlushed) and self._safely(op, self._apply_flush, op, parts):
                continue
            for part in parts:  # not a flush's, or the flush was refused: one by one, as ever
                self._safely(part, self._apply_record, part)
            self._safely(op, self._apply_record, op)
        for parts in held.values():
            for part in parts:
                self._safely(part, self._apply_record, part)

    def _safely(self, op: RecordOp, apply: Callable[..., None], *args: Any) -> bool:
        """``apply(*args)``; False, and logged, if it failed."""
        try:
            apply(*args)
        except Exception:  # a records failure must not kill the DB thread for everyone
            log.exception(
                "records: %s for room %s trial %s failed",
                type(op).__name__,
                op.room_id,
                op.number,
            )
            return False
        return True

    def _apply_flush(self, op: TrialFlushed, parts: list[LogAppended | FramesAppended]) -> None:
        blocks = [p.block for p in parts if isinstance(p, LogAppended)]
        frames = [row for p in parts if isinstance(p, FramesAppended) for row in p.rows]
        trial_id = self._trial_ids[(op.room_id, op.number)]
        if not self.store.append_flush(
            trial_id, b"".join(blocks), frames, self._wall(op.flushed_s)
        ):
            # Not refused: dropped on purpose (Store.append_flush). Not retried piece by piece.
            log.warning(
                "records: room %s trial %s is no longer running in the records (another node "
                "took the room over): its flush was dropped",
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
                    self._wall(op.started_s),
                    op.patients,
                    op.phase,
                    op.channel,
                    op.deadband,
                )
                self._trial_ids[key] = rec.id
            case LogAppended():
                # The room's block as it is: checked as a whole, no Python work per row.
                self.store.append_log_block(self._trial_ids[key], op.block)
            case DeviceReported():
                self.store.set_trial_device(self._trial_ids[key], op.device)
            case FramesAppended():
                self.store.append_frames(self._trial_ids[key], op.rows)
            case TrialEnded():
                self.store.finish_trial(
                    self._trial_ids[key],
                    self._wall(op.ended_s),
                    op.status,
                    op.room_metrics,
                    op.user_metrics,
                )
            case TrialFlushed():
                self.store.mark_flushed(self._trial_ids[key], self._wall(op.flushed_s))
            case ProgressSaved():
                self.store.save_progress(op.room_id, op.number, dict(op.plan), time.time())
            case _:
                assert_never(op)

    # -- housekeeping ----------------------------------------------------------------------------

    def purge_if_due(self, wall_s: float) -> bool:
        """Hand a purge of expired sessions and join tokens to the DB thread if the last one is
        :data:`PURGE_PERIOD_S` old (the ticker calls this with ``time.time()``). True if it did."""
        if wall_s < self._next_purge_s:
            return False
        self._next_purge_s = wall_s + PURGE_PERIOD_S
        self._submit(self._purge, wall_s)
        return True

    def _purge(self, wall_s: float) -> None:
        try:
            n = self.store.purge_expired(wall_s)
        except Exception:  # the records may be away for a moment: the next period tries again
            log.exception("records: purging expired sessions and join tokens failed")
            return
        if n:
            log.info("records: purged %d expired sessions and join tokens", n)

    async def flush(self) -> None:
        """Wait until every record handed to the DB thread so far is written."""
        await self.call(lambda: None)

    def shutdown(self) -> None:
        """Wait for what is queued, then end the thread (it takes no more work)."""
        self._db.shutdown(wait=True)
