"""PgStore: the records contract of server.records.Store, on a private PostgreSQL.

The behavioural tests of tests/server/test_records.py that take a ``store`` run here again, with
this module's ``store`` fixture (a PgStore in a schema of its own); the SQLite-file tests have
PostgreSQL counterparts below; and one scenario run on both backends must give identical
records and byte-identical CSV. The two backends' schemas are compared in
test_pg_records_schema.py.
"""

from __future__ import annotations

import inspect
import math
import threading
from collections.abc import Iterator
from typing import Any

import pytest

from tests.server.cluster import require_modules

require_modules("psycopg")

import psycopg  # noqa: E402 (after the dependency check)

from server import records  # noqa: E402
from server.cluster.pg_records import PgStore  # noqa: E402
from server.records import FrameRow, RecordsError, Store, migrations  # noqa: E402
from server.records import schema as rs  # noqa: E402
from server.records.migrations import AddColumn, CreateIndex, Migration, Sql  # noqa: E402
from tests.server import test_records as contract  # noqa: E402
from tests.server.cluster.services import PostgresService  # noqa: E402
from tests.server.test_records import _h, _log_rows, _room, _start, _token_row  # noqa: E402

NEXT = records.SCHEMA_VERSION + 1


@pytest.fixture
def store(pg: PostgresService, schema: str) -> Iterator[Store]:
    s = PgStore(pg.dsn, schema=schema)
    yield s
    s.close()


def _raw(pg: PostgresService, schema: str) -> psycopg.Connection[Any]:
    conn = psycopg.connect(pg.dsn, autocommit=True)
    conn.execute(f"SET search_path TO {schema}")
    return conn


# --- Store's own behavioural tests, run on a PgStore --------------------------------------------

# Every test of test_records.py that takes the ``store`` fixture is the Store contract: bound here,
# pytest runs it again with this module's ``store``, a PgStore. Picked up by signature, so a test
# added there later runs on PostgreSQL too. (Those on a SQLite file have counterparts below.)
_CONTRACT = sorted(
    name
    for name, fn in vars(contract).items()
    if name.startswith("test_") and callable(fn) and "store" in inspect.signature(fn).parameters
)
globals().update({name: getattr(contract, name) for name in _CONTRACT})


def test_the_contract_tests_are_picked_up() -> None:
    assert len(_CONTRACT) >= 20
    assert "test_trial_csv_round_trips_exactly" in _CONTRACT


# --- the database: schema versions and migrations -----------------------------------------------


def test_new_database_is_at_the_latest_schema_version(pg: PostgresService, schema: str) -> None:
    with PgStore(pg.dsn, schema=schema) as s:
        assert s.schema_version == records.SCHEMA_VERSION
    with _raw(pg, schema) as raw:
        assert raw.execute("SELECT version FROM schema_version").fetchall() == [
            (records.SCHEMA_VERSION,)
        ]
    # Opening again changes nothing.
    with PgStore(pg.dsn, schema=schema) as s:
        assert s.schema_version == records.SCHEMA_VERSION


def _columns(pg: PostgresService, schema: str, table: str) -> list[str]:
    with _raw(pg, schema) as raw:
        rows = raw.execute(
            "SELECT column_name FROM information_schema.columns"
            " WHERE table_schema = %s AND table_name = %s",
            (schema, table),
        ).fetchall()
    return [r[0] for r in rows]


def test_old_database_is_upgraded_in_place(
    pg: PostgresService, schema: str, monkeypatch: pytest.MonkeyPatch
) -> None:
    with PgStore(pg.dsn, schema=schema) as s:
        s.add_patient("P01", None, "left hemiparesis", 1.0)
    # The same steps as the SQLite test's: one history for both backends.
    site = rs.Column("site", rs.TEXT, default="'unknown'", since=NEXT)
    v_next = Migration(
        NEXT,
        (
            AddColumn("patients", site),
            CreateIndex("patients", rs.Index("patients_site", ("site",))),
        ),
    )
    monkeypatch.setattr(migrations, "MIGRATIONS", [*migrations.MIGRATIONS, v_next])
    with PgStore(pg.dsn, schema=schema) as s:
        assert s.schema_version == NEXT
        patient = s.patient("P01")
        assert patient is not None and patient.notes == "left hemiparesis"
    assert "site" in _columns(pg, schema, "patients")
    with PgStore(pg.dsn, schema=schema) as s:  # not applied twice (duplicate column)
        assert s.schema_version == NEXT


