"""What a database must provide for the records: the protocol SQLite and PostgreSQL implement.

The stores write their SQL once, in the dialect both databases share (standard joins, ``ON
CONFLICT ... DO UPDATE``, ``LIMIT``); what differs is asked of the backend, never patched into
the SQL text afterwards:

- the connection and its transactions (``transaction``, ``migration``, ``opening``, ``close``),
  with each database's integrity errors turned into RecordsError;
- the placeholder style (``Tx.placeholder``: sqlite3's ``?``, psycopg's ``%s``), which the stores
  compose their statements with;
- the type mapping (``type_sql``), and the insertion-order column SQLite has as ``rowid``;
- "insert returning id" (``Tx.insert_returning_id``: SQLite's ``lastrowid``, PostgreSQL's
  ``RETURNING id``);
- upsert: both dialects spell it ``ON CONFLICT (key) DO UPDATE``, so :func:`upsert` is one
  function over the protocol.
"""

from __future__ import annotations

from collections.abc import Iterator, Mapping, Sequence
from contextlib import AbstractContextManager
from typing import Any, Protocol

from server.records.schema import Column


class Cursor(Protocol):
    """The part of a DB-API cursor the stores use (sqlite3's and psycopg's both fit)."""

    @property
    def rowcount(self) -> int: ...

    def fetchone(self) -> Any: ...

    def fetchall(self) -> list[Any]: ...

    def __iter__(self) -> Iterator[Any]: ...


class Tx(Protocol):
    """One open transaction, as the stores' methods see it."""

    @property
    def placeholder(self) -> str:
        """The parameter marker statements are written with (``?`` or ``%s``)."""
        ...

    @property
    def insertion_order(self) -> str:
        """What to ORDER BY for insertion order in a table with ``insertion_order`` set."""
        ...

    def execute(self, statement: str, params: Sequence[object] = ()) -> Cursor: ...

    def executemany(self, statement: str, rows: Sequence[Sequence[object]]) -> None: ...

    def insert_returning_id(self, statement: str, params: Sequence[object]) -> int:
        """Run one ``INSERT`` into a table with an ``auto_id`` column; the new row's id."""
        ...


class Backend(Protocol):
    """One database the records live in: how to talk to it, and how its dialect differs."""

    #: "sqlite" or "postgresql": which script of a migration's raw-SQL step this one runs.
    dialect: str
    #: The exception type of the database's own faults, which propagate as they are.
    error: type[Exception]

    @property
    def where(self) -> str:
        """The database, for messages (never a password)."""
        ...

    def type_sql(self, column: Column) -> str:
        """The column's type as this database declares it (the type mapping)."""
        ...

    def insertion_order_column(self) -> str | None:
        """The column definition a table with ``insertion_order`` gets, or None if the database
        keeps insertion order by itself (SQLite's rowid)."""
        ...

    def split_script(self, script: str) -> list[str]:
        """A raw migration script as the statements to execute, in order."""
        ...

    def opening(self) -> AbstractContextManager[None]:
        """Around migrating at open: on a database fault it closes the connection and raises
        RecordsError ("not a usable records database"); on success it finishes the setup."""
        ...

    def migration(self) -> AbstractContextManager[Tx]:
        """One migration transaction, exclusive against other openers of the same database;
        committed if the block returns, rolled back (and the error re-raised) if it raises."""
        ...

    def migration_error(self, error: Exception) -> str:
        """Why a migration statement failed, in one line."""
        ...

    def verify_migration(self, tx: Tx, version: int) -> None:
        """Checks after a migration's steps, before its version is recorded (RecordsError)."""
        ...

    def transaction(self, *, write: bool) -> AbstractContextManager[Tx]:
        """One transaction for a store call (RecordsError if the store is closed)."""
        ...

    def close(self) -> None:
        """Close the connection; safe to call twice."""
        ...


def marks(tx: Tx, n: int) -> str:
    """``n`` comma-separated placeholders, for a VALUES list."""
    return ", ".join([tx.placeholder] * n)


def upsert(tx: Tx, table: str, key: str, values: Mapping[str, object]) -> None:
    """Insert a row, or update the one with the same ``key`` (both dialects' ON CONFLICT)."""
    columns = list(values)
    updates = ", ".join(f"{c} = excluded.{c}" for c in columns if c != key)
    tx.execute(
        f"INSERT INTO {table} ({', '.join(columns)}) VALUES ({marks(tx, len(columns))})"
        f" ON CONFLICT ({key}) DO UPDATE SET {updates}",
        list(values.values()),
    )
