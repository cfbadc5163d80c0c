"""The server's records in PostgreSQL: :class:`PgStore`, server.records.Store on PostgreSQL.

Several server processes (nodes) can share one PostgreSQL database, where SQLite would have been
one file on one machine. PgStore *is* a Store: every method, its validation, its SQL, its
messages and its CSV formatting are Store's own code, and the schema and its migration history
are server.records' one definition. This module is only the PostgreSQL side of the backend
protocol (server.records.backend): a psycopg 3 connection (synchronous: the server calls the
records from one worker thread), ``%s`` placeholders, the type mapping, ``RETURNING id``, and an
identity column ``rooms.seq`` for the insertion order SQLite keeps as ``rowid`` (list_rooms).

Types are chosen so values read back exactly as from SQLite: DOUBLE PRECISION for SQLite REAL
(PostgreSQL's REAL is 4 bytes), BIGINT for INTEGER, BYTEA for BLOB (the trial log's blocks), and
``COLLATE "C"`` on text so ORDER BY code or metric name sorts bytewise like SQLite's BINARY
collation, whatever the database's locale.
Hence trial_csv and patient_csv are byte-identical to Store's for the same records.

Errors keep Store's split: RecordsError for what the caller got wrong (including PostgreSQL's
integrity and data errors, the backstop for what the checks miss), ``psycopg.Error`` for faults of
the database itself (connection lost, disk full). A lost connection is re-opened on the next call.

Transactions: writes run at READ COMMITTED, where Store's check-then-insert has the unique
constraints as its backstop against another node racing it; reads run at REPEATABLE READ, READ
ONLY, so a method's several SELECTs see one snapshot (as one SQLite read transaction does).
"""

from __future__ import annotations

import re
import threading
from collections.abc import Iterator, Sequence
from contextlib import contextmanager, suppress
from typing import Any

import psycopg
from psycopg import sql

from server.records import RecordsError, Store
from server.records.backend import Cursor, Tx
from server.records.model import RecordsConflict
from server.records.schema import Column, ColumnType

__all__ = ["PgStore", "PostgresBackend"]

_SCHEMA_RE = re.compile(r"[a-z_][a-z0-9_]{0,62}")
_TYPES = {
    ColumnType.INTEGER: "BIGINT",
    ColumnType.REAL: "DOUBLE PRECISION",
    ColumnType.TEXT: 'TEXT COLLATE "C"',
    ColumnType.BLOB: "BYTEA",
}


def _params(params: Sequence[object]) -> list[object]:
    # SQLite stores -0.0 as 0.0 (it keeps a REAL that is a whole number as an integer); do the
    # same so both backends read back, and export, the same values.
    return [0.0 if type(p) is float and p == 0.0 else p for p in params]


class PgTx:
    """A transaction on the psycopg connection, in PostgreSQL's placeholder style."""

    __slots__ = ("_conn",)
    placeholder = "%s"
    insertion_order = "seq"

    def __init__(self, conn: psycopg.Connection[Any]) -> None:
        self._conn = conn

    def execute(self, statement: str, params: Sequence[object] = ()) -> Cursor:
        cur = self._conn.cursor()
        cur.execute(statement, _params(params))
        return cur

    def executemany(self, statement: str, rows: Sequence[Sequence[object]]) -> None:
        values = [_params(p) for p in rows]
        if values:  # psycopg has nothing to send for no rows; sqlite3 does nothing either
            self._conn.cursor().executemany(statement, values)

    def insert_returning_id(self, statement: str, params: Sequence[object]) -> int:
        row = self.execute(f"{statement} RETURNING id", params).fetchone()
        return int(row[0])


