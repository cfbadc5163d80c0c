"""The server's records: therapists, pseudonymous patients, rooms, tokens, trials, metrics, logs.

One SQLite file in WAL mode (docs/design.md §8). The 100 Hz trial log is appended while the trial
runs, about once a second, each batch in its own transaction: a crash loses at most the batch in
flight, and readers (CSV export, the dashboard) never block the writer.

Threading: the aiohttp server owns one Store and calls it from a single worker thread, never from
the event loop (SQLite calls block). The connection is opened with ``check_same_thread=False`` for
that reason, and a lock serialises calls anyway so a stray call from another thread cannot
interleave with a transaction.

Errors: RecordsError carries a human message for anything the caller got wrong (a taken username,
an unknown patient code, a malformed value). Faults of the database itself (disk full, I/O errors)
propagate as ``sqlite3.Error`` so they are not mistaken for bad input.

Schema changes: append ``(version, script)`` to MIGRATIONS and bump SCHEMA_VERSION. Opening a store
applies every missing version in order, each in its own transaction with foreign keys checked at the
end, so an old file is upgraded in place; a file newer than the code is refused, not guessed at.

Patients are pseudonymous codes; no field anywhere holds a name (docs/design.md §7).
"""

from __future__ import annotations

import csv
import io
import json
import math
import numbers
import re
import sqlite3
import threading
from collections.abc import Iterable, Iterator, Mapping, Sequence
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path
from types import TracebackType
from typing import Any, NamedTuple

SCHEMA_VERSION: int = 2

_SCHEMA_V1 = """
CREATE TABLE therapists (
    id            INTEGER PRIMARY KEY,
    username      TEXT NOT NULL UNIQUE,
    password_hash TEXT NOT NULL,
    created_s     REAL NOT NULL
);

-- Login sessions; only the SHA-256 of the session token is stored.
CREATE TABLE sessions (
    token_hash   TEXT PRIMARY KEY,
    therapist_id INTEGER NOT NULL REFERENCES therapists(id) ON DELETE CASCADE,
    expires_s    REAL NOT NULL
);
CREATE INDEX sessions_therapist ON sessions(therapist_id);

-- Pseudonymous codes only: never a name.
CREATE TABLE patients (
    id           INTEGER PRIMARY KEY,
    code         TEXT NOT NULL UNIQUE,
    therapist_id INTEGER REFERENCES therapists(id) ON DELETE SET NULL,
    notes        TEXT NOT NULL DEFAULT '',
    created_s    REAL NOT NULL
);

CREATE TABLE rooms (
    id           TEXT PRIMARY KEY,
    name         TEXT NOT NULL,
    config       TEXT NOT NULL,  -- JSON object
    therapist_id INTEGER REFERENCES therapists(id) ON DELETE SET NULL,
    created_s    REAL NOT NULL,
    closed_s     REAL
);

-- Per-room join tokens (terminals, patient pages, viewers); only the SHA-256 is stored.
CREATE TABLE tokens (
    token_hash TEXT PRIMARY KEY,
    room_id    TEXT NOT NULL REFERENCES rooms(id) ON DELETE CASCADE,
    role       TEXT NOT NULL,
    slot       INTEGER NOT NULL,
    expires_s  REAL NOT NULL
);
CREATE INDEX tokens_room ON tokens(room_id);

CREATE TABLE trials (
    id              INTEGER PRIMARY KEY,
    room_id         TEXT NOT NULL REFERENCES rooms(id),
    number          INTEGER NOT NULL,
    condition       TEXT NOT NULL,
    resistance_n    REAL NOT NULL,
    predictor       TEXT NOT NULL,
    latency_profile TEXT NOT NULL,
    users           INTEGER NOT NULL,
    seconds         REAL NOT NULL,
    trajectory      TEXT NOT NULL,
    trajectory_seed INTEGER NOT NULL,
    started_s       REAL NOT NULL,
    ended_s         REAL,
    status          TEXT NOT NULL  -- checked in Python, so a new status needs no table rebuild
);
CREATE INDEX trials_room ON trials(room_id);

-- Who sat in which slot; slots without a patient have no row.
CREATE TABLE trial_patients (
    trial_id   INTEGER NOT NULL REFERENCES trials(id) ON DELETE CASCADE,
    slot       INTEGER NOT NULL,
    patient_id INTEGER NOT NULL REFERENCES patients(id),
    PRIMARY KEY (trial_id, slot),
    UNIQUE (trial_id, patient_id)
);
CREATE INDEX trial_patients_patient ON trial_patients(patient_id);

-- One row per metric, so a new metric name needs no migration. slot = -1 is the room.
-- The primary key's index starts with trial_id, so it serves lookups by trial.
CREATE TABLE metrics (
    trial_id INTEGER NOT NULL REFERENCES trials(id) ON DELETE CASCADE,
    slot     INTEGER NOT NULL,
    name     TEXT NOT NULL,
    value    REAL,
    PRIMARY KEY (trial_id, slot, name)
);

-- The 100 Hz terminal state packets as received. An explicit INTEGER PRIMARY KEY keeps the
-- insertion order stable (VACUUM may renumber an implicit rowid).
CREATE TABLE trial_log (
    id        INTEGER PRIMARY KEY,
    trial_id  INTEGER NOT NULL REFERENCES trials(id) ON DELETE CASCADE,
    slot      INTEGER NOT NULL,
    seq       INTEGER NOT NULL,
    t_s       REAL NOT NULL,
    game_t_s  REAL NOT NULL,
    rx_s      REAL NOT NULL,
    x_m       REAL NOT NULL,
    v_m_s     REAL NOT NULL,
    box_x_m   REAL NOT NULL,
    box_v_m_s REAL NOT NULL,
    force_n   REAL NOT NULL,
    flags     INTEGER NOT NULL
);
CREATE INDEX trial_log_trial ON trial_log(trial_id);

-- The referee's 100 Hz ticks.
CREATE TABLE trial_frames (
    id         INTEGER PRIMARY KEY,
    trial_id   INTEGER NOT NULL REFERENCES trials(id) ON DELETE CASCADE,
    game_t_s   REAL NOT NULL,
    target_x_m REAL NOT NULL,
    box_x_m    REAL NOT NULL,
    caught     INTEGER NOT NULL,
    dropped    INTEGER NOT NULL
);
CREATE INDEX trial_frames_trial ON trial_frames(trial_id);
"""

