"""The one schema on both backends: the same tables, columns and indices in SQLite and PostgreSQL,
and in PostgreSQL the same database as the released scripts made (tests/server/records_legacy.py).

Everything is read back from the databases themselves (sqlite's PRAGMAs, PostgreSQL's
information_schema and catalogs), never from server.records.schema.
"""

from __future__ import annotations

from typing import Any

from tests.server.cluster import require_modules

require_modules("psycopg")

import psycopg  # noqa: E402 (after the dependency check)

from server.cluster.pg_records import PgStore  # noqa: E402
from server.records import SCHEMA_VERSION, Store, log_block  # noqa: E402
from tests.server import records_legacy as legacy  # noqa: E402
from tests.server.cluster.services import PostgresService  # noqa: E402
from tests.server.test_records import EXTREME_ROWS, _bits, _log_rows, _stored_log  # noqa: E402
from tests.server.test_records_schema import (  # noqa: E402
    V8_RECORDS,
    check_v9_upgrade,
    check_v10_upgrade,
)


def _raw(pg: PostgresService, schema: str) -> psycopg.Connection[Any]:
    conn = psycopg.connect(pg.dsn, autocommit=True)
    conn.execute(f"SET search_path TO {schema}")
    return conn


# A column as both backends can state it: its name, its kind of value, and whether it takes NULL.
Column = tuple[str, str, bool]
#: What each backend's declared types hold (PostgreSQL's are chosen to read back as SQLite's).
_SQLITE_KIND = {"INTEGER": "integer", "REAL": "float", "TEXT": "text", "BLOB": "bytes"}
_PG_KIND = {
    "bigint": "integer",
    "integer": "integer",
    "double precision": "float",
    "text": "text",
    "bytea": "bytes",
}
#: The one column only PostgreSQL has: the insertion order SQLite gets from rowid (list_rooms).
PG_ONLY = {"rooms": [("seq", "integer", False)]}


def _sqlite_schema() -> dict[str, list[Column]]:
    with Store(":memory:") as s, s._tx() as c:
        tables = [
            r[0]
            for r in c.execute(
                "SELECT name FROM sqlite_master WHERE type = 'table'"
                " AND name NOT LIKE 'sqlite_%' ORDER BY name"
            )
        ]
        # PRAGMA table_info: (cid, name, type, notnull, default, pk). A primary key column is
        # NOT NULL in PostgreSQL whatever it says; SQLite's notnull flag leaves it out.
        return {
            t: [
                (name, _SQLITE_KIND[decl], not notnull and not pk)
                for _cid, name, decl, notnull, _default, pk in c.execute(
                    f"PRAGMA table_info({t})"
                ).fetchall()
            ]
            for t in tables
        }


def _pg_schema(pg: PostgresService, schema: str) -> dict[str, list[Column]]:
    PgStore(pg.dsn, schema=schema).close()
    with _raw(pg, schema) as raw:
        rows = raw.execute(
            "SELECT table_name, column_name, data_type, is_nullable"
            " FROM information_schema.columns WHERE table_schema = %s"
            " ORDER BY table_name, ordinal_position",
            (schema,),
        ).fetchall()
    out: dict[str, list[Column]] = {}
    for table, name, data_type, nullable in rows:
        out.setdefault(table, []).append((name, _PG_KIND[data_type], nullable == "YES"))
    return out


def test_both_backends_create_the_same_tables_and_columns(pg: PostgresService, schema: str) -> None:
    lite = _sqlite_schema()
    got = _pg_schema(pg, schema)
    # The migration histories ran in full on both (a table a migration forgot would show here).
    assert "questionnaires" in lite and "phase" in [c[0] for c in lite["trials"]]
    assert lite["trial_log_blocks"][-1] == ("data", "bytes", False)
    expected = {t: cols + PG_ONLY.get(t, []) for t, cols in lite.items()}
    assert sorted(got) == sorted(expected)
    for table, columns in expected.items():
        assert got[table] == columns, table


def _sqlite_indexes() -> dict[str, list[tuple[str, tuple[str, ...]]]]:
    """The indices CREATE INDEX made (origin 'c'), per table, with their columns."""
    with Store(":memory:") as s, s._tx() as c:
        tables = [r[0] for r in c.execute("SELECT name FROM sqlite_master WHERE type = 'table'")]
        return {
            t: sorted(
                (name, tuple(r[2] for r in c.execute(f"PRAGMA index_info({name})")))
                for _seq, name, _unique, origin, _partial in c.execute(f"PRAGMA index_list({t})")
                if origin == "c"
            )
            for t in tables
        }


