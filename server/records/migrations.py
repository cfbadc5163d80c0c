"""The one migration history both backends run, and the loop that runs it.

A migration is a version number and its steps: tables, columns and indices from
server.records.schema (the steps of version n are derived from what the schema marks
``since=n``), plus, for what the schema cannot say (a data fix, a table rebuild, a trigger),
:class:`Sql` steps that carry the script in both dialects — a history that one backend could not
run would not be one history.

Opening a store applies every missing version in order, each in its own transaction with the
backend's checks at the end (SQLite: foreign keys), so an old database is upgraded in place; a
database newer than the code is refused, not guessed at. Versions are numbered 1, 2, 3, ...;
never edit a released entry, append a new one (and bump SCHEMA_VERSION).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

from server.records.backend import Backend, upsert
from server.records.model import MOVEMENT_METRICS, RecordsError
from server.records.schema import TABLES, Column, Index, Table

SCHEMA_VERSION: int = 10

# The bookkeeping table, in SQL both dialects take as it is (its INTEGERs are PostgreSQL's 4-byte
# ones, as every database created so far has them).
VERSION_TABLE = (
    "CREATE TABLE IF NOT EXISTS schema_version ("
    " id INTEGER PRIMARY KEY CHECK (id = 1), version INTEGER NOT NULL)"
)


@dataclass(frozen=True)
class CreateTable:
    table: Table
    version: int  # the columns the table had at this version


@dataclass(frozen=True)
class AddColumn:
    table: str
    column: Column


@dataclass(frozen=True)
class CreateIndex:
    table: str
    index: Index


@dataclass(frozen=True)
class Sql:
    """A raw step, written for each backend (a script may hold several statements)."""

    sqlite: str
    postgresql: str

    def script(self, dialect: str) -> str:
        if dialect not in ("sqlite", "postgresql"):
            raise RecordsError(f"no migration script for database dialect {dialect!r}")
        return self.sqlite if dialect == "sqlite" else self.postgresql


Step = CreateTable | AddColumn | CreateIndex | Sql


@dataclass(frozen=True)
class Migration:
    version: int
    steps: tuple[Step, ...]


def schema_steps(version: int, tables: Sequence[Table] = TABLES) -> tuple[Step, ...]:
    """What the schema marks ``since=version``, as steps in the schema's order."""
    steps: list[Step] = []
    for t in tables:
        if t.since == version:
            steps.append(CreateTable(t, version))
        elif t.since < version:
            steps += [AddColumn(t.name, c) for c in t.columns if c.since == version]
        steps += [CreateIndex(t.name, i) for i in t.indexes if i.since == version]
    return tuple(steps)


_KEEP_FIRST_ANSWERS = (
    "DELETE FROM questionnaires WHERE id NOT IN"
    " (SELECT MIN(id) FROM questionnaires GROUP BY room_id, phase, slot)"
)


def _movement_nulls(names: Sequence[str]) -> str:
    """Version 4's data step: a NULL row for each movement metric of each slot of each trial
    that has results (any metrics row) but not that metric. One script for both dialects:
    recursive CTEs ahead of INSERT ... SELECT, and a typed NULL (PostgreSQL would read a bare
    one as text)."""
    values = ", ".join(f"('{n}')" for n in names)
    return (
        "WITH RECURSIVE slots(n) AS ("
        " SELECT 0 UNION ALL SELECT n + 1 FROM slots"
        " WHERE n + 1 < (SELECT MAX(users) FROM trials)),"
        f" names(name) AS (VALUES {values})"
        " INSERT INTO metrics (trial_id, slot, name, value)"
        " SELECT t.id, s.n, nm.name, CAST(NULL AS DOUBLE PRECISION)"
        " FROM trials t JOIN slots s ON s.n < t.users CROSS JOIN names nm"
        " WHERE EXISTS (SELECT 1 FROM metrics r WHERE r.trial_id = t.id)"
        " AND NOT EXISTS (SELECT 1 FROM metrics m"
        " WHERE m.trial_id = t.id AND m.slot = s.n AND m.name = nm.name)"
    )


_MOVEMENT_NULLS = _movement_nulls(MOVEMENT_METRICS)