# (version, SQL script), applied in order. Version n upgrades a version n-1 file; never edit a
# released entry, append a new one.
# Version 2 (the browser clients): the session plan's phase of each trial, and the paper's
# post-phase questionnaire (1–5 each; the two cooperation items are not asked after a solo phase).
_SCHEMA_V2 = """
ALTER TABLE trials ADD COLUMN phase TEXT NOT NULL DEFAULT 'training';
CREATE TABLE questionnaires (
    id INTEGER PRIMARY KEY,
    room_id TEXT NOT NULL REFERENCES rooms(id),
    trial_id INTEGER REFERENCES trials(id),
    phase TEXT NOT NULL,
    slot INTEGER NOT NULL,
    patient_id INTEGER REFERENCES patients(id),
    engagement INTEGER NOT NULL CHECK (engagement BETWEEN 1 AND 5),
    haptic_realism INTEGER NOT NULL CHECK (haptic_realism BETWEEN 1 AND 5),
    cooperation_difficulty INTEGER CHECK (cooperation_difficulty BETWEEN 1 AND 5),
    cooperation_realism INTEGER CHECK (cooperation_realism BETWEEN 1 AND 5),
    created_s REAL NOT NULL
);
CREATE INDEX questionnaires_trial ON questionnaires(trial_id);
CREATE INDEX questionnaires_room ON questionnaires(room_id);
"""

MIGRATIONS: list[tuple[int, str]] = [(1, _SCHEMA_V1), (2, _SCHEMA_V2)]
#: The questionnaire items, in the paper's order (Methods, "Questionnaire").
QUESTIONNAIRE_ITEMS: tuple[str, ...] = (
    "engagement",
    "haptic_realism",
    "cooperation_difficulty",
    "cooperation_realism",
)

TRIAL_STATUSES: tuple[str, ...] = ("running", "complete", "stopped", "paused", "aborted")
FINISHED_STATUSES: tuple[str, ...] = tuple(s for s in TRIAL_STATUSES if s != "running")

_USERNAME_RE = re.compile(r"[A-Za-z0-9_.-]{1,64}")
_USERNAME_RULE = "1–64 characters, each a letter, digit, '_', '.' or '-'"
_PATIENT_CODE_RE = re.compile(r"[A-Za-z0-9][A-Za-z0-9_-]{1,31}")
_PATIENT_CODE_RULE = (
    "a pseudonymous code (never a name) of 2–32 characters: letters, digits, '_' or '-', "
    "starting with a letter or digit"
)
# Refusing anything but a SHA-256 hex digest stops a raw token from being stored by mistake.
_TOKEN_HASH_RE = re.compile(r"[0-9a-f]{64}")
_MAX_ID_CHARS = 128
_MAX_TEXT_CHARS = 4000
_MAX_METRIC_NAME_CHARS = 64
# Keys trial_metrics() puts in each user dict itself.
_RESERVED_USER_METRICS = frozenset({"slot", "patient"})

TRIAL_CSV_COLUMNS: tuple[str, ...] = (
    "trial_id",
    "slot",
    "patient",
    "seq",
    "t_s",
    "game_t_s",
    "rx_s",
    "x_m",
    "v_m_s",
    "box_x_m",
    "box_v_m_s",
    "force_n",
    "flags",
)
PATIENT_CSV_TRIAL_COLUMNS: tuple[str, ...] = (
    "trial_id",
    "room_id",
    "number",
    "started_s",
    "condition",
    "resistance_n",
    "predictor",
    "latency_profile",
    "users",
    "seconds",
    "status",
    "slot",
    "phase",
)
# Always present, in this order, so analysis scripts can rely on them; other metrics follow sorted.
PATIENT_CSV_KNOWN_METRICS: tuple[str, ...] = (
    "room_score",
    "room_caught",
    "room_dropped",
    "room_tracking_mae_cm",
    "room_resultant_force_n",
    "user_applied_force_n",
    "user_normalised_effort",
)


class RecordsError(Exception):
    """Something the caller asked for cannot be recorded or found; the message says why."""


@dataclass(frozen=True)
class Therapist:
    id: int
    username: str
    password_hash: str
    created_s: float


@dataclass(frozen=True)
class Patient:
    id: int
    code: str
    therapist_id: int | None
    notes: str
    created_s: float


@dataclass(frozen=True)
class RoomRecord:
    id: str
    name: str
    config: dict[str, Any]
    therapist_id: int | None
    created_s: float
    closed_s: float | None


@dataclass(frozen=True)
class TokenRecord:
    room_id: str
    role: str
    slot: int
    expires_s: float


@dataclass(frozen=True)
class TrialRecord:
    id: int
    room_id: str
    number: int
    condition: str
    resistance_n: float
    predictor: str
    latency_profile: str
    users: int
    seconds: float
    trajectory: str
    trajectory_seed: int
    started_s: float
    ended_s: float | None
    status: str  # one of TRIAL_STATUSES
    patients: tuple[str | None, ...]  # patient code per slot (None = no patient assigned)
    phase: str = "training"  # the session plan's phase (schema v2)


class LogRow(NamedTuple):
    """One 100 Hz terminal state packet as the server received it."""

    slot: int
    seq: int
    t_s: float
    game_t_s: float
    rx_s: float
    x_m: float
    v_m_s: float
    box_x_m: float
    box_v_m_s: float
    force_n: float
    flags: int


class FrameRow(NamedTuple):
    """One referee tick (100 Hz)."""

    game_t_s: float
    target_x_m: float
    box_x_m: float
    caught: int
    dropped: int


# Which LogRow / FrameRow fields are integers; the rest are finite floats.
_LOG_INT_FIELDS = frozenset({"slot", "seq", "flags"})
_FRAME_INT_FIELDS = frozenset({"caught", "dropped"})

_TRIAL_COLUMNS = (
    "id, room_id, number, condition, resistance_n, predictor, latency_profile, users, seconds, "
    "trajectory, trajectory_seed, started_s, ended_s, status, phase"
)


# --- value checks -------------------------------------------------------------------------------


