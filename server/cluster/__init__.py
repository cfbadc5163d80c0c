"""Scale-out building blocks: several server processes share one room directory and one records
database.

- :mod:`server.cluster.directory`: the room directory and node presence in Redis
  (``redis.asyncio``).
- :mod:`server.cluster.pg_records`: :class:`~server.cluster.pg_records.PgStore`, the records of
  :class:`server.records.Store` in PostgreSQL (psycopg 3).

Nothing here is imported by the default, embedded server (one process, SQLite, no Redis): the
optional ``cluster`` extra (``pip install -e ".[cluster]"``) brings in redis-py and psycopg, and
this package imports neither at package level so ``import server.cluster`` stays free.
"""

from __future__ import annotations
