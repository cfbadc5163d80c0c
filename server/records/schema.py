"""The records' tables, columns and indices: one definition, rendered for SQLite and PostgreSQL.

Each table, column and index says in which schema version it appeared (``since``); the migration
history (server.records.migrations) derives each version's steps from these marks, so the schema
below is at once the current state and the record of how it grew. Types are the four SQLite
knows — INTEGER, REAL, TEXT, BLOB — and each backend maps them (server.records.backend:
``type_sql``).

To add a column: append it to its table's columns with ``since=N`` (columns a later version adds
come last, where ALTER TABLE ADD COLUMN puts them), append ``Migration(N, schema_steps(N))`` to
server.records.migrations.MIGRATIONS and bump its SCHEMA_VERSION.
Never change a column of a released version: write a migration step that changes it.

Patients are pseudonymous codes; no column anywhere holds a name (docs/design.md §7).
"""

from __future__ import annotations

from dataclasses import dataclass
from enum import Enum


class ColumnType(Enum):
    INTEGER = "INTEGER"
    REAL = "REAL"
    TEXT = "TEXT"
    #: Bytes as they are (version 5: the trial log's blocks); PostgreSQL's BYTEA.
    BLOB = "BLOB"


INTEGER, REAL, TEXT, BLOB = ColumnType.INTEGER, ColumnType.REAL, ColumnType.TEXT, ColumnType.BLOB


@dataclass(frozen=True)
class Column:
    name: str
    type: ColumnType
    null: bool = False  # takes NULL; a primary key never does, whatever this says
    primary_key: bool = False
    #: An INTEGER primary key the database numbers itself (SQLite's rowid alias, PostgreSQL's
    #: identity column); stores read the new number back (Tx.insert_returning_id).
    auto_id: bool = False
    unique: bool = False
    default: str | None = None  # an SQL literal, e.g. "''"
    references: str | None = None  # "table(column)"
    on_delete: str | None = None  # "CASCADE" or "SET NULL"
    check: str | None = None  # an SQL expression valid in both dialects
    since: int = 1


@dataclass(frozen=True)
class Index:
    name: str
    columns: tuple[str, ...]
    since: int = 1
    #: A UNIQUE index: the database itself refuses a second row with these values.
    unique: bool = False


@dataclass(frozen=True)
class Table:
    name: str
    columns: tuple[Column, ...]
    primary_key: tuple[str, ...] = ()  # a composite key (a single one is on its Column)
    unique: tuple[tuple[str, ...], ...] = ()
    indexes: tuple[Index, ...] = ()
    #: Reads tie-break on insertion order (list_rooms): SQLite has its rowid for that, PostgreSQL
    #: gets a column of its own (Backend.insertion_order_column, ordered by Tx.insertion_order).
    insertion_order: bool = False
    since: int = 1


def _id() -> Column:
    return Column("id", INTEGER, primary_key=True, auto_id=True)


def _real(name: str, *, null: bool = False) -> Column:
    return Column(name, REAL, null=null)


def _int(name: str, *, null: bool = False, since: int = 1) -> Column:
    return Column(name, INTEGER, null=null, since=since)


def _text(
    name: str,
    *,
    primary_key: bool = False,
    unique: bool = False,
    default: str | None = None,
    since: int = 1,
) -> Column:
    return Column(name, TEXT, primary_key=primary_key, unique=unique, default=default, since=since)


def _ref(
    name: str, target: str, *, null: bool = False, on_delete: str | None = None, since: int = 1
) -> Column:
    """A column referencing ``target``'s id (rooms are keyed by text, the rest by number)."""
    kind = TEXT if target == "rooms" else INTEGER
    return Column(
        name, kind, null=null, references=f"{target}(id)", on_delete=on_delete, since=since
    )


def _score(name: str, *, null: bool = False, since: int = 1) -> Column:
    return Column(name, INTEGER, null=null, check=f"{name} BETWEEN 1 AND 5", since=since)


