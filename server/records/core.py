"""StoreCore: a records store's life (open and migrate, transactions, close) and shared readers.

The stores by job (people, rooms, trials, export, questionnaires) are mixins on this class and
server.records.Store puts them together. Every method runs its SQL in one ``self._tx()``, a
transaction of the store's backend; statements are composed with that transaction's placeholder
(``p = c.placeholder``), so the same method runs on SQLite and on PostgreSQL.
"""

from __future__ import annotations

import json
from collections.abc import Iterable, Mapping, Sequence
from contextlib import AbstractContextManager
from pathlib import Path
from types import TracebackType
from typing import Any, Self

from server.records import migrations
from server.records.backend import Backend, Tx
from server.records.model import Patient, RecordsError, RoomRecord, TrialRecord
from server.records.sqlite import SqliteBackend

TRIAL_COLUMNS = (
    "id, room_id, number, condition, resistance_n, predictor, latency_profile, users, seconds, "
    "trajectory, trajectory_seed, started_s, ended_s, status, phase, channel, deadband"
)
PATIENT_COLUMNS = "id, code, therapist_id, notes, created_s"
ROOM_COLUMNS = "id, name, config, therapist_id, created_s, closed_s"


class StoreCore:
    """The records in one database, schema upgraded on open.

    ``where`` is a SQLite file path (or ``":memory:"``), or a Backend (PgStore passes its
    PostgreSQL one).
    """

    def __init__(self, where: str | Path | Backend) -> None:
        backend = SqliteBackend(where) if isinstance(where, str | Path) else where
        self._backend: Backend = backend
        with backend.opening():
            migrations.migrate(backend)

    @property
    def path(self) -> str:
        """Where the records are, for messages."""
        return self._backend.where

    def close(self) -> None:
        """Close the database; further calls raise RecordsError. Safe to call twice."""
        self._backend.close()

    def __enter__(self) -> Self:
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        self.close()

    def _tx(self, *, write: bool = False) -> AbstractContextManager[Tx]:
        """One transaction: committed if the block returns, rolled back if it raises."""
        return self._backend.transaction(write=write)

    @property
    def schema_version(self) -> int:
        """The schema version of the open database."""
        with self._tx() as c:
            row = c.execute("SELECT version FROM schema_version WHERE id = 1").fetchone()
        return int(row[0])

    # --- readers more than one job needs --------------------------------------------------------

    @staticmethod
    def _patient(c: Tx, code: str) -> Patient | None:
        row = c.execute(
            f"SELECT {PATIENT_COLUMNS} FROM patients WHERE code = {c.placeholder}", (code,)
        ).fetchone()
        return None if row is None else Patient(*row)

    @staticmethod
    def _check_therapist(c: Tx, therapist_id: int | None) -> None:
        if therapist_id is None:
            return
        p = c.placeholder
        if not c.execute(f"SELECT 1 FROM therapists WHERE id = {p}", (therapist_id,)).fetchone():
            raise RecordsError(f"unknown therapist id {therapist_id}")

    @staticmethod
    def _trial_users(c: Tx, trial_id: int) -> int:
        p = c.placeholder
        row = c.execute(f"SELECT users FROM trials WHERE id = {p}", (trial_id,)).fetchone()
        if row is None:
            raise RecordsError(f"unknown trial {trial_id}")
        return int(row[0])

    def _require_trial(self, c: Tx, trial_id: int) -> TrialRecord:
        record = self._trial(c, trial_id)
        if record is None:
            raise RecordsError(f"unknown trial {trial_id}")
        return record

    def _trial(self, c: Tx, trial_id: int) -> TrialRecord | None:
        found = self._trials(c, f" WHERE id = {c.placeholder}", [trial_id])
        return found[0] if found else None

    @staticmethod
    def _trials(c: Tx, clause: str, params: Sequence[object]) -> list[TrialRecord]:
        rows = c.execute(
            f"SELECT {TRIAL_COLUMNS} FROM trials{clause} ORDER BY started_s, id", params
        ).fetchall()
        seats: dict[int, dict[int, str]] = {}
        for trial_id, slot, code in c.execute(
            "SELECT tp.trial_id, tp.slot, p.code FROM trial_patients tp"
            " JOIN patients p ON p.id = tp.patient_id"
            f" WHERE tp.trial_id IN (SELECT id FROM trials{clause})",
            params,
        ):
            seats.setdefault(trial_id, {})[slot] = code
        return [trial_record(row, seats.get(row[0], {})) for row in rows]


def room_record(row: Iterable[Any]) -> RoomRecord:
    """A RoomRecord from a ``SELECT {ROOM_COLUMNS}`` row."""
    room_id, name, config_json, therapist_id, created_s, closed_s = row
    return RoomRecord(room_id, name, json.loads(config_json), therapist_id, created_s, closed_s)


def trial_record(row: Sequence[Any], seats: Mapping[int, str]) -> TrialRecord:
    """A TrialRecord from a ``SELECT {TRIAL_COLUMNS}`` row and its slot → patient code map."""
    (
        trial_id,
        room_id,
        number,
        condition,
        resistance_n,
        predictor,
        latency_profile,
        users,
        seconds,
        trajectory,
        trajectory_seed,
        started_s,
        ended_s,
        status,
        phase,
        channel,
        deadband,
    ) = row
    return TrialRecord(
        phase=phase,
        channel=channel,
        deadband=bool(deadband),
        id=trial_id,
        room_id=room_id,
        number=number,
        condition=condition,
        resistance_n=resistance_n,
        predictor=predictor,
        latency_profile=latency_profile,
        users=users,
        seconds=seconds,
        trajectory=trajectory,
        trajectory_seed=trajectory_seed,
        started_s=started_s,
        ended_s=ended_s,
        status=status,
        patients=tuple(seats.get(slot) for slot in range(users)),
    )