def test_a_migration_may_hold_dollar_quoted_bodies(
    pg: PostgresService, schema: str, monkeypatch: pytest.MonkeyPatch
) -> None:
    postgresql = """
        CREATE TABLE scratch_notes (id BIGSERIAL PRIMARY KEY, note TEXT NOT NULL);
        INSERT INTO scratch_notes (note) VALUES ('semi;colon');
        CREATE FUNCTION patients_notes_trigger() RETURNS trigger AS $$
        BEGIN
            INSERT INTO scratch_notes (note) VALUES ('new;' || NEW.code);
            RETURN NEW;
        END;
        $$ LANGUAGE plpgsql;
        CREATE TRIGGER patients_notes_trigger AFTER INSERT ON patients
            FOR EACH ROW EXECUTE FUNCTION patients_notes_trigger();
    """
    step = Sql(sqlite="-- tests/server/test_records.py has it", postgresql=postgresql)
    monkeypatch.setattr(
        migrations, "MIGRATIONS", [*migrations.MIGRATIONS, Migration(NEXT, (step,))]
    )
    with PgStore(pg.dsn, schema=schema) as s:
        s.add_patient("P07", None, "", 1.0)
    with _raw(pg, schema) as raw:
        assert raw.execute("SELECT note FROM scratch_notes ORDER BY id").fetchall() == [
            ("semi;colon",),
            ("new;P07",),
        ]


def test_failed_migration_is_rolled_back(
    pg: PostgresService, schema: str, monkeypatch: pytest.MonkeyPatch
) -> None:
    PgStore(pg.dsn, schema=schema).close()
    bad = "ALTER TABLE patients ADD COLUMN site TEXT; SELECT * FROM no_such_table;"
    step = Sql(sqlite=bad, postgresql=bad)
    monkeypatch.setattr(
        migrations, "MIGRATIONS", [*migrations.MIGRATIONS, Migration(NEXT, (step,))]
    )
    with pytest.raises(
        RecordsError, match=rf"schema version {NEXT} failed.*left at version {NEXT - 1}"
    ):
        PgStore(pg.dsn, schema=schema)
    assert "site" not in _columns(pg, schema, "patients")
    with _raw(pg, schema) as raw:
        assert raw.execute("SELECT version FROM schema_version").fetchall() == [(NEXT - 1,)]


def test_database_newer_than_the_code_is_refused(pg: PostgresService, schema: str) -> None:
    PgStore(pg.dsn, schema=schema).close()
    with _raw(pg, schema) as raw:
        raw.execute("UPDATE schema_version SET version = 99")
    with pytest.raises(
        RecordsError, match=rf"schema version 99.*up to {records.SCHEMA_VERSION}; upgrade HaptiNet"
    ):
        PgStore(pg.dsn, schema=schema)
    with _raw(pg, schema) as raw:
        assert raw.execute("SELECT version FROM schema_version").fetchall() == [(99,)]


def test_unreachable_database_is_a_records_error(pg: PostgresService) -> None:
    with pytest.raises(RecordsError, match="cannot open records database"):
        PgStore(f"postgresql://{pg.user}@127.0.0.1:1/{pg.dbname}", connect_timeout_s=2)
    with pytest.raises(RecordsError, match="lowercase SQL identifier"):
        PgStore(pg.dsn, schema="Robert'); DROP TABLE patients;--")


def test_closed_store_refuses_calls(pg: PostgresService, schema: str) -> None:
    s = PgStore(pg.dsn, schema=schema)
    s.close()
    s.close()
    with pytest.raises(RecordsError, match="closed"):
        s.list_patients()


