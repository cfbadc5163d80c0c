"""The one schema and migration history on SQLite: the same tables as the released scripts created.

Files written by earlier releases are on disk, so a new file must have exactly their tables,
columns, keys and indices, and a version-1 file must upgrade as it always did. The released
scripts are recorded in tests/server/records_legacy.py.
"""

from __future__ import annotations

import csv
import io
import sqlite3
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest

from server.config import RoomConfig
from server.records import PhysioRecording, RecordsError, Store, log_block, migrations, schema
from server.records.migrations import Migration, Sql
from server.records.sqlite import SqliteBackend
from tests.server import records_legacy as legacy
from tests.server.test_records import EXTREME_ROWS, _bits, _log_rows, _stored_log


def _structure(conn: sqlite3.Connection) -> dict[str, Any]:
    """Everything SQLite says about the tables: columns (type, NOT NULL, default, key), indices
    with their columns and uniqueness, foreign keys with their actions, and creation order."""
    tables = [
        r[0]
        for r in conn.execute(
            "SELECT name FROM sqlite_master WHERE type = 'table' AND name NOT LIKE 'sqlite_%'"
            " ORDER BY name"
        )
    ]
    out: dict[str, Any] = {
        "order": conn.execute(
            "SELECT type, name, tbl_name FROM sqlite_master ORDER BY rowid"
        ).fetchall()
    }
    for t in tables:
        out[t] = {
            "columns": conn.execute(f"PRAGMA table_info({t})").fetchall(),
            "indexes": [
                (name, unique, origin, conn.execute(f"PRAGMA index_info({name})").fetchall())
                for _seq, name, unique, origin, _partial in conn.execute(f"PRAGMA index_list({t})")
            ],
            "foreign_keys": conn.execute(f"PRAGMA foreign_key_list({t})").fetchall(),
        }
    return out


def _legacy_file(path: Path, *scripts: str) -> None:
    raw = sqlite3.connect(path)
    # The bookkeeping table first, as the released code created it before the first script.
    raw.execute(
        "CREATE TABLE IF NOT EXISTS schema_version ("
        " id INTEGER PRIMARY KEY CHECK (id = 1), version INTEGER NOT NULL)"
    )
    for script in scripts:
        raw.executescript(script)
    raw.execute("INSERT INTO schema_version (id, version) VALUES (1, ?)", (len(scripts),))
    raw.commit()
    raw.close()


def _store_structure(s: Store) -> dict[str, Any]:
    assert isinstance(s._backend, SqliteBackend) and s._backend.conn is not None
    return _structure(s._backend.conn)


#: Every released script, in order (version 4's a no-op: it changed data only).
RELEASED = tuple(getattr(legacy, f"SQLITE_V{v}") for v in range(1, migrations.SCHEMA_VERSION + 1))


def test_a_new_file_has_the_released_schema(tmp_path: Path) -> None:
    _legacy_file(tmp_path / "released.db", *RELEASED)
    raw = sqlite3.connect(tmp_path / "released.db")
    expected = _structure(raw)
    raw.close()
    with Store(tmp_path / "new.db") as s:
        got = _store_structure(s)
    assert "questionnaires" in expected and len(expected["trials"]["columns"]) == 18
    assert [c[1:3] for c in expected["trial_log_blocks"]["columns"]] == [
        ("id", "INTEGER"),
        ("trial_id", "INTEGER"),
        ("n_rows", "INTEGER"),
        ("data", "BLOB"),
    ]
    assert sorted(got) == sorted(expected)
    for key, value in expected.items():
        assert got[key] == value, key


def test_a_version_1_file_is_upgraded_as_before(tmp_path: Path) -> None:
    path = tmp_path / "v1.db"
    _legacy_file(path, legacy.SQLITE_V1)
    raw = sqlite3.connect(path)
    raw.execute("INSERT INTO rooms VALUES ('r1', 'room', '{}', NULL, 1.0, NULL)")
    raw.execute(
        "INSERT INTO trials VALUES (1, 'r1', 1, 'solo', 10.0, 'cvmp', '0ms', 1, 20.0,"
        " 'multisine', 7, 2.0, NULL, 'running')"
    )
    raw.commit()
    raw.close()
    with Store(path) as s:
        assert s.schema_version == migrations.SCHEMA_VERSION
        trial = s.trial(1)
        assert trial is not None and trial.phase == "training"  # the v2 column's default
        upgraded = _store_structure(s)
    _legacy_file(tmp_path / "released.db", *RELEASED)
    raw = sqlite3.connect(tmp_path / "released.db")
    released = _structure(raw)
    raw.close()
    for table in released:
        if table != "order":
            assert upgraded[table] == released[table], table


