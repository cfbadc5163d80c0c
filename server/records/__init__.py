"""The server's records: therapists, pseudonymous patients, rooms, tokens, trials, metrics, logs.

SQLite by default (one file in WAL mode, server.records.sqlite), PostgreSQL for a cluster's
shared records (server.cluster.pg_records). Both run the same code: the package is split by job,

- ``model``: the record types and statuses; ``validation``: checks on what callers hand in;
  ``log_block``: the trial log's binary block (schema v5), its format, encoding and checks;
- ``schema``: the one definition of tables, columns and indices; ``migrations``: the one
  migration history, derived from the schema, and the loop that applies it at open;
- ``backend``: the protocol a database implements (connection and transactions, placeholder
  style, type mapping, insert returning id, upsert); ``sqlite``: SQLite's implementation;
- ``core`` (open, transactions, shared readers), ``people``, ``rooms``, ``progress`` (where live
  rooms stand, to reopen them), ``trials``, ``export`` (CSV), ``questionnaires``, ``physio`` (the
  physiological recordings, schema v10): the stores by
  job, which ``store.Store`` puts together.

Why a small protocol and not SQLAlchemy Core with Alembic: the records' SQL is some fifty
statements in the dialect both databases already share, and what differs between them is five
things (listed in server.records.backend), which the protocol states in one short module with no
new dependency. The hot path is the records thread appending the 100 Hz log (bench/README.md: it
competes with the event loop for the GIL at 90+ terminals); here it is one ``INSERT`` of one
binary block per batch on the driver (``log_block``), where SQLAlchemy's statement compilation
and result machinery would add to every batch — and its cost there was not measured, so the
records do not take that risk. Alembic's migration scripts would also be a second description of
the schema beside the tables; here the history is derived from the one schema.

Patients are pseudonymous codes; no field anywhere holds a name (docs/design.md §7).
"""

from __future__ import annotations

from server.records.backend import Backend, Cursor, Tx
from server.records.export import (
    PATIENT_CSV_KNOWN_METRICS,
    PATIENT_CSV_TRIAL_COLUMNS,
    PHYSIO_CSV_COLUMNS,
    PHYSIO_RESULT_COLUMNS,
    TRIAL_CSV_COLUMNS,
)
from server.records.migrations import MIGRATIONS, SCHEMA_VERSION, Migration
from server.records.model import (
    FINISHED_STATUSES,
    MOVEMENT_METRICS,
    QUESTIONNAIRE_ITEMS,
    TRIAL_CHANNELS,
    TRIAL_STATUSES,
    AuditEntry,
    FrameRow,
    LogRow,
    OpenRoomRecord,
    Patient,
    RecordsError,
    RoomRecord,
    Therapist,
    TokenRecord,
    TrialDevice,
    TrialRecord,
)
from server.records.physio import PhysioRecording
from server.records.store import Store

__all__ = [
    "FINISHED_STATUSES",
    "MIGRATIONS",
    "MOVEMENT_METRICS",
    "PATIENT_CSV_KNOWN_METRICS",
    "PATIENT_CSV_TRIAL_COLUMNS",
    "PHYSIO_CSV_COLUMNS",
    "PHYSIO_RESULT_COLUMNS",
    "QUESTIONNAIRE_ITEMS",
    "SCHEMA_VERSION",
    "TRIAL_CHANNELS",
    "TRIAL_CSV_COLUMNS",
    "TRIAL_STATUSES",
    "AuditEntry",
    "Backend",
    "Cursor",
    "FrameRow",
    "LogRow",
    "Migration",
    "OpenRoomRecord",
    "Patient",
    "PhysioRecording",
    "RecordsError",
    "RoomRecord",
    "Store",
    "Therapist",
    "TokenRecord",
    "TrialDevice",
    "TrialRecord",
    "Tx",
]