def _pg_indexes(pg: PostgresService, schema: str) -> dict[str, list[tuple[str, tuple[str, ...]]]]:
    """The indices not backing a primary key or UNIQUE constraint, per table, with columns."""
    PgStore(pg.dsn, schema=schema).close()
    with _raw(pg, schema) as raw:
        rows = raw.execute(
            "SELECT t.relname, i.relname, array_agg(a.attname ORDER BY k.n)"
            " FROM pg_index x JOIN pg_class i ON i.oid = x.indexrelid"
            " JOIN pg_class t ON t.oid = x.indrelid"
            " JOIN pg_namespace ns ON ns.oid = t.relnamespace"
            " CROSS JOIN LATERAL unnest(x.indkey) WITH ORDINALITY AS k(attnum, n)"
            " JOIN pg_attribute a ON a.attrelid = t.oid AND a.attnum = k.attnum"
            " WHERE ns.nspname = %s"
            " AND NOT EXISTS (SELECT 1 FROM pg_constraint c WHERE c.conindid = i.oid)"
            " GROUP BY t.relname, i.relname",
            (schema,),
        ).fetchall()
    out: dict[str, list[tuple[str, tuple[str, ...]]]] = {}
    for table, name, columns in rows:
        out.setdefault(table, []).append((name, tuple(columns)))
    return {t: sorted(v) for t, v in out.items()}


def test_both_backends_create_the_same_indexes(pg: PostgresService, schema: str) -> None:
    lite = _sqlite_indexes()
    assert lite["trial_log"] == [("trial_log_trial", ("trial_id",))]
    assert lite["trial_log_blocks"] == [("trial_log_blocks_trial", ("trial_id",))]
    got = _pg_indexes(pg, schema)
    assert got == {t: idx for t, idx in lite.items() if idx}


# --- the same database as the released PostgreSQL scripts made -----------------------------------


def _pg_structure(pg: PostgresService, schema: str) -> dict[str, list[tuple[Any, ...]]]:
    """Columns (type, collation, NULL, default, identity), constraints and indices of a schema,
    with the schema's name taken out so two schemas compare."""
    with _raw(pg, schema) as raw:
        columns = raw.execute(
            "SELECT table_name, ordinal_position, column_name, data_type, collation_name,"
            " is_nullable, column_default, is_identity, identity_generation"
            " FROM information_schema.columns WHERE table_schema = %s"
            " ORDER BY table_name, ordinal_position",
            (schema,),
        ).fetchall()
        constraints = raw.execute(
            "SELECT t.relname, c.conname, pg_get_constraintdef(c.oid) FROM pg_constraint c"
            " JOIN pg_class t ON t.oid = c.conrelid JOIN pg_namespace ns ON ns.oid = c.connamespace"
            " WHERE ns.nspname = %s ORDER BY 1, 2",
            (schema,),
        ).fetchall()
        indexes = raw.execute(
            "SELECT tablename, indexname, replace(indexdef, %s, 'S.') FROM pg_indexes"
            " WHERE schemaname = %s ORDER BY 1, 2",
            (f"{schema}.", schema),
        ).fetchall()
    return {"columns": columns, "constraints": constraints, "indexes": indexes}


#: Every released script, in order (version 4 has none: it changed data only).
#: Every released script, in order (version 4's a no-op: it changed data only).
RELEASED = tuple(getattr(legacy, f"PG_V{v}") for v in range(1, SCHEMA_VERSION + 1))


def _legacy_schema(pg: PostgresService, schema: str, *scripts: str) -> None:
    with _raw(pg, "public") as raw:
        raw.execute(f"CREATE SCHEMA {schema}")
    with _raw(pg, schema) as raw:
        raw.execute(
            "CREATE TABLE IF NOT EXISTS schema_version ("
            " id INTEGER PRIMARY KEY CHECK (id = 1), version INTEGER NOT NULL)"
        )
        for script in scripts:
            raw.execute(script)
        raw.execute("INSERT INTO schema_version VALUES (1, %s)", (len(scripts),))


def test_a_new_database_has_the_released_schema(pg: PostgresService, schema: str) -> None:
    released = f"{schema}_released"
    _legacy_schema(pg, released, *RELEASED)
    expected = _pg_structure(pg, released)
    PgStore(pg.dsn, schema=schema).close()
    got = _pg_structure(pg, schema)
    # The released scripts ran: 118 columns in 19 tables (v7: the accounts' role, the audit
    # log's 8; v8: the two share tables' 2 each; v9: the trials' channel and deadband; v10: the
    # physiological recordings' 9), the v2 index among the indices, the v5 table's checks among
    # the constraints.
    assert len(expected["columns"]) == 118
    assert ("trial_log_blocks", "CHECK ((length(data) = (88 * n_rows)))") in [
        (t, definition) for t, _name, definition in expected["constraints"]
    ]
    assert "questionnaires_room" in [name for _t, name, _def in expected["indexes"]]
    for key, value in expected.items():
        assert got[key] == value, key