def test_usable_from_a_worker_thread(store: Store) -> None:
    errors: list[BaseException] = []

    def work() -> None:
        try:
            store.add_patient("P01", None, "", 1.0)
        except BaseException as e:
            errors.append(e)

    worker = threading.Thread(target=work)
    worker.start()
    worker.join()
    assert errors == []
    assert store.patient("P01") is not None


def test_log_written_while_running_survives_close_and_reopen(
    pg: PostgresService, schema: str
) -> None:
    s = PgStore(pg.dsn, schema=schema)
    _room(s)
    trial = _start(s)
    first, second = _log_rows(300), _log_rows(300, start_seq=300)
    frames = [
        FrameRow(k / 100, 0.3 * math.sin(k / 50), 0.1 + k / 7e3, k // 90, k // 80)
        for k in range(200)
    ]
    s.append_log(trial.id, first)
    s.append_frames(trial.id, frames)
    s.append_log(trial.id, second)
    s.close()  # as a crash would: no finish_trial
    with PgStore(pg.dsn, schema=schema) as s:
        again = s.trial(trial.id)
        assert again is not None and again.status == "running" and again.ended_s is None
        assert s.trial_log(trial.id) == first + second
        assert s.trial_frames(trial.id) == frames
        assert s.abort_unfinished(99.0) == [trial.id]
        aborted = s.trial(trial.id)
        assert aborted is not None and aborted.status == "aborted" and aborted.ended_s == 99.0


def test_a_lost_connection_is_reopened(pg: PostgresService, schema: str) -> None:
    with PgStore(pg.dsn, schema=schema) as s:
        s.add_patient("P01", None, "", 1.0)
        with psycopg.connect(pg.dsn, autocommit=True) as admin:
            admin.execute(
                "SELECT pg_terminate_backend(pid) FROM pg_stat_activity"
                " WHERE pid <> pg_backend_pid() AND datname = current_database()"
                " AND backend_type = 'client backend'"
            )
        # The first call after the loss fails as a database fault (not as bad input) ...
        with pytest.raises(psycopg.OperationalError):
            s.patient("P01")
        # ... and the next one reconnects.
        assert s.patient("P01") is not None


def test_two_nodes_share_the_records(pg: PostgresService, schema: str) -> None:
    with PgStore(pg.dsn, schema=schema) as a, PgStore(pg.dsn, schema=schema) as b:
        t = a.add_therapist("dr.ana", "scrypt$hash", 1.0)
        b.add_session(_h("s1"), t.id, 100.0)
        found = a.session(_h("s1"), 50.0)
        assert found is not None and found.username == "dr.ana"
        b.add_patient("P01", t.id, "", 2.0)
        with pytest.raises(RecordsError, match="already exists"):
            a.add_patient("P01", None, "", 3.0)
        a.add_room("r1", "room", {}, t.id, 4.0)
        b.add_token(_h("tok"), "r1", "viewer", -1, 100.0)
        tok = _token_row(a, _h("tok"))
        assert tok is not None and tok.room_id == "r1"


# --- one scenario on both backends: the same records, byte-identical CSV ------------------------


def _scenario(s: Store) -> dict[str, Any]:
    t = s.add_therapist("dr.ana", "scrypt$hash", 1.0)
    for code in ("P10", "P02", "p01", "P_3"):  # ordering is bytewise in both
        s.add_patient(code, t.id, f"notes of {code}", 2.0)
    s.add_room("r1", "room one", {"users": 3, "plan": [{"phase": "baseline"}]}, t.id, 3.0)
    s.add_room("r0", "room zero", {"users": 2}, None, 3.0)  # same time: insertion order breaks ties
    base: dict[str, Any] = {
        "resistance_n": 10.0,
        "predictor": "ilmp",
        "latency_profile": "intercity-ab",
        "seconds": 20.0,
        "trajectory": "multisine",
        "trajectory_seed": 2**40 + 7,
    }
    t1 = s.start_trial(
        "r1", 1, "solo", users=3, started_s=10.0, patients=["P10", None, "P02"],
        phase="baseline", **base,
    )  # fmt: skip
    s.append_log(t1.id, _log_rows(250))
    s.append_frames(t1.id, [FrameRow(k / 100, 0.1 / (k + 1), k / 3, k, k // 2) for k in range(50)])
    s.finish_trial(
        t1.id,
        30.0,
        "complete",
        {"score": 71.25, "caught": 3, "tracking_mae_cm": 1 / 3, "zeta": float("nan")},
        [{"applied_force_n": 5.1, "normalised_effort": math.inf}, {}, {"b_metric": -0.0}],
    )
    t2 = s.start_trial(
        "r1", 2, "haptic", users=3, started_s=40.0, patients=["P02", "P10"], phase="training",
        channel="passivity", deadband=True, **base,
    )  # fmt: skip
    s.append_log(t2.id, _log_rows(30, start_seq=5))
    s.finish_trial(t2.id, 41.5, "stopped", {"score": 12.0}, [{"applied_force_n": 1e-310}])
    t3 = s.start_trial("r0", 1, "visual", users=2, started_s=50.0, patients=["p01"], **base)
    s.add_questionnaire(
        "r1", "baseline", 0, {"engagement": 4, "haptic_realism": 2}, 31.0
    )  # fmt: skip
    s.add_questionnaire(
        "r1", "training", 1,
        {"engagement": 5, "haptic_realism": 4, "cooperation_difficulty": 1,
         "cooperation_realism": 3},
        42.0,
    )  # fmt: skip
    s.close_room("r0", 60.0)
    return {
        "patients": s.list_patients(),
        "rooms": s.list_rooms(),
        "open_rooms": s.list_rooms(include_closed=False),
        "trials": s.list_trials(),
        "trials_p10": s.list_trials(patient="P10"),
        "trials_r0": s.list_trials(room_id="r0"),
        "metrics": [s.trial_metrics(tr.id) for tr in (t1, t2, t3)],
        "log": s.trial_log(t1.id),
        "frames": s.trial_frames(t1.id),
        "trial_csv": [s.trial_csv(tr.id) for tr in (t1, t2, t3)],
        "patient_csv": [s.patient_csv(code) for code in ("P10", "P02", "p01", "P_3")],
        "questionnaires": s.questionnaires(),
        "questionnaires_p02": s.questionnaires(room_id="r1", patient="P02"),
        "aborted": s.abort_unfinished(70.0),
        "therapist_count": s.therapist_count(),
        "purged": s.purge_expired(1e12),
    }


def test_same_records_and_identical_csv_as_sqlite(store: Store) -> None:
    with Store(":memory:") as lite:
        expected = _scenario(lite)
    got = _scenario(store)
    for key, value in expected.items():
        assert got[key] == value, key
    # Not just equal values: the same bytes, and the same Python types in the records.
    assert "".join(got["patient_csv"]) == "".join(expected["patient_csv"])
    for got_t, expected_t in zip(got["trials"], expected["trials"], strict=True):
        assert [type(v) for v in vars(got_t).values()] == [
            type(v) for v in vars(expected_t).values()
        ]
    assert [(t.channel, t.deadband) for t in got["trials"]] == [
        ("gain", False),
        ("passivity", True),
        ("gain", False),
    ]


def test_a_version_3_database_gets_null_movement_metrics(
    pg: PostgresService, schema: str, monkeypatch: pytest.MonkeyPatch
) -> None:
    """The SQLite test's upgrade (tests/server/test_records.py), on PostgreSQL."""
    monkeypatch.setattr(migrations, "MIGRATIONS", migrations.MIGRATIONS[:3])
    with PgStore(pg.dsn, schema=schema) as s:
        assert s.schema_version == 3
        ids = contract._v3_trials(s)
    monkeypatch.undo()
    with PgStore(pg.dsn, schema=schema) as s:
        assert s.schema_version == records.SCHEMA_VERSION
        contract._check_v4_upgrade(s, ids)
    with _raw(pg, schema) as raw:
        row = raw.execute("SELECT COUNT(*) FROM metrics WHERE value IS NULL").fetchone()
    assert row is not None and row[0] == 2 * 7 + 6