MIGRATIONS: list[Migration] = [
    Migration(1, schema_steps(1)),
    # Version 2 (the browser clients): the session plan's phase of each trial, and the paper's
    # post-phase questionnaire.
    Migration(2, schema_steps(2)),
    # Version 3: which hardware ran each slot of a trial (real robots), and one questionnaire
    # answer per (room, phase, slot), held by a unique index. Before version 3 a duplicate answer
    # could be stored (issue 11, bug 2); the first one is what the patient meant (the server now
    # keeps the first and refuses the rest), so later ones go.
    Migration(3, (Sql(_KEEP_FIRST_ANSWERS, _KEEP_FIRST_ANSWERS), *schema_steps(3))),
    # Version 4: per-user movement metrics (SPARC, LDLJ, movement time, peaks per second, path
    # length ratio, ...: model.MOVEMENT_METRICS), which the server records with a trial's other
    # results from now on. The metrics table takes new names without a schema change; the step
    # is the records' side: trials finished before version 4 were never analysed for them (their
    # hand positions are in trial_log, but a migration does not re-analyse records), so each of
    # their slots gets them as explicit NULLs ("not available", read back as None).
    Migration(4, (Sql(_MOVEMENT_NULLS, _MOVEMENT_NULLS), *schema_steps(4))),
    # Version 5: the trial log in binary blocks (trial_log_blocks: one row per flushed batch,
    # server.records.log_block's format). New logs go there only; the rows already in trial_log
    # stay where they are and are read first (server.records.trials), so nothing is copied.
    Migration(5, schema_steps(5)),
    # Version 6 (issue 16: rooms survive a restart or the loss of a node): each live room's
    # progress (room_progress), and when each trial's records were last flushed (a trial left
    # running is aborted at that time). Rooms and trials recorded before have neither: such a
    # room is not reopened, such a trial is aborted at the time the server next starts.
    Migration(6, schema_steps(6)),
    # 7: the therapists' role (administrator or therapist) and the audit log.
    Migration(7, schema_steps(7)),
    # 8: rooms and patients shared with other therapists (server.access).
    Migration(8, schema_steps(8)),
    # 9: each trial's haptic channel ("gain" schedule or "passivity" layer) and whether its state
    # stream ran the perceptual deadband. Every trial recorded before ran the gain schedule
    # without a deadband, which the columns' defaults say.
    Migration(9, schema_steps(9)),
    # 10 (issue 18): the physiological recordings uploaded per (trial, slot). Trials recorded
    # before have none, which is what an empty table says.
    Migration(10, schema_steps(10)),
]


def column_sql(backend: Backend, column: Column) -> str:
    """One column's definition; only its type (and the insertion-order column) is dialect."""
    parts = [column.name, backend.type_sql(column)]
    if column.primary_key:
        parts.append("PRIMARY KEY")
    elif not column.null:
        parts.append("NOT NULL")
    if column.unique:
        parts.append("UNIQUE")
    if column.default is not None:
        parts.append(f"DEFAULT {column.default}")
    if column.references is not None:
        parts.append(f"REFERENCES {column.references}")
    if column.on_delete is not None:
        parts.append(f"ON DELETE {column.on_delete}")
    if column.check is not None:
        parts.append(f"CHECK ({column.check})")
    return " ".join(parts)


def statements(backend: Backend, step: Step) -> list[str]:
    """A step as the statements this backend executes."""
    match step:
        case CreateTable(table=t, version=version):
            lines = [column_sql(backend, c) for c in t.columns if c.since <= version]
            extra = backend.insertion_order_column() if t.insertion_order else None
            if extra is not None:
                lines.append(extra)
            if t.primary_key:
                lines.append(f"PRIMARY KEY ({', '.join(t.primary_key)})")
            lines += [f"UNIQUE ({', '.join(u)})" for u in t.unique]
            body = ",\n    ".join(lines)
            return [f"CREATE TABLE {t.name} (\n    {body}\n)"]
        case AddColumn(table=name, column=c):
            return [f"ALTER TABLE {name} ADD COLUMN {column_sql(backend, c)}"]
        case CreateIndex(table=name, index=i):
            kind = "UNIQUE INDEX" if i.unique else "INDEX"
            return [f"CREATE {kind} {i.name} ON {name}({', '.join(i.columns)})"]
        case Sql():
            return backend.split_script(step.script(backend.dialect))


def check_migrations(migrations: Sequence[Migration]) -> None:
    versions = [m.version for m in migrations]
    if versions != list(range(1, len(versions) + 1)):
        raise RecordsError(f"MIGRATIONS must be numbered 1, 2, 3, ... in order, got {versions}")


def migrate(backend: Backend) -> None:
    """Bring the backend's database to the latest version of MIGRATIONS (see the module doc)."""
    history = list(MIGRATIONS)  # read at call time, so tests can patch the module's list
    check_migrations(history)
    latest = history[-1].version if history else 0
    while True:
        with backend.migration() as tx:
            tx.execute(VERSION_TABLE)
            row = tx.execute("SELECT version FROM schema_version WHERE id = 1").fetchone()
            current = 0 if row is None else int(row[0])
            if current > latest:
                raise RecordsError(
                    f"records database {backend.where} has schema version {current}, but this "
                    f"HaptiNet knows versions up to {latest}; upgrade HaptiNet to open it "
                    "(its contents were left as they are)"
                )
            if current == latest:
                return
            migration = history[current]  # numbered 1.. so index = version - 1
            try:
                for step in migration.steps:
                    for statement in statements(backend, step):
                        tx.execute(statement)
            except backend.error as e:
                raise RecordsError(
                    f"migrating {backend.where} to schema version {migration.version} failed: "
                    f"{backend.migration_error(e)}; the database is left at version {current}"
                ) from e
            backend.verify_migration(tx, migration.version)
            upsert(tx, "schema_version", "id", {"id": 1, "version": migration.version})