LEGACY_LOG = (
    "INSERT INTO trial_log (trial_id, slot, seq, t_s, game_t_s, rx_s, x_m, v_m_s, box_x_m,"
    " box_v_m_s, force_n, flags) VALUES (?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?)"
)


def test_a_log_written_before_version_5_reads_back_first_then_its_blocks(tmp_path: Path) -> None:
    # A version-3 file whose running trial has 250 rows in trial_log, one per packet, as the
    # released code wrote them; and a finished trial with 40.
    path = tmp_path / "v3.db"
    _legacy_file(path, legacy.SQLITE_V1, legacy.SQLITE_V2, legacy.SQLITE_V3)
    old, done = _log_rows(250), _log_rows(40, users=1)
    raw = sqlite3.connect(path)
    raw.execute("INSERT INTO rooms VALUES ('r1', 'room', '{}', NULL, 1.0, NULL)")
    for trial_id, users in ((1, 3), (2, 1)):
        raw.execute(
            "INSERT INTO trials VALUES (?, 'r1', ?, 'haptic', 10.0, 'cvmp', '0ms', ?, 20.0,"
            " 'multisine', 7, 2.0, NULL, 'running', 'training')",
            (trial_id, trial_id, users),
        )
    raw.executemany(LEGACY_LOG, [(1, *row) for row in old] + [(2, *row) for row in done])
    raw.commit()
    raw.close()
    with Store(path) as s:
        assert s.schema_version == migrations.SCHEMA_VERSION
        assert _bits(s.trial_log(1)) == _bits(old) and s.trial_log(2) == done
        # The trial goes on after the upgrade: its new batches are blocks, read after the rows.
        new = _log_rows(60, start_seq=250)
        s.append_log(1, new)
        s.append_log(1, EXTREME_ROWS)
        assert _stored_log(s, 1) == ([(60, 60 * 88), (2, 2 * 88)], 250)
        assert _bits(s.trial_log(1)) == _bits(old + new + EXTREME_ROWS)
        assert s.trial_log(2) == done  # the other trial's rows, untouched
        seqs = [int(row["seq"]) for row in csv.DictReader(io.StringIO(s.trial_csv(1)))]
        assert seqs == [row.seq for row in old + new + EXTREME_ROWS]


def test_a_version_5_file_gets_the_progress_of_its_rooms_and_trials_from_then_on(
    tmp_path: Path,
) -> None:
    # A file of the release before rooms survived a restart: a room with a trial running, its
    # log in blocks. Version 6 adds what reopening needs; what was recorded before has none of
    # it, so that room is not reopened and its trial is aborted when the server next starts.
    path = tmp_path / "v5.db"
    _legacy_file(path, *RELEASED[:5])
    rows = _log_rows(90)
    raw = sqlite3.connect(path)
    raw.execute("INSERT INTO rooms VALUES ('r1', 'room', '{}', NULL, 1.0, NULL)")
    raw.execute(
        "INSERT INTO trials VALUES (1, 'r1', 1, 'haptic', 10.0, 'cvmp', '0ms', 3, 20.0,"
        " 'multisine', 7, 2.0, NULL, 'running', 'training')"
    )
    raw.execute(
        "INSERT INTO trial_log_blocks (trial_id, n_rows, data) VALUES (1, ?, ?)",
        (len(rows), log_block.encode(rows)),
    )
    raw.commit()
    raw.close()
    with Store(path) as s:
        assert s.schema_version == migrations.SCHEMA_VERSION >= 6
        old = s.trial(1)
        assert old is not None and old.status == "running"
        assert s.open_rooms(5.0) == []  # no progress was saved for it
        assert s.abort_unfinished(30.0) == [1]  # never flushed (as far as v6 knows): at 30.0
        ended = s.trial(1)
        assert ended is not None and (ended.status, ended.ended_s) == ("aborted", 30.0)
        assert _bits(s.trial_log(1)) == _bits(rows)
        # From now on the room's progress is kept, and it is one to reopen.
        s.save_progress("r1", 1, {"index": 0}, 31.0)
        [again] = s.open_rooms(31.0)
        assert (again.room.id, again.trials_done, again.plan) == ("r1", 1, {"index": 0})