def _int(value: object, what: str) -> int:
    if type(value) is int:  # the common case, without the ABC machinery (hot: every log row)
        return value
    # bool is an int subclass, but True as a slot number is a bug, not a value.
    if isinstance(value, bool) or not isinstance(value, numbers.Integral):
        raise RecordsError(f"{what} must be an integer, got {value!r}")
    return int(value)


def _real(value: object, what: str) -> float:
    if type(value) is float and math.isfinite(value):  # the common case, as for _int
        return value
    if isinstance(value, bool) or not isinstance(value, numbers.Real):
        raise RecordsError(f"{what} must be a number, got {value!r}")
    x = float(value)
    # SQLite stores NaN as NULL, so a NaN would silently become a missing value.
    if not math.isfinite(x):
        raise RecordsError(f"{what} must be finite, got {x!r}")
    return x


def _text(value: object, what: str, max_chars: int, *, empty_ok: bool = False) -> str:
    if not isinstance(value, str):
        raise RecordsError(f"{what} must be a string, got {value!r}")
    if not value and not empty_ok:
        raise RecordsError(f"{what} must not be empty")
    if len(value) > max_chars:
        raise RecordsError(f"{what} must be at most {max_chars} characters, got {len(value)}")
    return value


def _metric_value(value: object, what: str) -> float | None:
    if value is None:
        return None
    if isinstance(value, bool) or not isinstance(value, numbers.Real):
        raise RecordsError(f"{what} must be a number or None, got {value!r}")
    x = float(value)
    # A NaN metric (e.g. effort over a zero baseline) means "not available": store it as NULL,
    # which reads back as None, rather than refusing the whole trial's results.
    return None if math.isnan(x) else x


def _patient_code(code: object) -> str:
    if not isinstance(code, str) or not _PATIENT_CODE_RE.fullmatch(code):
        raise RecordsError(f"patient code {code!r} is not valid: it must be {_PATIENT_CODE_RULE}")
    return code


def _token_hash(value: object) -> str:
    if not isinstance(value, str) or not _TOKEN_HASH_RE.fullmatch(value):
        raise RecordsError(
            "token_hash must be a lowercase SHA-256 hex digest (server.auth.token_hash); "
            "the records never store a token itself"
        )
    return value


def _fmt(value: object) -> str:
    """A CSV cell: floats by repr() so float(cell) gives the stored value back bit for bit."""
    if value is None:
        return ""
    if isinstance(value, float):
        return repr(value)
    return str(value)


def _statements(script: str) -> list[str]:
    """Split a migration script into single statements (sqlite3 executes one at a time).

    ``executescript`` would be simpler but commits any open transaction first, which would
    break applying a migration and its version bump atomically. ``complete_statement`` knows
    SQLite's grammar (string literals, trigger bodies), so a ';' inside those does not split.
    """
    statements: list[str] = []
    pending = ""
    for piece in script.split(";"):
        pending += piece + ";"
        if sqlite3.complete_statement(pending):
            if pending.strip(" \t\r\n;"):
                statements.append(pending)
            pending = ""
    if pending.strip(" \t\r\n;"):
        raise RecordsError(f"migration script ends in an incomplete statement: {pending!r}")
    return statements


def _check_migrations(migrations: Sequence[tuple[int, str]]) -> None:
    versions = [v for v, _ in migrations]
    if versions != list(range(1, len(versions) + 1)):
        raise RecordsError(f"MIGRATIONS must be numbered 1, 2, 3, ... in order, got {versions}")


# --- the store ----------------------------------------------------------------------------------


