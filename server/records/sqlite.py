"""The SQLite backend: one file in WAL mode (or ``":memory:"``), the records' default.

The 100 Hz trial log is appended while the trial runs, about once a second, each batch in its own
transaction: a crash loses at most the batch in flight, and readers (CSV export, the dashboard)
never block the writer (docs/design.md §8).

Threading: the server calls the records from a single worker thread, never from the event loop
(SQLite calls block). The connection is opened with ``check_same_thread=False`` for that reason,
and a lock serialises calls anyway so a stray call from another thread cannot interleave with a
transaction. Faults of the database itself (disk full, I/O errors) propagate as ``sqlite3.Error``
so they are not mistaken for bad input.
"""

from __future__ import annotations

import sqlite3
import threading
from collections.abc import Iterator, Sequence
from contextlib import contextmanager
from pathlib import Path

from server.records.backend import Cursor, Tx
from server.records.model import RecordsConflict, RecordsError
from server.records.schema import Column


class SqliteTx:
    """A transaction on the connection: sqlite3's own calls, with the dialect's answers."""

    __slots__ = ("_conn",)
    placeholder = "?"
    insertion_order = "rowid"

    def __init__(self, conn: sqlite3.Connection) -> None:
        self._conn = conn

    def execute(self, statement: str, params: Sequence[object] = ()) -> Cursor:
        return self._conn.execute(statement, params)

    def executemany(self, statement: str, rows: Sequence[Sequence[object]]) -> None:
        self._conn.executemany(statement, rows)

    def insert_returning_id(self, statement: str, params: Sequence[object]) -> int:
        return int(self._conn.execute(statement, params).lastrowid or 0)


def split_statements(script: str) -> list[str]:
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


class SqliteBackend:
    """The records in one SQLite file (parent directories created) or ``":memory:"``."""

    dialect = "sqlite"
    error: type[Exception] = sqlite3.Error

    def __init__(self, path: str | Path) -> None:
        self.path = str(path)
        self._lock = threading.RLock()
        self.conn: sqlite3.Connection | None = None
        if self.path != ":memory:":
            Path(self.path).parent.mkdir(parents=True, exist_ok=True)
        try:
            # isolation_level=None: we issue BEGIN/COMMIT ourselves, so each batch is exactly
            # one transaction and nothing is committed behind our back.
            self.conn = sqlite3.connect(
                self.path, check_same_thread=False, isolation_level=None, timeout=5.0
            )
        except sqlite3.Error as e:
            raise RecordsError(f"cannot open records database {self.path}: {e}") from e

    @property
    def where(self) -> str:
        return self.path

    def type_sql(self, column: Column) -> str:
        # INTEGER PRIMARY KEY is SQLite's alias of the rowid: numbered by the database itself.
        return column.type.value

    def insertion_order_column(self) -> str | None:
        return None  # every table has its rowid

    def split_script(self, script: str) -> list[str]:
        return split_statements(script)

    def _open_conn(self) -> sqlite3.Connection:
        if self.conn is None:
            raise RecordsError("the records store is closed")
        return self.conn

    @contextmanager
    def opening(self) -> Iterator[None]:
        conn = self._open_conn()
        try:
            # WAL: the writer appending trial logs and readers exporting CSV do not block each
            # other. synchronous=NORMAL is durable across a process crash and may lose only the
            # last commits on power loss, which "at most the last second" (docs/design.md §8)
            # allows.
            conn.execute("PRAGMA journal_mode=WAL")
            conn.execute("PRAGMA synchronous=NORMAL")
            # Migrations run with foreign keys off so a future table rebuild can drop and
            # re-create tables; the pragma is a no-op inside a transaction, hence here.
            conn.execute("PRAGMA foreign_keys=OFF")
            yield
            conn.execute("PRAGMA foreign_keys=ON")
        except sqlite3.DatabaseError as e:
            self.close()
            raise RecordsError(f"{self.path} is not a usable records database: {e}") from e
        except BaseException:
            self.close()
            raise

    @contextmanager
    def migration(self) -> Iterator[SqliteTx]:
        conn = self._open_conn()
        # IMMEDIATE takes the write lock before reading the version, so two processes opening
        # the same new file cannot both apply version 1.
        conn.execute("BEGIN IMMEDIATE")
        try:
            yield SqliteTx(conn)
        except BaseException:
            if conn.in_transaction:
                conn.execute("ROLLBACK")
            raise
        conn.execute("COMMIT")

    def migration_error(self, error: Exception) -> str:
        return str(error)

    def verify_migration(self, tx: Tx, version: int) -> None:
        broken = tx.execute("PRAGMA foreign_key_check").fetchall()
        if broken:
            raise RecordsError(
                f"migrating {self.path} to schema version {version} left {len(broken)} "
                f"broken references (first in table {broken[0][0]!r}); not applied"
            )

    @contextmanager
    def transaction(self, *, write: bool) -> Iterator[SqliteTx]:
        with self._lock:
            conn = self._open_conn()
            # IMMEDIATE for writes: take the write lock up front, so a check-then-insert inside
            # the block cannot race another process writing the same file.
            conn.execute("BEGIN IMMEDIATE" if write else "BEGIN")
            try:
                yield SqliteTx(conn)
            except sqlite3.IntegrityError as e:
                conn.execute("ROLLBACK")
                # The methods check their inputs first; this is the backstop for what they miss.
                # A unique key is a conflict (already recorded), as the methods' own check says.
                error = RecordsConflict if "UNIQUE constraint" in str(e) else RecordsError
                raise error(f"the records refused this change: {e}") from e
            except BaseException:
                conn.execute("ROLLBACK")
                raise
            else:
                conn.execute("COMMIT")

    def close(self) -> None:
        with self._lock:
            if self.conn is not None:
                self.conn.close()
                self.conn = None