def test_a_version_1_database_is_upgraded_as_before(pg: PostgresService, schema: str) -> None:
    _legacy_schema(pg, schema, legacy.PG_V1)
    with _raw(pg, schema) as raw:
        raw.execute("INSERT INTO rooms VALUES ('r1', 'room', '{}', NULL, 1.0, NULL)")
        raw.execute(
            "INSERT INTO trials VALUES (1, 'r1', 1, 'solo', 10.0, 'cvmp', '0ms', 1, 20.0,"
            " 'multisine', 7, 2.0, NULL, 'running')"
        )
    with PgStore(pg.dsn, schema=schema) as s:
        assert s.schema_version == SCHEMA_VERSION
        trial = s.trial(1)
        assert trial is not None and trial.phase == "training"
    released = f"{schema}_released"
    _legacy_schema(pg, released, *RELEASED)
    assert _pg_structure(pg, schema) == _pg_structure(pg, released)


def test_a_log_written_before_version_5_reads_back_first_then_its_blocks(
    pg: PostgresService, schema: str
) -> None:
    """The SQLite test's legacy log (tests/server/test_records_schema.py), on PostgreSQL."""
    _legacy_schema(pg, schema, legacy.PG_V1, legacy.PG_V2, legacy.PG_V3)
    old = _log_rows(250)
    with _raw(pg, schema) as raw:
        raw.execute("INSERT INTO rooms VALUES ('r1', 'room', '{}', NULL, 1.0, NULL)")
        raw.execute(
            "INSERT INTO trials (id, room_id, number, condition, resistance_n, predictor,"
            " latency_profile, users, seconds, trajectory, trajectory_seed, started_s, status)"
            " VALUES (1, 'r1', 1, 'haptic', 10.0, 'cvmp', '0ms', 3, 20.0, 'multisine', 7, 2.0,"
            " 'running')"
        )
        raw.cursor().executemany(
            "INSERT INTO trial_log (trial_id, slot, seq, t_s, game_t_s, rx_s, x_m, v_m_s,"
            " box_x_m, box_v_m_s, force_n, flags) VALUES"
            " (%s, %s, %s, %s, %s, %s, %s, %s, %s, %s, %s, %s)",
            [(1, *row) for row in old],
        )
    with PgStore(pg.dsn, schema=schema) as s:
        assert s.schema_version == SCHEMA_VERSION
        assert _bits(s.trial_log(1)) == _bits(old)
        new = _log_rows(60, start_seq=250)
        s.append_log(1, new)
        s.append_log(1, EXTREME_ROWS)
        assert _stored_log(s, 1) == ([(60, 60 * 88), (2, 2 * 88)], 250)
        assert _bits(s.trial_log(1)) == _bits(old + new + EXTREME_ROWS)


def test_a_version_5_database_gets_the_progress_of_its_rooms_and_trials_from_then_on(
    pg: PostgresService, schema: str
) -> None:
    """The SQLite test's version-5 file (tests/server/test_records_schema.py), on PostgreSQL."""
    _legacy_schema(pg, schema, *RELEASED[:5])
    rows = _log_rows(90)
    with _raw(pg, schema) as raw:
        raw.execute("INSERT INTO rooms VALUES ('r1', 'room', '{}', NULL, 1.0, NULL)")
        raw.execute(
            "INSERT INTO trials (id, room_id, number, condition, resistance_n, predictor,"
            " latency_profile, users, seconds, trajectory, trajectory_seed, started_s, status)"
            " VALUES (1, 'r1', 1, 'haptic', 10.0, 'cvmp', '0ms', 3, 20.0, 'multisine', 7, 2.0,"
            " 'running')"
        )
        raw.execute(
            "INSERT INTO trial_log_blocks (trial_id, n_rows, data) VALUES (1, %s, %s)",
            (len(rows), log_block.encode(rows)),
        )
    with PgStore(pg.dsn, schema=schema) as s:
        assert s.schema_version == SCHEMA_VERSION >= 6
        assert s.open_rooms(5.0) == []
        assert s.abort_unfinished(30.0) == [1]
        ended = s.trial(1)
        assert ended is not None and (ended.status, ended.ended_s) == ("aborted", 30.0)
        assert _bits(s.trial_log(1)) == _bits(rows)
        s.save_progress("r1", 1, {"index": 0}, 31.0)
        [again] = s.open_rooms(31.0)
        assert (again.room.id, again.trials_done, again.plan) == ("r1", 1, {"index": 0})


def test_a_version_8_database_reads_its_trials_as_gain_without_deadband(
    pg: PostgresService, schema: str
) -> None:
    """The SQLite test's version-8 file (tests/server/test_records_schema.py), on PostgreSQL."""
    _legacy_schema(pg, schema, *RELEASED[:8])
    with _raw(pg, schema) as raw:
        for statement in V8_RECORDS:
            raw.execute(statement)
    with PgStore(pg.dsn, schema=schema) as s:
        check_v9_upgrade(s)


def test_a_version_9_database_gets_physiological_recordings(
    pg: PostgresService, schema: str
) -> None:
    """The SQLite test's version-9 file (tests/server/test_records_schema.py), on PostgreSQL."""
    _legacy_schema(pg, schema, *RELEASED[:9])
    with _raw(pg, schema) as raw:
        for statement in V8_RECORDS:
            raw.execute(statement)
    with PgStore(pg.dsn, schema=schema) as s:
        check_v10_upgrade(s)