TABLES: tuple[Table, ...] = (
    Table(
        "therapists",
        (
            _id(),
            _text("username", unique=True),
            _text("password_hash"),
            _real("created_s"),
            # Version 7: an administrator manages accounts and reads the audit log.
            Column(
                "role",
                TEXT,
                default="'therapist'",
                check="role IN ('therapist', 'admin')",
                since=7,
            ),
        ),
    ),
    # Login sessions; only the SHA-256 of the session token is stored.
    Table(
        "sessions",
        (
            _text("token_hash", primary_key=True),
            _ref("therapist_id", "therapists", on_delete="CASCADE"),
            _real("expires_s"),
        ),
        indexes=(Index("sessions_therapist", ("therapist_id",)),),
    ),
    # Pseudonymous codes only: never a name.
    Table(
        "patients",
        (
            _id(),
            _text("code", unique=True),
            _ref("therapist_id", "therapists", null=True, on_delete="SET NULL"),
            _text("notes", default="''"),
            _real("created_s"),
        ),
    ),
    Table(
        "rooms",
        (
            _text("id", primary_key=True),
            _text("name"),
            _text("config"),  # a JSON object
            _ref("therapist_id", "therapists", null=True, on_delete="SET NULL"),
            _real("created_s"),
            _real("closed_s", null=True),
        ),
        insertion_order=True,
    ),
    # Per-room join tokens (terminals, patient pages, viewers); only the SHA-256 is stored.
    Table(
        "tokens",
        (
            _text("token_hash", primary_key=True),
            _ref("room_id", "rooms", on_delete="CASCADE"),
            _text("role"),
            _int("slot"),
            _real("expires_s"),
        ),
        indexes=(Index("tokens_room", ("room_id",)),),
    ),
    Table(
        "trials",
        (
            _id(),
            _ref("room_id", "rooms"),
            _int("number"),
            _text("condition"),
            _real("resistance_n"),
            _text("predictor"),
            _text("latency_profile"),
            _int("users"),
            _real("seconds"),
            _text("trajectory"),
            _int("trajectory_seed"),
            _real("started_s"),
            _real("ended_s", null=True),
            _text("status"),  # checked in Python, so a new status needs no table rebuild
            # The session plan's phase (version 2: the browser clients).
            Column("phase", TEXT, default="'training'", since=2),
            # When the trial's log and frames were last handed over (version 6): a trial the
            # server did not live to finish is recorded as aborted at this time, the end of
            # what its records hold.
            Column("flushed_s", REAL, null=True, since=6),
            # What the trial ran (version 9; server.config.RoomConfig): the remote couplings'
            # "gain" schedule or "passivity" layer (checked in Python, like status), and the
            # state stream's perceptual deadband (1) or not (0). Trials recorded before ran
            # the schedule without a deadband: the defaults.
            Column("channel", TEXT, default="'gain'", since=9),
            Column("deadband", INTEGER, default="0", check="deadband IN (0, 1)", since=9),
        ),
        indexes=(Index("trials_room", ("room_id",)),),
    ),
    # Who sat in which slot; slots without a patient have no row.
    Table(
        "trial_patients",
        (
            _ref("trial_id", "trials", on_delete="CASCADE"),
            _int("slot"),
            _ref("patient_id", "patients"),
        ),
        primary_key=("trial_id", "slot"),
        unique=(("trial_id", "patient_id"),),
        indexes=(Index("trial_patients_patient", ("patient_id",)),),
    ),
    # One row per metric, so a new metric name needs no migration. slot = -1 is the room.
    # The primary key's index starts with trial_id, so it serves lookups by trial.
    Table(
        "metrics",
        (
            _ref("trial_id", "trials", on_delete="CASCADE"),
            _int("slot"),
            _text("name"),
            _real("value", null=True),
        ),
        primary_key=("trial_id", "slot", "name"),
    ),
    # The 100 Hz terminal state packets as received. An explicit INTEGER PRIMARY KEY keeps the
    # insertion order stable (VACUUM may renumber an implicit rowid).
    Table(
        "trial_log",
        (
            _id(),
            _ref("trial_id", "trials", on_delete="CASCADE"),
            _int("slot"),
            _int("seq"),
            *(_real(n) for n in ("t_s", "game_t_s", "rx_s", "x_m", "v_m_s", "box_x_m")),
            *(_real(n) for n in ("box_v_m_s", "force_n")),
            _int("flags"),
        ),
        indexes=(Index("trial_log_trial", ("trial_id",)),),
    ),
    # The same packets from version 5 on, one row per flushed batch (about a second of a room's
    # states): ``data`` is n_rows × the 11 LogRow fields as little-endian float64, the format
    # server.records.log_block defines. A row per packet cost the records thread more than the
    # packets' values do as one BLOB; trial_log keeps what was written before version 5.
    Table(
        "trial_log_blocks",
        (
            Column("id", INTEGER, primary_key=True, auto_id=True, since=5),
            _ref("trial_id", "trials", on_delete="CASCADE", since=5),
            Column("n_rows", INTEGER, check="n_rows > 0", since=5),
            # 88 bytes a row (server.records.log_block.ROW_BYTES): the database's backstop
            # against a block that is not n_rows whole rows.
            Column("data", BLOB, check="length(data) = 88 * n_rows", since=5),
        ),
        indexes=(Index("trial_log_blocks_trial", ("trial_id",), since=5),),
        since=5,
    ),
    # The referee's 100 Hz ticks.
    Table(
        "trial_frames",
        (
            _id(),
            _ref("trial_id", "trials", on_delete="CASCADE"),
            _real("game_t_s"),
            _real("target_x_m"),
            _real("box_x_m"),
            _int("caught"),
            _int("dropped"),
        ),
        indexes=(Index("trial_frames_trial", ("trial_id",)),),
    ),
    # Which hardware rendered each slot's forces (version 3): the board's model and serial
    # number, its firmware, and the date of the calibration the agent loaded ("" if none).
    Table(
        "trial_devices",
        (
            _ref("trial_id", "trials", on_delete="CASCADE", since=3),
            _int("slot", since=3),
            _text("device_id", since=3),
            _text("serial_number", since=3),
            _text("firmware", since=3),
            _text("calibrated", since=3),
        ),
        primary_key=("trial_id", "slot"),
        since=3,
    ),
    # Where a live room's session stands (version 6), written whenever it changes, so that a
    # server restarted on these records (or a cluster node adopting a dead node's room) reopens
    # the room between trials: trials started so far, and the session plan's position as JSON
    # (server.trial_run.SessionPlan.snapshot). A closed room keeps its row; it is not reopened.
    Table(
        "room_progress",
        (
            Column("room_id", TEXT, primary_key=True, references="rooms(id)", since=6),
            Column("trials_done", INTEGER, since=6),
            Column("plan", TEXT, since=6),
            Column("updated_s", REAL, since=6),
        ),
        since=6,
    ),
    # The paper's post-phase questionnaire (version 2), 1–5 each; the two cooperation items are
    # not asked after a solo phase.
    Table(
        "questionnaires",
        (
            Column("id", INTEGER, primary_key=True, auto_id=True, since=2),
            Column("room_id", TEXT, references="rooms(id)", since=2),
            Column("trial_id", INTEGER, null=True, references="trials(id)", since=2),
            Column("phase", TEXT, since=2),
            Column("slot", INTEGER, since=2),
            Column("patient_id", INTEGER, null=True, references="patients(id)", since=2),
            _score("engagement", since=2),
            _score("haptic_realism", since=2),
            _score("cooperation_difficulty", null=True, since=2),
            _score("cooperation_realism", null=True, since=2),
            Column("created_s", REAL, since=2),
        ),
        indexes=(
            Index("questionnaires_trial", ("trial_id",), since=2),
            Index("questionnaires_room", ("room_id",), since=2),
            # One answer per (room, phase, slot) (version 3): the store checks before it writes,
            # and the database holds it against two writers that both checked first.
            Index("questionnaires_answer", ("room_id", "phase", "slot"), since=3, unique=True),
        ),
        since=2,
    ),
    # Version 7: who did what, when, from where (docs/design.md §7.3). One row per state-changing
    # request and per export, whatever its outcome; patients appear by pseudonymous code only.
    Table(
        "audit",
        (
            Column("id", INTEGER, primary_key=True, auto_id=True, since=7),
            Column("t_s", REAL, since=7),
            #: A username, "patient" / "terminal" / "viewer" (a room token), "cli", or "-".
            Column("actor", TEXT, since=7),
            Column("action", TEXT, since=7),
            Column("target", TEXT, since=7),
            Column("address", TEXT, since=7),
            Column("status", INTEGER, since=7),
            Column("detail", TEXT, since=7),
        ),
        indexes=(Index("audit_time", ("t_s",), since=7),),
        since=7,
    ),
    # Version 8: a therapist reads their own rooms and patients and those shared with them
    # (server.access); one row per share. An administrator reads everything, shared or not.
    Table(
        "room_shares",
        (
            _ref("room_id", "rooms", on_delete="CASCADE", since=8),
            _ref("therapist_id", "therapists", on_delete="CASCADE", since=8),
        ),
        primary_key=("room_id", "therapist_id"),
        indexes=(Index("room_shares_therapist", ("therapist_id",), since=8),),
        since=8,
    ),
    Table(
        "patient_shares",
        (
            _ref("patient_id", "patients", on_delete="CASCADE", since=8),
            _ref("therapist_id", "therapists", on_delete="CASCADE", since=8),
        ),
        primary_key=("patient_id", "therapist_id"),
        indexes=(Index("patient_shares_therapist", ("therapist_id",), since=8),),
        since=8,
    ),
    # Version 10 (issue 18): the physiological recordings (EEG, sEMG) a terminal's agent
    # uploaded after a trial, one XDF file per (trial, slot); a re-upload replaces the row. The
    # file is under the data directory (``path``, relative to it); ``streams`` is a JSON list
    # (per stream: name, type, channels, nominal_srate, samples, first_s, last_s, synthetic),
    # ``missing`` a JSON list of the stream names asked for but not found, ``dropped`` a JSON
    # object {stream name: samples lost}. ``path`` and ``sha256`` are "" when the agent had no
    # stream to record (the row still says what was missing).
    Table(
        "physio_recordings",
        (
            _ref("trial_id", "trials", on_delete="CASCADE", since=10),
            _int("slot", since=10),
            _text("path", since=10),
            _text("sha256", since=10),
            Column("bytes", INTEGER, check="bytes >= 0", since=10),
            Column("uploaded_s", REAL, since=10),
            _text("streams", since=10),
            _text("missing", since=10),
            _text("dropped", since=10),
        ),
        primary_key=("trial_id", "slot"),
        since=10,
    ),
)