#: A version-8 database's records, as that release wrote them (trials without the v9 columns):
#: a room created before the room config had ``channel`` and ``deadband``, a patient, a finished
#: trial the patient sat in and a trial still running. Each statement runs in both dialects.
V8_RECORDS = (
    "INSERT INTO rooms (id, name, config, therapist_id, created_s, closed_s) VALUES"
    """ ('r1', 'room', '{"users": 2, "predictor": "cvmp", "latency": "100ms"}', NULL, 1.0, NULL)""",
    "INSERT INTO patients (code, therapist_id, notes, created_s) VALUES ('P01', NULL, '', 1.0)",
    # Numbered by the database (1, 2: the first rows of a new table, in both backends).
    "INSERT INTO trials (room_id, number, condition, resistance_n, predictor, latency_profile,"
    " users, seconds, trajectory, trajectory_seed, started_s, ended_s, status, phase, flushed_s)"
    " VALUES ('r1', 1, 'haptic', 10.0, 'cvmp', '100ms', 2, 20.0, 'multisine', 7, 2.0, 22.0,"
    " 'complete', 'training', 21.5),"
    " ('r1', 2, 'haptic', 10.0, 'cvmp', '100ms', 2, 20.0, 'multisine', 8, 30.0, NULL,"
    " 'running', 'training', NULL)",
    "INSERT INTO trial_patients (trial_id, slot, patient_id)"
    " SELECT t.id, 0, p.id FROM trials t CROSS JOIN patients p WHERE p.code = 'P01'",
)


def check_v9_upgrade(s: Store) -> None:
    """What a version-8 database holding V8_RECORDS reads as once upgraded: every old trial ran
    the gain schedule without a deadband (the columns' defaults), the room's config (stored
    without the new keys) loads with the same defaults, and new trials keep what they ran."""
    assert s.schema_version == migrations.SCHEMA_VERSION >= 9
    old = s.list_trials(room_id="r1")
    assert [(t.id, t.status, t.channel, t.deadband) for t in old] == [
        (1, "complete", "gain", False),
        (2, "running", "gain", False),
    ]
    assert all(type(t.deadband) is bool for t in old)
    room = s.room("r1")
    assert room is not None and "channel" not in room.config
    cfg = RoomConfig.from_json(room.config)
    assert (cfg.predictor, cfg.channel, cfg.deadband) == ("cvmp", "gain", False)
    # The running trial goes on as it was; the next one records what it runs.
    s.finish_trial(2, 50.0, "stopped", {"score": 3.0}, [])
    new = s.start_trial(
        "r1", 3, "haptic", 10.0, "cvmp", "100ms", 2, 20.0, "multisine", 9, 60.0, ["P01"],
        channel="passivity", deadband=True,
    )  # fmt: skip
    assert s.trial(new.id) == new and (new.channel, new.deadband) == ("passivity", True)
    rows = list(csv.DictReader(io.StringIO(s.patient_csv("P01"))))
    assert [(r["trial_id"], r["status"], r["channel"], r["deadband"]) for r in rows] == [
        ("1", "complete", "gain", "0"),
        ("2", "stopped", "gain", "0"),
        (str(new.id), "running", "passivity", "1"),
    ]
    # The database holds the deadband to 0 or 1 itself (the store refuses anything else first).
    with pytest.raises(RecordsError, match="refused"), s._tx(write=True) as c:
        c.execute("UPDATE trials SET deadband = 2 WHERE id = 1")


def test_a_version_8_file_reads_its_trials_as_gain_without_deadband(tmp_path: Path) -> None:
    path = tmp_path / "v8.db"
    _legacy_file(path, *RELEASED[:8])
    raw = sqlite3.connect(path)
    for statement in V8_RECORDS:
        raw.execute(statement)
    raw.commit()
    raw.close()
    with Store(path) as s:
        check_v9_upgrade(s)


def check_v10_upgrade(s: Store) -> None:
    """What a version-9 database holding V8_RECORDS reads as once upgraded to version 10: no
    trial has a physiological recording; one per (trial, slot) can be recorded, a second
    replaces it, and the database holds what the schema declares."""
    assert s.schema_version == migrations.SCHEMA_VERSION >= 10
    assert s.physio_recordings(1) == [] and s.physio_recordings(2) == []
    first = PhysioRecording(
        1, 1, "physio/r1/trial-1-terminal-1.xdf", "a" * 64, 1000, 5.0,
        [{"name": "emu-eeg-1", "type": "EEG", "samples": 10}], ["emu-emg-1"], {"emu-eeg-1": 3},
    )  # fmt: skip
    s.set_physio_recording(first)
    assert s.physio_recordings(1) == [first]
    again = PhysioRecording(1, 1, "physio/r1/trial-1-terminal-1.xdf", "b" * 64, 999, 6.0)
    s.set_physio_recording(again)
    assert s.physio_recordings(1) == [again]
    # Slot 1 of trial 1 has no patient; P01 sat in slot 0, so erasing P01 leaves this row.
    assert s.patient_physio_paths("P01") == []
    with pytest.raises(RecordsError, match="slots 0–1"):
        s.set_physio_recording(PhysioRecording(1, 2, "", "", 0, 1.0))
    with pytest.raises(RecordsError, match="unknown trial"):
        s.set_physio_recording(PhysioRecording(99, 0, "", "", 0, 1.0))
    with pytest.raises(RecordsError, match="refused"), s._tx(write=True) as c:
        c.execute("UPDATE physio_recordings SET bytes = -1")