class Store:
    """The records in one SQLite file (or ``":memory:"``), schema upgraded on open."""

    def __init__(self, path: str | Path) -> None:
        self.path = str(path)
        self._lock = threading.RLock()
        self._conn: sqlite3.Connection | None = None
        if self.path != ":memory:":
            Path(self.path).parent.mkdir(parents=True, exist_ok=True)
        try:
            # isolation_level=None: we issue BEGIN/COMMIT ourselves, so each batch is exactly
            # one transaction and nothing is committed behind our back.
            conn = sqlite3.connect(
                self.path, check_same_thread=False, isolation_level=None, timeout=5.0
            )
        except sqlite3.Error as e:
            raise RecordsError(f"cannot open records database {self.path}: {e}") from e
        try:
            # WAL: the writer appending trial logs and readers exporting CSV do not block each
            # other. synchronous=NORMAL is durable across a process crash and may lose only the
            # last commits on power loss, which "at most the last second" (docs/design.md §8)
            # allows.
            conn.execute("PRAGMA journal_mode=WAL")
            conn.execute("PRAGMA synchronous=NORMAL")
            self._migrate(conn)
            # After the migrations: the pragma is a no-op inside a transaction, and migrations
            # run with it off so a future table rebuild can drop and re-create tables.
            conn.execute("PRAGMA foreign_keys=ON")
        except sqlite3.DatabaseError as e:
            conn.close()
            raise RecordsError(f"{self.path} is not a usable records database: {e}") from e
        except BaseException:
            conn.close()
            raise
        self._conn = conn

    def _migrate(self, conn: sqlite3.Connection) -> None:
        migrations = list(MIGRATIONS)  # read at call time, so tests can patch the module's list
        _check_migrations(migrations)
        latest = migrations[-1][0] if migrations else 0
        conn.execute("PRAGMA foreign_keys=OFF")
        while True:
            # IMMEDIATE takes the write lock before reading the version, so two processes opening
            # the same new file cannot both apply version 1.
            conn.execute("BEGIN IMMEDIATE")
            try:
                conn.execute(
                    "CREATE TABLE IF NOT EXISTS schema_version ("
                    " id INTEGER PRIMARY KEY CHECK (id = 1), version INTEGER NOT NULL)"
                )
                row = conn.execute("SELECT version FROM schema_version WHERE id = 1").fetchone()
                current = 0 if row is None else int(row[0])
                if current > latest:
                    raise RecordsError(
                        f"records database {self.path} has schema version {current}, but this "
                        f"HaptiNet knows versions up to {latest}; upgrade HaptiNet to open it "
                        "(its contents were left as they are)"
                    )
                if current == latest:
                    conn.execute("COMMIT")
                    return
                version, script = migrations[current]  # numbered 1.. so index = version - 1
                try:
                    for statement in _statements(script):
                        conn.execute(statement)
                except sqlite3.Error as e:
                    raise RecordsError(
                        f"migrating {self.path} to schema version {version} failed: {e}; "
                        f"the database is left at version {current}"
                    ) from e
                broken = conn.execute("PRAGMA foreign_key_check").fetchall()
                if broken:
                    raise RecordsError(
                        f"migrating {self.path} to schema version {version} left {len(broken)} "
                        f"broken references (first in table {broken[0][0]!r}); not applied"
                    )
                conn.execute(
                    "INSERT INTO schema_version (id, version) VALUES (1, ?)"
                    " ON CONFLICT (id) DO UPDATE SET version = excluded.version",
                    (version,),
                )
                conn.execute("COMMIT")
            except BaseException:
                if conn.in_transaction:
                    conn.execute("ROLLBACK")
                raise

    def close(self) -> None:
        """Close the database; further calls raise RecordsError. Safe to call twice."""
        with self._lock:
            if self._conn is not None:
                self._conn.close()
                self._conn = None

    def __enter__(self) -> Store:
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        self.close()

    @contextmanager
    def _tx(self, *, write: bool = False) -> Iterator[sqlite3.Connection]:
        """One transaction: committed if the block returns, rolled back if it raises."""
        with self._lock:
            conn = self._conn
            if conn is None:
                raise RecordsError("the records store is closed")
            # IMMEDIATE for writes: take the write lock up front, so a check-then-insert inside
            # the block cannot race another process writing the same file.
            conn.execute("BEGIN IMMEDIATE" if write else "BEGIN")
            try:
                yield conn
            except sqlite3.IntegrityError as e:
                conn.execute("ROLLBACK")
                # The methods check their inputs first; this is the backstop for what they miss.
                raise RecordsError(f"the records refused this change: {e}") from e
            except BaseException:
                conn.execute("ROLLBACK")
                raise
            else:
                conn.execute("COMMIT")

    @property
    def schema_version(self) -> int:
        """The schema version of the open database file."""
        with self._tx() as c:
            row = c.execute("SELECT version FROM schema_version WHERE id = 1").fetchone()
        return int(row[0])

    # --- therapists and login sessions ----------------------------------------------------------

    def add_therapist(self, username: str, password_hash: str, now_s: float) -> Therapist:
        if not isinstance(username, str) or not _USERNAME_RE.fullmatch(username):
            raise RecordsError(f"username {username!r} is not valid: it must be {_USERNAME_RULE}")
        _text(password_hash, "password_hash", _MAX_TEXT_CHARS)
        created_s = _real(now_s, "now_s")
        with self._tx(write=True) as c:
            if c.execute("SELECT 1 FROM therapists WHERE username = ?", (username,)).fetchone():
                raise RecordsError(f"therapist username {username!r} already exists")
            cur = c.execute(
                "INSERT INTO therapists (username, password_hash, created_s) VALUES (?, ?, ?)",
                (username, password_hash, created_s),
            )
            therapist_id = int(cur.lastrowid or 0)
        return Therapist(therapist_id, username, password_hash, created_s)

    def therapist(self, username: str) -> Therapist | None:
        with self._tx() as c:
            row = c.execute(
                "SELECT id, username, password_hash, created_s FROM therapists WHERE username = ?",
                (username,),
            ).fetchone()
        return None if row is None else Therapist(*row)

    def therapist_count(self) -> int:
        with self._tx() as c:
            row = c.execute("SELECT COUNT(*) FROM therapists").fetchone()
        return int(row[0])

    def set_password(self, username: str, password_hash: str) -> None:
        """Replace a therapist's password hash. Existing sessions stay; see delete_sessions."""
        _text(password_hash, "password_hash", _MAX_TEXT_CHARS)
        with self._tx(write=True) as c:
            cur = c.execute(
                "UPDATE therapists SET password_hash = ? WHERE username = ?",
                (password_hash, username),
            )
            if cur.rowcount == 0:
                raise RecordsError(f"unknown therapist {username!r}")

    def add_session(self, token_hash: str, therapist_id: int, expires_s: float) -> None:
        _token_hash(token_hash)
        expires = _real(expires_s, "expires_s")
        with self._tx(write=True) as c:
            if not c.execute("SELECT 1 FROM therapists WHERE id = ?", (therapist_id,)).fetchone():
                raise RecordsError(f"unknown therapist id {therapist_id}")
            if c.execute("SELECT 1 FROM sessions WHERE token_hash = ?", (token_hash,)).fetchone():
                raise RecordsError("a session with this token already exists")
            c.execute(
                "INSERT INTO sessions (token_hash, therapist_id, expires_s) VALUES (?, ?, ?)",
                (token_hash, therapist_id, expires),
            )

    def session(self, token_hash: str, now_s: float) -> Therapist | None:
        """The therapist logged in with this session, or None if unknown or expired."""
        with self._tx() as c:
            row = c.execute(
                "SELECT t.id, t.username, t.password_hash, t.created_s"
                " FROM sessions s JOIN therapists t ON t.id = s.therapist_id"
                " WHERE s.token_hash = ? AND s.expires_s > ?",
                (token_hash, now_s),
            ).fetchone()
        return None if row is None else Therapist(*row)

    def delete_session(self, token_hash: str) -> None:
        with self._tx(write=True) as c:
            c.execute("DELETE FROM sessions WHERE token_hash = ?", (token_hash,))

    def delete_sessions(self, therapist_id: int) -> int:
        """Log a therapist out everywhere (e.g. after a password change); returns how many."""
        with self._tx(write=True) as c:
            return c.execute(
                "DELETE FROM sessions WHERE therapist_id = ?", (therapist_id,)
            ).rowcount

    def purge_expired(self, now_s: float) -> int:
        """Delete expired sessions and join tokens; returns how many rows went."""
        with self._tx(write=True) as c:
            n = c.execute("DELETE FROM sessions WHERE expires_s <= ?", (now_s,)).rowcount
            n += c.execute("DELETE FROM tokens WHERE expires_s <= ?", (now_s,)).rowcount
        return n

    # --- patients -------------------------------------------------------------------------------

    def add_patient(self, code: str, therapist_id: int | None, notes: str, now_s: float) -> Patient:
        _patient_code(code)
        _text(notes, "notes", _MAX_TEXT_CHARS, empty_ok=True)
        created_s = _real(now_s, "now_s")
        with self._tx(write=True) as c:
            if c.execute("SELECT 1 FROM patients WHERE code = ?", (code,)).fetchone():
                raise RecordsError(f"patient code {code!r} already exists")
            self._check_therapist(c, therapist_id)
            cur = c.execute(
                "INSERT INTO patients (code, therapist_id, notes, created_s) VALUES (?, ?, ?, ?)",
                (code, therapist_id, notes, created_s),
            )
            patient_id = int(cur.lastrowid or 0)
        return Patient(patient_id, code, therapist_id, notes, created_s)

    def update_patient(self, code: str, notes: str) -> Patient:
        _text(notes, "notes", _MAX_TEXT_CHARS, empty_ok=True)
        with self._tx(write=True) as c:
            if c.execute("UPDATE patients SET notes = ? WHERE code = ?", (notes, code)).rowcount:
                patient = self._patient(c, code)
                if patient is not None:
                    return patient
        raise RecordsError(f"unknown patient code {code!r}")

    def patient(self, code: str) -> Patient | None:
        with self._tx() as c:
            return self._patient(c, code)

    def list_patients(self) -> list[Patient]:
        """All patients, by code."""
        with self._tx() as c:
            rows = c.execute(
                "SELECT id, code, therapist_id, notes, created_s FROM patients ORDER BY code"
            ).fetchall()
        return [Patient(*row) for row in rows]

    @staticmethod
    def _patient(c: sqlite3.Connection, code: str) -> Patient | None:
        row = c.execute(
            "SELECT id, code, therapist_id, notes, created_s FROM patients WHERE code = ?", (code,)
        ).fetchone()
        return None if row is None else Patient(*row)

    @staticmethod
    def _check_therapist(c: sqlite3.Connection, therapist_id: int | None) -> None:
        if therapist_id is None:
            return
        if not c.execute("SELECT 1 FROM therapists WHERE id = ?", (therapist_id,)).fetchone():
            raise RecordsError(f"unknown therapist id {therapist_id}")

    # --- rooms and join tokens ------------------------------------------------------------------

    def add_room(
        self,
        room_id: str,
        name: str,
        config: dict[str, Any],
        therapist_id: int | None,
        now_s: float,
    ) -> RoomRecord:
        _text(room_id, "room id", _MAX_ID_CHARS)
        _text(name, "room name", _MAX_ID_CHARS, empty_ok=True)
        if not isinstance(config, dict):
            raise RecordsError(f"room config must be a dict, got {type(config).__name__}")
        try:
            # allow_nan=False: NaN/Infinity are not JSON, and the browser could not parse them.
            config_json = json.dumps(config, sort_keys=True, allow_nan=False)
        except (TypeError, ValueError) as e:
            raise RecordsError(f"room config must be plain JSON data: {e}") from e
        created_s = _real(now_s, "now_s")
        with self._tx(write=True) as c:
            if c.execute("SELECT 1 FROM rooms WHERE id = ?", (room_id,)).fetchone():
                raise RecordsError(f"room {room_id!r} already exists")
            self._check_therapist(c, therapist_id)
            c.execute(
                "INSERT INTO rooms (id, name, config, therapist_id, created_s, closed_s)"
                " VALUES (?, ?, ?, ?, ?, NULL)",
                (room_id, name, config_json, therapist_id, created_s),
            )
        # Decoded again so the caller gets exactly what a later room() returns (e.g. tuples as
        # lists), not an alias of its own mutable dict.
        return RoomRecord(room_id, name, json.loads(config_json), therapist_id, created_s, None)

    def room(self, room_id: str) -> RoomRecord | None:
        with self._tx() as c:
            row = c.execute(
                "SELECT id, name, config, therapist_id, created_s, closed_s FROM rooms"
                " WHERE id = ?",
                (room_id,),
            ).fetchone()
        return None if row is None else _room(row)

    def list_rooms(self, include_closed: bool = True) -> list[RoomRecord]:
        """Rooms, newest first."""
        where = "" if include_closed else " WHERE closed_s IS NULL"
        with self._tx() as c:
            rows = c.execute(
                "SELECT id, name, config, therapist_id, created_s, closed_s FROM rooms"
                f"{where} ORDER BY created_s DESC, rowid DESC"
            ).fetchall()
        return [_room(row) for row in rows]

    def close_room(self, room_id: str, now_s: float) -> None:
        """Mark a room closed (the first close time is kept) and revoke its join tokens."""
        closed_s = _real(now_s, "now_s")
        with self._tx(write=True) as c:
            if not c.execute("SELECT 1 FROM rooms WHERE id = ?", (room_id,)).fetchone():
                raise RecordsError(f"unknown room {room_id!r}")
            c.execute(
                "UPDATE rooms SET closed_s = ? WHERE id = ? AND closed_s IS NULL",
                (closed_s, room_id),
            )
            # A closed room admits nobody: its join tokens go with it.
            c.execute("DELETE FROM tokens WHERE room_id = ?", (room_id,))

    def add_token(
        self, token_hash: str, room_id: str, role: str, slot: int, expires_s: float
    ) -> None:
        _token_hash(token_hash)
        _text(role, "token role", _MAX_ID_CHARS)
        slot_i = _int(slot, "token slot")
        expires = _real(expires_s, "expires_s")
        with self._tx(write=True) as c:
            row = c.execute("SELECT closed_s FROM rooms WHERE id = ?", (room_id,)).fetchone()
            if row is None:
                raise RecordsError(f"unknown room {room_id!r}")
            if row[0] is not None:
                raise RecordsError(f"room {room_id!r} is closed; it takes no new tokens")
            if c.execute("SELECT 1 FROM tokens WHERE token_hash = ?", (token_hash,)).fetchone():
                raise RecordsError("a join token with this hash already exists")
            c.execute(
                "INSERT INTO tokens (token_hash, room_id, role, slot, expires_s)"
                " VALUES (?, ?, ?, ?, ?)",
                (token_hash, room_id, role, slot_i, expires),
            )

    # --- trials ---------------------------------------------------------------------------------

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
    ) -> TrialRecord:
        """Record a trial as 'running'. ``patients[slot]`` is a patient code or None.

        ``patients`` may be shorter than ``users`` (the remaining slots have no patient).
        """
        number_i = _int(number, "trial number")
        users_i = _int(users, "users")
        if users_i < 1:
            raise RecordsError(f"a trial needs at least one user, got users={users_i}")
        seed = _int(trajectory_seed, "trajectory_seed")
        resistance = _real(resistance_n, "resistance_n")
        seconds_f = _real(seconds, "seconds")
        started = _real(started_s, "started_s")
        texts = [
            _text(value, what, _MAX_ID_CHARS)
            for value, what in (
                (condition, "condition"),
                (predictor, "predictor"),
                (latency_profile, "latency_profile"),
                (trajectory, "trajectory"),
                (phase, "phase"),
            )
        ]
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
            row = c.execute("SELECT closed_s FROM rooms WHERE id = ?", (room_id,)).fetchone()
            if row is None:
                raise RecordsError(f"unknown room {room_id!r}")
            if row[0] is not None:
                raise RecordsError(f"room {room_id!r} is closed; it cannot start a trial")
            patient_ids: dict[int, int] = {}
            for slot, code in enumerate(codes):
                if code is None:
                    continue
                found = c.execute("SELECT id FROM patients WHERE code = ?", (code,)).fetchone()
                if found is None:
                    raise RecordsError(f"unknown patient code {code!r} (slot {slot})")
                patient_ids[slot] = int(found[0])
            cur = c.execute(
                "INSERT INTO trials (room_id, number, condition, resistance_n, predictor,"
                " latency_profile, users, seconds, trajectory, trajectory_seed, started_s,"
                " ended_s, status, phase)"
                " VALUES (?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, NULL, 'running', ?)",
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
                ),
            )
            trial_id = int(cur.lastrowid or 0)
            c.executemany(
                "INSERT INTO trial_patients (trial_id, slot, patient_id) VALUES (?, ?, ?)",
                [(trial_id, slot, pid) for slot, pid in patient_ids.items()],
            )
            record = self._trial(c, trial_id)
        assert record is not None  # inserted in the same transaction
        return record

    def append_log(self, trial_id: int, rows: Sequence[LogRow]) -> None:
        """Append received terminal packets to a trial's log, all in one transaction."""
        if not rows:
            return
        values = [_row_values(row, LogRow, _LOG_INT_FIELDS, i) for i, row in enumerate(rows)]
        with self._tx(write=True) as c:
            users = self._trial_users(c, trial_id)
            for i, v in enumerate(values):
                if not 0 <= v[0] < users:
                    raise RecordsError(
                        f"log row {i} has slot {v[0]}, but trial {trial_id} has slots "
                        f"0–{users - 1}; nothing from this batch was written"
                    )
            c.executemany(
                "INSERT INTO trial_log (trial_id, slot, seq, t_s, game_t_s, rx_s, x_m, v_m_s,"
                " box_x_m, box_v_m_s, force_n, flags) VALUES (?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?)",
                [(trial_id, *v) for v in values],
            )

    def append_frames(self, trial_id: int, rows: Sequence[FrameRow]) -> None:
        """Append referee ticks to a trial, all in one transaction."""
        if not rows:
            return
        values = [_row_values(row, FrameRow, _FRAME_INT_FIELDS, i) for i, row in enumerate(rows)]
        with self._tx(write=True) as c:
            self._trial_users(c, trial_id)
            c.executemany(
                "INSERT INTO trial_frames (trial_id, game_t_s, target_x_m, box_x_m, caught,"
                " dropped) VALUES (?, ?, ?, ?, ?, ?)",
                [(trial_id, *v) for v in values],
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
        ended = _real(ended_s, "ended_s")
        metric_rows = _metric_rows(trial_id, -1, room_metrics, "room metric")
        for slot, metrics in enumerate(user_metrics):
            metric_rows += _metric_rows(trial_id, slot, metrics, f"slot {slot} metric")
        with self._tx(write=True) as c:
            row = c.execute("SELECT users, status FROM trials WHERE id = ?", (trial_id,)).fetchone()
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
                "UPDATE trials SET ended_s = ?, status = ? WHERE id = ?",
                (ended, status, trial_id),
            )
            c.executemany(
                "INSERT INTO metrics (trial_id, slot, name, value) VALUES (?, ?, ?, ?)",
                metric_rows,
            )
            record = self._trial(c, trial_id)
        assert record is not None
        return record

    def abort_unfinished(self, ended_s: float) -> list[int]:
        """Mark every trial still 'running' as 'aborted' (e.g. at start-up after a crash).

        Their logs stay as written. Returns the ids of the trials marked.
        """
        ended = _real(ended_s, "ended_s")
        with self._tx(write=True) as c:
            ids = [
                int(r[0])
                for r in c.execute("SELECT id FROM trials WHERE status = 'running' ORDER BY id")
            ]
            c.execute(
                "UPDATE trials SET status = 'aborted', ended_s = ? WHERE status = 'running'",
                (ended,),
            )
        return ids

    def trial(self, trial_id: int) -> TrialRecord | None:
        with self._tx() as c:
            return self._trial(c, trial_id)

    def list_trials(
        self, room_id: str | None = None, patient: str | None = None
    ) -> list[TrialRecord]:
        """Trials, oldest first; optionally only a room's, or only those a patient sat in."""
        where: list[str] = []
        params: list[object] = []
        if room_id is not None:
            where.append("room_id = ?")
            params.append(room_id)
        if patient is not None:
            where.append(
                "id IN (SELECT tp.trial_id FROM trial_patients tp"
                " JOIN patients p ON p.id = tp.patient_id WHERE p.code = ?)"
            )
            params.append(patient)
        clause = f" WHERE {' AND '.join(where)}" if where else ""
        with self._tx() as c:
            return self._trials(c, clause, params)

    def trial_metrics(self, trial_id: int) -> dict[str, Any]:
        """``{"room": {name: value}, "users": [{"slot": 0, "patient": code | None, ...}, ...]}``.

        ``users`` has one entry per slot, with whatever metrics that slot has (none while the
        trial runs).
        """
        with self._tx() as c:
            record = self._require_trial(c, trial_id)
            rows = c.execute(
                "SELECT slot, name, value FROM metrics WHERE trial_id = ? ORDER BY slot, name",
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
            rows = c.execute(
                "SELECT slot, seq, t_s, game_t_s, rx_s, x_m, v_m_s, box_x_m, box_v_m_s, force_n,"
                " flags FROM trial_log WHERE trial_id = ? ORDER BY id",
                (trial_id,),
            ).fetchall()
        return [LogRow(*row) for row in rows]

    def trial_frames(self, trial_id: int) -> list[FrameRow]:
        """A trial's referee ticks in the order they were appended."""
        with self._tx() as c:
            self._require_trial(c, trial_id)
            rows = c.execute(
                "SELECT game_t_s, target_x_m, box_x_m, caught, dropped FROM trial_frames"
                " WHERE trial_id = ? ORDER BY id",
                (trial_id,),
            ).fetchall()
        return [FrameRow(*row) for row in rows]

    def trial_csv(self, trial_id: int) -> str:
        """The trial's 100 Hz log as CSV (columns TRIAL_CSV_COLUMNS), in insertion order."""
        with self._tx() as c:
            record = self._require_trial(c, trial_id)
            rows = c.execute(
                "SELECT slot, seq, t_s, game_t_s, rx_s, x_m, v_m_s, box_x_m, box_v_m_s, force_n,"
                " flags FROM trial_log WHERE trial_id = ? ORDER BY id",
                (trial_id,),
            ).fetchall()
        out = io.StringIO()
        writer = csv.writer(out)
        writer.writerow(TRIAL_CSV_COLUMNS)
        for row in rows:
            slot = row[0]
            code = record.patients[slot] if 0 <= slot < len(record.patients) else None
            writer.writerow([_fmt(trial_id), _fmt(slot), _fmt(code), *map(_fmt, row[1:])])
        return out.getvalue()

    def patient_csv(self, code: str) -> str:
        """One row per (trial, slot) the patient sat in, oldest first, with the trial's settings,
        its room metrics as ``room_<name>`` and the slot's metrics as ``user_<name>``."""
        with self._tx() as c:
            patient = self._patient(c, code)
            if patient is None:
                raise RecordsError(f"unknown patient code {code!r}")
            trials = c.execute(
                "SELECT t.id, t.room_id, t.number, t.started_s, t.condition, t.resistance_n,"
                " t.predictor, t.latency_profile, t.users, t.seconds, t.status, tp.slot, t.phase"
                " FROM trial_patients tp JOIN trials t ON t.id = tp.trial_id"
                " WHERE tp.patient_id = ? ORDER BY t.started_s, t.id, tp.slot",
                (patient.id,),
            ).fetchall()
            metric_rows = c.execute(
                "SELECT trial_id, slot, name, value FROM metrics WHERE trial_id IN"
                " (SELECT trial_id FROM trial_patients WHERE patient_id = ?)",
                (patient.id,),
            ).fetchall()
            answers = c.execute(
                "SELECT trial_id, slot, " + ", ".join(QUESTIONNAIRE_ITEMS) + " FROM questionnaires"
                " WHERE patient_id = ? ORDER BY created_s, id",
                (patient.id,),
            ).fetchall()
        metrics: dict[tuple[int, int], dict[str, float | None]] = {}
        for trial_id, slot, name, value in metric_rows:
            metrics.setdefault((trial_id, slot), {})[name] = value
        lines: list[tuple[tuple[Any, ...], dict[str, float | None]]] = []
        names: set[str] = set()
        asked: dict[tuple[int, int], dict[str, float | None]] = {}
        for trial_id, slot, *values in answers:
            asked[(trial_id, slot)] = dict(zip(QUESTIONNAIRE_ITEMS, values, strict=True))
        for row in trials:
            trial_id, slot = row[0], row[-2]
            cells = {f"room_{k}": v for k, v in metrics.get((trial_id, -1), {}).items()}
            cells.update({f"user_{k}": v for k, v in metrics.get((trial_id, slot), {}).items()})
            names.update(cells)
            cells.update({f"q_{k}": v for k, v in asked.get((trial_id, slot), {}).items()})
            lines.append((row, cells))
        metric_columns = (
            list(PATIENT_CSV_KNOWN_METRICS)
            + sorted(names - set(PATIENT_CSV_KNOWN_METRICS))
            + [f"q_{k}" for k in QUESTIONNAIRE_ITEMS]
        )
        out = io.StringIO()
        writer = csv.writer(out)
        writer.writerow([*PATIENT_CSV_TRIAL_COLUMNS, *metric_columns])
        for row, cells in lines:
            writer.writerow([*map(_fmt, row), *(_fmt(cells.get(name)) for name in metric_columns)])
        return out.getvalue()

    # --- questionnaires (schema v2) ------------------------------------------------------------

    def add_questionnaire(
        self,
        room_id: str,
        phase: str,
        slot: int,
        answers: Mapping[str, int | None],
        now_s: float,
    ) -> dict[str, Any]:
        """Store a patient's answers after ``phase``, with the latest trial of that phase in the
        room and the patient who sat in ``slot`` then. Engagement and haptic realism are required;
        the cooperation items may be None (not asked after a solo phase)."""
        slot_i = _int(slot, "slot")
        phase_t = _text(phase, "phase", _MAX_ID_CHARS)
        unknown = sorted(set(answers) - set(QUESTIONNAIRE_ITEMS))
        if unknown:
            raise RecordsError(f"unknown questionnaire item(s) {unknown}")
        values: list[int | None] = []
        for item in QUESTIONNAIRE_ITEMS:
            v = answers.get(item)
            required = item in ("engagement", "haptic_realism")
            if v is None and not required:
                values.append(None)
                continue
            if type(v) is not int or not 1 <= v <= 5:
                raise RecordsError(f"{item} must be an integer from 1 to 5, got {v!r}")
            values.append(v)
        with self._tx(write=True) as c:
            if c.execute("SELECT 1 FROM rooms WHERE id = ?", (room_id,)).fetchone() is None:
                raise RecordsError(f"unknown room {room_id!r}")
            trial = c.execute(
                "SELECT id FROM trials WHERE room_id = ? AND phase = ?"
                " ORDER BY started_s DESC, id DESC LIMIT 1",
                (room_id, phase_t),
            ).fetchone()
            trial_id = int(trial[0]) if trial else None
            patient_id = None
            if trial_id is not None:
                seat = c.execute(
                    "SELECT patient_id FROM trial_patients WHERE trial_id = ? AND slot = ?",
                    (trial_id, slot_i),
                ).fetchone()
                patient_id = int(seat[0]) if seat else None
            c.execute(
                "INSERT INTO questionnaires (room_id, trial_id, phase, slot, patient_id, "
                + ", ".join(QUESTIONNAIRE_ITEMS)
                + ", created_s) VALUES (?, ?, ?, ?, ?, ?, ?, ?, ?, ?)",
                (room_id, trial_id, phase_t, slot_i, patient_id, *values, _real(now_s, "now_s")),
            )
        return {
            "room_id": room_id,
            "trial_id": trial_id,
            "phase": phase_t,
            "slot": slot_i,
            **dict(zip(QUESTIONNAIRE_ITEMS, values, strict=True)),
        }

    def questionnaires(
        self, room_id: str | None = None, patient: str | None = None
    ) -> list[dict[str, Any]]:
        """Stored answers, oldest first, filtered by room and/or patient code."""
        clause, params = [], []
        if room_id is not None:
            clause.append("q.room_id = ?")
            params.append(room_id)
        if patient is not None:
            clause.append("p.code = ?")
            params.append(patient)
        where = (" WHERE " + " AND ".join(clause)) if clause else ""
        cols = ", ".join(f"q.{k}" for k in QUESTIONNAIRE_ITEMS)
        with self._tx() as c:
            rows = c.execute(
                f"SELECT q.room_id, q.trial_id, q.phase, q.slot, p.code, {cols}, q.created_s"
                f" FROM questionnaires q LEFT JOIN patients p ON p.id = q.patient_id{where}"
                " ORDER BY q.created_s, q.id",
                params,
            ).fetchall()
        keys = (
            "room_id",
            "trial_id",
            "phase",
            "slot",
            "patient",
            *QUESTIONNAIRE_ITEMS,
            "created_s",
        )
        return [dict(zip(keys, row, strict=True)) for row in rows]

    # --- trial helpers --------------------------------------------------------------------------

    def _trial_users(self, c: sqlite3.Connection, trial_id: int) -> int:
        row = c.execute("SELECT users FROM trials WHERE id = ?", (trial_id,)).fetchone()
        if row is None:
            raise RecordsError(f"unknown trial {trial_id}")
        return int(row[0])

    def _require_trial(self, c: sqlite3.Connection, trial_id: int) -> TrialRecord:
        record = self._trial(c, trial_id)
        if record is None:
            raise RecordsError(f"unknown trial {trial_id}")
        return record

    def _trial(self, c: sqlite3.Connection, trial_id: int) -> TrialRecord | None:
        found = self._trials(c, " WHERE id = ?", [trial_id])
        return found[0] if found else None

    @staticmethod
    def _trials(c: sqlite3.Connection, clause: str, params: Sequence[object]) -> list[TrialRecord]:
        rows = c.execute(
            f"SELECT {_TRIAL_COLUMNS} FROM trials{clause} ORDER BY started_s, id", params
        ).fetchall()
        seats: dict[int, dict[int, str]] = {}
        for trial_id, slot, code in c.execute(
            "SELECT tp.trial_id, tp.slot, p.code FROM trial_patients tp"
            " JOIN patients p ON p.id = tp.patient_id"
            f" WHERE tp.trial_id IN (SELECT id FROM trials{clause})",
            params,
        ):
            seats.setdefault(trial_id, {})[slot] = code
        return [_trial_record(row, seats.get(row[0], {})) for row in rows]


def _room(row: Iterable[Any]) -> RoomRecord:
    room_id, name, config_json, therapist_id, created_s, closed_s = row
    return RoomRecord(room_id, name, json.loads(config_json), therapist_id, created_s, closed_s)


def _trial_record(row: Sequence[Any], seats: Mapping[int, str]) -> TrialRecord:
    """A TrialRecord from a ``SELECT {_TRIAL_COLUMNS}`` row and its slot → patient code map."""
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
    ) = row
    return TrialRecord(
        phase=phase,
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


_ROW_TYPES: dict[type, tuple[type, ...]] = {
    LogRow: (int, int, float, float, float, float, float, float, float, float, int),
    FrameRow: (float, float, float, int, int),
}


def _row_values(
    row: object, kind: type[LogRow] | type[FrameRow], ints: frozenset[str], index: int
) -> tuple[int | float, ...]:
    """Check one LogRow/FrameRow and return its values as plain int/float for binding.

    Converting here (not relying on the driver) accepts numpy scalars, and catches a NaN, which
    SQLite would store as NULL, with a message that says which row and field.
    """
    fields = kind._fields
    if not isinstance(row, tuple) or len(row) != len(fields):
        raise RecordsError(f"row {index} is not a {kind.__name__}: {row!r}")
    # The common case, rows the server built from validated packets: exact int/float types and
    # finite floats (x − x is 0.0 for a finite x, NaN for NaN and ±inf). One pass, no messages
    # built; the records thread does this for every packet and holds the GIL while it does.
    types = _ROW_TYPES[kind]
    if all(
        type(v) is int if t is int else (type(v) is float and v - v == 0.0)
        for v, t in zip(row, types, strict=True)
    ):
        return tuple(row)
    return tuple(
        _int(value, f"row {index} {name}") if name in ints else _real(value, f"row {index} {name}")
        for name, value in zip(fields, row, strict=True)
    )


def _metric_rows(
    trial_id: int, slot: int, metrics: Mapping[str, float | int | None], what: str
) -> list[tuple[int, int, str, float | None]]:
    if not isinstance(metrics, Mapping):
        raise RecordsError(f"{what}s must be a mapping of name to value, got {metrics!r}")
    rows = []
    for name, value in metrics.items():
        _text(name, f"{what} name", _MAX_METRIC_NAME_CHARS)
        if slot >= 0 and name in _RESERVED_USER_METRICS:
            raise RecordsError(f"{what} name {name!r} is reserved")
        rows.append((trial_id, slot, name, _metric_value(value, f"{what} {name!r}")))
    return rows