class PostgresBackend:
    """The records' backend on one PostgreSQL database (optionally in a schema of its own)."""

    dialect = "postgresql"
    error: type[Exception] = psycopg.Error

    def __init__(self, dsn: str, *, schema: str | None = None, connect_timeout_s: int = 10) -> None:
        if schema is not None and not _SCHEMA_RE.fullmatch(schema):
            raise RecordsError(f"schema {schema!r} must be a lowercase SQL identifier")
        self._dsn = dsn
        self._schema = schema
        self._connect_timeout_s = connect_timeout_s
        self._lock = threading.RLock()
        self.path = "PostgreSQL"  # for messages until connected (a DSN may hold a password)
        self._pg: psycopg.Connection[Any] | None = self._connect()

    @property
    def where(self) -> str:
        return self.path

    def _connect(self) -> psycopg.Connection[Any]:
        try:
            # autocommit: we issue BEGIN/COMMIT ourselves, one transaction per Store call.
            conn = psycopg.connect(
                self._dsn, autocommit=True, connect_timeout=self._connect_timeout_s
            )
        except psycopg.Error as e:
            raise RecordsError(f"cannot open records database {self.path}: {e}") from e
        try:
            # Where, for messages; never the DSN itself, which may hold a password.
            self.path = f"PostgreSQL {conn.info.host}:{conn.info.port}/{conn.info.dbname}"
            if self._schema is not None:
                conn.execute(
                    sql.SQL("CREATE SCHEMA IF NOT EXISTS {}").format(sql.Identifier(self._schema))
                )
                conn.execute(sql.SQL("SET search_path TO {}").format(sql.Identifier(self._schema)))
            # UTC and shortest-exact floats regardless of the server's defaults.
            conn.execute("SET TIME ZONE 'UTC'")
            conn.execute("SET extra_float_digits = 1")
        except BaseException:
            conn.close()
            raise
        return conn

    def _conn(self) -> psycopg.Connection[Any]:
        if self._pg is None:
            raise RecordsError("the records store is closed")
        return self._pg

    # --- the type mapping and the dialect's scripts ---------------------------------------------

    def type_sql(self, column: Column) -> str:
        if column.auto_id:
            return "BIGINT GENERATED BY DEFAULT AS IDENTITY"
        return _TYPES[column.type]

    def insertion_order_column(self) -> str | None:
        return "seq BIGINT GENERATED ALWAYS AS IDENTITY UNIQUE"

    def split_script(self, script: str) -> list[str]:
        # One execute() takes several statements when there are no parameters, so a script with
        # dollar-quoted bodies needs no splitting here.
        return [script]

    # --- opening and migrating ------------------------------------------------------------------

    @contextmanager
    def opening(self) -> Iterator[None]:
        try:
            yield
        except psycopg.Error as e:
            self.close()
            raise RecordsError(f"{self.path} is not a usable records database: {e}") from e
        except BaseException:
            self.close()
            raise

    @contextmanager
    def migration(self) -> Iterator[Tx]:
        conn = self._conn()
        conn.execute("BEGIN")
        try:
            # One opener migrates at a time (per schema); the others wait, then find the
            # version up to date. PostgreSQL DDL is transactional, so a failed step and its
            # version bump roll back together.
            conn.execute(
                "SELECT pg_advisory_xact_lock(hashtext('haptinet-records:' || current_schema()))"
            )
            yield PgTx(conn)
        except BaseException:
            _rollback(conn)
            raise
        conn.execute("COMMIT")

    def migration_error(self, error: Exception) -> str:
        # The first line only: PostgreSQL appends the statement and a caret.
        return str(error).splitlines()[0] if str(error) else type(error).__name__

    def verify_migration(self, tx: Tx, version: int) -> None:
        pass  # PostgreSQL checks references as each statement runs

    # --- a store call's transaction -------------------------------------------------------------

    @contextmanager
    def transaction(self, *, write: bool) -> Iterator[Tx]:
        with self._lock:
            conn = self._conn()
            if conn.closed or conn.broken:
                # The server restarted or the network dropped since the last call: reconnect
                # (the schema was migrated when the store opened).
                conn = self._pg = self._connect()
            conn.execute("BEGIN" if write else "BEGIN ISOLATION LEVEL REPEATABLE READ, READ ONLY")
            try:
                yield PgTx(conn)
            except (psycopg.errors.IntegrityError, psycopg.errors.DataError) as e:
                _rollback(conn)
                # The methods check their inputs first; this is the backstop for what they miss.
                # A unique key is a conflict (already recorded), as the methods' own check says.
                unique = isinstance(e, psycopg.errors.UniqueViolation)
                error = RecordsConflict if unique else RecordsError
                raise error(f"the records refused this change: {e}") from e
            except BaseException:
                _rollback(conn)
                raise
            else:
                conn.execute("COMMIT")

    def close(self) -> None:
        with self._lock:
            if self._pg is not None:
                self._pg.close()
                self._pg = None


class PgStore(Store):
    """The records in a PostgreSQL database, schema upgraded on open.

    ``dsn`` is a libpq connection string or URI (``postgresql://user@host:port/db``).
    ``schema`` (optional) keeps the tables in that PostgreSQL schema, created if missing: several
    deployments (or tests) can share one database.
    """

    def __init__(self, dsn: str, *, schema: str | None = None, connect_timeout_s: int = 10) -> None:
        super().__init__(PostgresBackend(dsn, schema=schema, connect_timeout_s=connect_timeout_s))


def _rollback(conn: psycopg.Connection[Any]) -> None:
    # After a lost connection there is nothing to roll back, and the original error matters.
    with suppress(psycopg.Error):
        if not conn.closed:
            conn.execute("ROLLBACK")
