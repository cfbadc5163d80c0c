"""Trials: started with their settings and seats, logged while they run, finished with metrics.

The 100 Hz log is written as binary blocks, one row of ``trial_log_blocks`` per batch
(server.records.log_block); records from before schema version 5 have theirs one row per packet
in ``trial_log``. Readers give both as one list of LogRows: the old rows first, then the blocks,
each in the order it was appended (a trial's log is in one table or the other, unless it was
running while its database was upgraded).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any

from server.records import log_block
from server.records import validation as v
from server.records.backend import Tx, marks
from server.records.core import StoreCore
from server.records.model import (
    FINISHED_STATUSES,
    TRIAL_CHANNELS,
    FrameRow,
    LogRow,
    RecordsError,
    TrialRecord,
)

LOG_COLUMNS = "slot, seq, t_s, game_t_s, rx_s, x_m, v_m_s, box_x_m, box_v_m_s, force_n, flags"
FRAME_COLUMNS = "game_t_s, target_x_m, box_x_m, caught, dropped"


class TrialRecords(StoreCore):
    def start_trial(
        self,
        room_id: str,
        number: int,
        condition: str,
        resistance_n: float,
        predictor: str,
        latency_profile: str,
        users: int,
        seconds: float,
        trajectory: str,
        trajectory_seed: int,
        started_s: float,
        patients: Sequence[str | None],
        phase: str = "training",
        channel: str = "gain",
        deadband: bool = False,
    ) -> TrialRecord:
        """Record a trial as 'running'. ``patients[slot]`` is a patient code or None.

        ``patients`` may be shorter than ``users`` (the remaining slots have no patient).
        ``channel`` and ``deadband`` are what the trial runs (server.config.RoomConfig's).
        """
        number_i = v.as_int(number, "trial number")
        users_i = v.as_int(users, "users")
        if users_i < 1:
            raise RecordsError(f"a trial needs at least one user, got users={users_i}")
        seed = v.as_int(trajectory_seed, "trajectory_seed")
        resistance = v.as_real(resistance_n, "resistance_n")
        seconds_f = v.as_real(seconds, "seconds")
        started = v.as_real(started_s, "started_s")
        texts = [
            v.as_text(value, what, v.MAX_ID_CHARS)
            for value, what in (
                (condition, "condition"),
                (predictor, "predictor"),
                (latency_profile, "latency_profile"),
                (trajectory, "trajectory"),
                (phase, "phase"),
                (channel, "channel"),
            )
        ]
        if texts[5] not in TRIAL_CHANNELS:
            raise RecordsError(
                f"a trial's channel is one of {', '.join(TRIAL_CHANNELS)}; got {channel!r}"
            )
        deadband_i = v.as_flag(deadband, "deadband")
        codes = list(patients)
        if len(codes) > users_i:
            raise RecordsError(f"{len(codes)} patients given for a trial with {users_i} users")
        seen: dict[str, int] = {}
        for slot, code in enumerate(codes):
            if code is None:
                continue
            if code in seen:
                raise RecordsError(
                    f"patient {code!r} is assigned to both slot {seen[code]} and slot {slot}"
                )
            seen[code] = slot
        codes += [None] * (users_i - len(codes))
        with self._tx(write=True) as c:
            p = c.placeholder
            row = c.execute(f"SELECT closed_s FROM rooms WHERE id = {p}", (room_id,)).fetchone()
            if row is None:
                raise RecordsError(f"unknown room {room_id!r}")
            if row[0] is not None:
                raise RecordsError(f"room {room_id!r} is closed; it cannot start a trial")
            patient_ids: dict[int, int] = {}
            for slot, code in enumerate(codes):
                if code is None:
                    continue
                found = c.execute(f"SELECT id FROM patients WHERE code = {p}", (code,)).fetchone()
                if found is None:
                    raise RecordsError(f"unknown patient code {code!r} (slot {slot})")
                patient_ids[slot] = int(found[0])
            trial_id = c.insert_returning_id(
                "INSERT INTO trials (room_id, number, condition, resistance_n, predictor,"
                " latency_profile, users, seconds, trajectory, trajectory_seed, started_s,"
                " ended_s, status, phase, channel, deadband)"
                f" VALUES ({marks(c, 11)}, NULL, 'running', {marks(c, 3)})",
                (
                    room_id,
                    number_i,
                    texts[0],
                    resistance,
                    texts[1],
                    texts[2],
                    users_i,
                    seconds_f,
                    texts[3],
                    seed,
                    started,
                    texts[4],
                    texts[5],
                    deadband_i,
                ),
            )
            c.executemany(
                f"INSERT INTO trial_patients (trial_id, slot, patient_id) VALUES ({marks(c, 3)})",
                [(trial_id, slot, pid) for slot, pid in patient_ids.items()],
            )
            record = self._trial(c, trial_id)
        assert record is not None  # inserted in the same transaction
        return record

    def append_log(self, trial_id: int, rows: Sequence[LogRow]) -> None:
        """Append received terminal packets to a trial's log, as one block in one transaction.

        Each row is checked for its types first (ints, finite floats; numpy scalars are taken),
        then the block as :meth:`append_log_block` checks it.
        """
        if not rows:
            return
        values = [v.row_values(row, LogRow, v.LOG_INT_FIELDS, i) for i, row in enumerate(rows)]
        self.append_log_block(trial_id, log_block.encode(values))

    def append_log_block(self, trial_id: int, block: bytes) -> None:
        """Append one block of received packets (server.records.log_block's format) as it is:
        the server's path, with no Python work per row. The block is checked as a whole
        (log_block.validate: finite values, integral ints, slots of this trial) and nothing of
        it is written if any row is refused. An empty block is fine and writes nothing."""
        if not block:
            return
        with self._tx(write=True) as c:
            self._insert_block(c, trial_id, block)

    def append_frames(self, trial_id: int, rows: Sequence[FrameRow]) -> None:
        """Append referee ticks to a trial, all in one transaction."""
        if not rows:
            return
        values = self._frame_values(rows)
        with self._tx(write=True) as c:
            self._trial_users(c, trial_id)
            self._insert_frames(c, trial_id, values)

    def append_flush(
        self, trial_id: int, block: bytes, frames: Sequence[FrameRow], flushed_s: float
    ) -> bool:
        """One flush of a running trial in one transaction: its log block and frames
        (append_log_block, append_frames) and its time (mark_flushed). Together, so that a
        server killed in the middle leaves either all of it or none: a trial it leaves running
        is aborted at its last flush (abort_unfinished), and that must be where its records
        end. Nothing is written if the block or a frame is refused (RecordsError), nor if the
        trial is no longer running (False): in a cluster, another node aborted it, having taken
        this one for dead, and its records end where that abort put them."""
        at = v.as_real(flushed_s, "flushed_s")
        values = self._frame_values(frames)
        with self._tx(write=True) as c:
            # The time first: the update locks the trial's row until this commits, so an abort
            # by another node waits for this flush and ends the trial at it, or came first and
            # this flush writes nothing — never rows past where the abort ended the trial.
            if not self._mark_flushed(c, trial_id, at):
                self._trial_users(c, trial_id)  # RecordsError if there is no such trial
                return False
            if block:
                self._insert_block(c, trial_id, block)
            if values:
                self._insert_frames(c, trial_id, values)
        return True

    def _insert_block(self, c: Tx, trial_id: int, block: bytes) -> None:
        users = self._trial_users(c, trial_id)
        n_rows = log_block.validate(block, users, trial_id)
        c.execute(
            f"INSERT INTO trial_log_blocks (trial_id, n_rows, data) VALUES ({marks(c, 3)})",
            (trial_id, n_rows, block),
        )

    @staticmethod
    def _frame_values(rows: Sequence[FrameRow]) -> list[tuple[Any, ...]]:
        return [v.row_values(row, FrameRow, v.FRAME_INT_FIELDS, i) for i, row in enumerate(rows)]

    @staticmethod
    def _insert_frames(c: Tx, trial_id: int, values: list[tuple[Any, ...]]) -> None:
        c.executemany(
            f"INSERT INTO trial_frames (trial_id, {FRAME_COLUMNS}) VALUES ({marks(c, 6)})",
            [(trial_id, *row) for row in values],
        )

    def finish_trial(
        self,
        trial_id: int,
        ended_s: float,
        status: str,
        room_metrics: Mapping[str, float | int | None],
        user_metrics: Sequence[Mapping[str, float | int | None]],
    ) -> TrialRecord:
        """End a running trial with its results; ``user_metrics[slot]`` are that slot's metrics.

        Metric values read back as float (or None); a NaN is stored as None (not available).
        A trial is finished once: results are records, not to be overwritten.
        """
        if status not in FINISHED_STATUSES:
            raise RecordsError(
                f"a trial finishes as one of {', '.join(FINISHED_STATUSES)}; got {status!r}"
            )
        ended = v.as_real(ended_s, "ended_s")
        metric_rows = v.metric_rows(trial_id, -1, room_metrics, "room metric")
        for slot, metrics in enumerate(user_metrics):
            metric_rows += v.metric_rows(trial_id, slot, metrics, f"slot {slot} metric")
        with self._tx(write=True) as c:
            p = c.placeholder
            row = c.execute(
                f"SELECT users, status FROM trials WHERE id = {p}", (trial_id,)
            ).fetchone()
            if row is None:
                raise RecordsError(f"unknown trial {trial_id}")
            users, current = int(row[0]), str(row[1])
            if current != "running":
                raise RecordsError(f"trial {trial_id} is already finished ({current})")
            if len(user_metrics) > users:
                raise RecordsError(
                    f"{len(user_metrics)} users' metrics given for trial {trial_id} "
                    f"with {users} users"
                )
            c.execute(
                f"UPDATE trials SET ended_s = {p}, status = {p} WHERE id = {p}",
                (ended, status, trial_id),
            )
            c.executemany(
                f"INSERT INTO metrics (trial_id, slot, name, value) VALUES ({marks(c, 4)})",
                metric_rows,
            )
            record = self._trial(c, trial_id)
        assert record is not None
        return record

    def mark_flushed(self, trial_id: int, flushed_s: float) -> None:
        """The trial's log and frames up to ``flushed_s`` are recorded (schema v6): if the
        server dies before the trial ends, it is aborted at this time."""
        at = v.as_real(flushed_s, "flushed_s")
        with self._tx(write=True) as c:
            self._mark_flushed(c, trial_id, at)

    @staticmethod
    def _mark_flushed(c: Tx, trial_id: int, at: float) -> bool:
        """Whether the trial was running (and now has ``at`` as its last flush)."""
        p = c.placeholder
        cur = c.execute(
            f"UPDATE trials SET flushed_s = {p} WHERE id = {p} AND status = 'running'",
            (at, trial_id),
        )
        return cur.rowcount == 1

    def abort_unfinished(self, ended_s: float, room_id: str | None = None) -> list[int]:
        """Mark every trial still 'running' (of every room, or of ``room_id``) as 'aborted':
        after a crash at start-up, or when a cluster node adopts a dead node's room.

        Each ends at its last flush (mark_flushed), the end of what its records hold; a trial
        never flushed (or recorded before schema v6) at ``ended_s``. Their logs stay as
        written. Returns the ids of the trials marked.
        """
        ended = v.as_real(ended_s, "ended_s")
        with self._tx(write=True) as c:
            p = c.placeholder
            where = "status = 'running'" + (f" AND room_id = {p}" if room_id is not None else "")
            params: list[object] = [] if room_id is None else [room_id]
            ids = [
                int(r[0])
                for r in c.execute(f"SELECT id FROM trials WHERE {where} ORDER BY id", params)
            ]
            c.execute(
                f"UPDATE trials SET status = 'aborted', ended_s = COALESCE(flushed_s, {p})"
                f" WHERE {where}",
                [ended, *params],
            )
        return ids

    def trial(self, trial_id: int) -> TrialRecord | None:
        with self._tx() as c:
            return self._trial(c, trial_id)

    def list_trials(
        self, room_id: str | None = None, patient: str | None = None
    ) -> list[TrialRecord]:
        """Trials, oldest first; optionally only a room's, or only those a patient sat in."""
        with self._tx() as c:
            p = c.placeholder
            where: list[str] = []
            params: list[object] = []
            if room_id is not None:
                where.append(f"room_id = {p}")
                params.append(room_id)
            if patient is not None:
                where.append(
                    "id IN (SELECT tp.trial_id FROM trial_patients tp"
                    f" JOIN patients p ON p.id = tp.patient_id WHERE p.code = {p})"
                )
                params.append(patient)
            clause = f" WHERE {' AND '.join(where)}" if where else ""
            return self._trials(c, clause, params)

    def trial_metrics(self, trial_id: int) -> dict[str, Any]:
        """``{"room": {name: value}, "users": [{"slot": 0, "patient": code | None, ...}, ...]}``.

        ``users`` has one entry per slot, with whatever metrics that slot has (none while the
        trial runs).
        """
        with self._tx() as c:
            record = self._require_trial(c, trial_id)
            rows = c.execute(
                "SELECT slot, name, value FROM metrics"
                f" WHERE trial_id = {c.placeholder} ORDER BY slot, name",
                (trial_id,),
            ).fetchall()
        room: dict[str, float | None] = {}
        users: list[dict[str, Any]] = [
            {"slot": slot, "patient": code} for slot, code in enumerate(record.patients)
        ]
        for slot, name, value in rows:
            if slot < 0:
                room[name] = value
            elif slot < len(users):
                users[slot][name] = value
        return {"room": room, "users": users}

    def trial_log(self, trial_id: int) -> list[LogRow]:
        """A trial's log rows in the order they were appended."""
        with self._tx() as c:
            self._require_trial(c, trial_id)
            return log_rows(c, trial_id)

    def trial_frames(self, trial_id: int) -> list[FrameRow]:
        """A trial's referee ticks in the order they were appended."""
        with self._tx() as c:
            self._require_trial(c, trial_id)
            rows = c.execute(
                f"SELECT {FRAME_COLUMNS} FROM trial_frames"
                f" WHERE trial_id = {c.placeholder} ORDER BY id",
                (trial_id,),
            ).fetchall()
        return [FrameRow(*row) for row in rows]


def log_rows(c: Tx, trial_id: int) -> list[LogRow]:
    """A trial's log in ``c``: its rows in trial_log (before version 5), then its blocks."""
    p = c.placeholder
    rows = [
        LogRow(*row)
        for row in c.execute(
            f"SELECT {LOG_COLUMNS} FROM trial_log WHERE trial_id = {p} ORDER BY id", (trial_id,)
        ).fetchall()
    ]
    for (data,) in c.execute(
        f"SELECT data FROM trial_log_blocks WHERE trial_id = {p} ORDER BY id", (trial_id,)
    ).fetchall():
        rows += log_block.decode(data)
    return rows