def test_a_version_9_file_gets_physiological_recordings(tmp_path: Path) -> None:
    path = tmp_path / "v9.db"
    _legacy_file(path, *RELEASED[:9])
    raw = sqlite3.connect(path)
    for statement in V8_RECORDS:  # the v9 columns take their defaults
        raw.execute(statement)
    raw.commit()
    raw.close()
    with Store(path) as s:
        check_v10_upgrade(s)


@pytest.fixture
def store() -> Iterator[Store]:
    s = Store(":memory:")
    yield s
    s.close()


def test_the_database_enforces_what_the_schema_declares(store: Store) -> None:
    # The checks in Python come first; these are the backstops the schema itself declares.
    store.add_room("r1", "room", {}, None, 1.0)
    with store._tx(write=True) as c:
        p = c.placeholder
        insert = (
            "INSERT INTO questionnaires (room_id, phase, slot, engagement, haptic_realism,"
            f" created_s) VALUES ({p}, {p}, {p}, {p}, {p}, {p})"
        )
        c.execute(insert, ("r1", "training", 0, 5, 5, 1.0))
    with pytest.raises(RecordsError, match="refused"), store._tx(write=True) as c:
        c.execute(insert, ("r1", "training", 0, 6, 5, 1.0))  # CHECK 1–5
    with pytest.raises(RecordsError, match="refused"), store._tx(write=True) as c:
        c.execute(insert, ("r9", "training", 0, 5, 5, 1.0))  # REFERENCES rooms(id)
    with pytest.raises(RecordsError, match="refused"), store._tx(write=True) as c:
        c.execute(f"INSERT INTO patients (code, created_s) VALUES ({p}, {p})", ("P01", None))
    assert len(store.questionnaires()) == 1


def test_a_history_out_of_order_is_refused(monkeypatch: pytest.MonkeyPatch) -> None:
    n = len(migrations.MIGRATIONS)
    gap = Migration(n + 2, (Sql(sqlite="", postgresql=""),))
    monkeypatch.setattr(migrations, "MIGRATIONS", [*migrations.MIGRATIONS, gap])
    got = ", ".join(str(k) for k in [*range(1, n + 1), n + 2])
    with pytest.raises(RecordsError, match=rf"numbered 1, 2, 3, \.\.\. in order, got \[{got}\]"):
        Store(":memory:")


def test_an_incomplete_migration_script_is_refused(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    path = tmp_path / "r.db"
    Store(path).close()
    step = Sql(
        sqlite="CREATE TABLE scratch_notes (note TEXT); INSERT INTO scratch_notes VALUES ('open",
        postgresql="",
    )
    next_version = len(migrations.MIGRATIONS) + 1
    monkeypatch.setattr(
        migrations, "MIGRATIONS", [*migrations.MIGRATIONS, Migration(next_version, (step,))]
    )
    with pytest.raises(RecordsError, match="incomplete statement"):
        Store(path)
    raw = sqlite3.connect(path)
    assert (
        raw.execute("SELECT name FROM sqlite_master WHERE name = 'scratch_notes'").fetchall() == []
    )
    raw.close()


def test_each_table_grows_at_its_end() -> None:
    # A later version's column is added by ALTER TABLE ADD COLUMN, which appends it: declared
    # anywhere else, a new database's column order would differ from an upgraded one's.
    for t in schema.TABLES:
        versions = [c.since for c in t.columns]
        assert versions == sorted(versions) and versions[0] == t.since, t.name
        assert all(i.since >= t.since for i in t.indexes), t.name
    assert len(migrations.MIGRATIONS) == migrations.SCHEMA_VERSION
    assert max(c.since for t in schema.TABLES for c in t.columns) <= migrations.SCHEMA_VERSION
