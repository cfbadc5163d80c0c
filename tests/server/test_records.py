"""The SQLite records: WAL, schema migrations, validation, trials written while they run, CSV."""

from __future__ import annotations

import csv
import dataclasses
import functools
import hashlib
import io
import math
import sqlite3
import struct
import sys
import threading
from collections.abc import Iterator, Sequence
from pathlib import Path

import pytest

from server import records
from server.record_ops import TrialStarted
from server.records import (
    FrameRow,
    LogRow,
    RecordsError,
    Store,
    TokenRecord,
    TrialDevice,
    TrialRecord,
    log_block,
    migrations,
)
from server.records.migrations import AddColumn, CreateIndex, Migration, Sql
from server.records.schema import TEXT, Column, Index
from server.records.sqlite import SqliteBackend
from server.records_writer import RecordsWriter

#: The version a hypothetical next migration would get.
NEXT = records.SCHEMA_VERSION + 1


def _h(label: str) -> str:
    """A token hash as the server would store it (computed here, not by server.auth)."""
    return hashlib.sha256(label.encode()).hexdigest()


def _token_row(store: Store, token_hash: str) -> TokenRecord | None:
    """The join token stored under this hash, read from its table (the server answers joins
    from memory, so the records have no reader of their own for tokens)."""
    with store._tx() as c:
        row = c.execute(
            f"SELECT room_id, role, slot, expires_s FROM tokens WHERE token_hash = {c.placeholder}",
            (token_hash,),
        ).fetchone()
    return None if row is None else TokenRecord(*row)


@pytest.fixture
def store() -> Iterator[Store]:
    s = Store(":memory:")
    yield s
    s.close()


def _room(store: Store, room_id: str = "r1", created_s: float = 1.0) -> None:
    store.add_room(room_id, f"room {room_id}", {"users": 3}, None, created_s)


def _start(
    store: Store,
    room_id: str = "r1",
    patients: Sequence[str | None] = (),
    users: int = 3,
    number: int = 1,
    started_s: float = 10.0,
) -> TrialRecord:
    return store.start_trial(
        room_id,
        number,
        "haptic",
        10.0,
        "cvmp",
        "intercity-ab",
        users,
        20.0,
        "multisine",
        7,
        started_s,
        patients,
    )


def _old_start(
    store: Store,
    number: int,
    users: int,
    patients: Sequence[str] = (),
    phase: str = "training",
    room_id: str = "r1",
) -> int:
    """A trial started as a server of schema versions 2–8 recorded it: without the v9 columns
    (channel, deadband), which start_trial now always writes. For stores whose migrations were
    cut short to make an old database."""
    with store._tx(write=True) as c:
        p = c.placeholder
        trial_id = c.insert_returning_id(
            "INSERT INTO trials (room_id, number, condition, resistance_n, predictor,"
            " latency_profile, users, seconds, trajectory, trajectory_seed, started_s, ended_s,"
            f" status, phase) VALUES ({', '.join([p] * 11)}, NULL, 'running', {p})",
            (room_id, number, "haptic", 10.0, "cvmp", "intercity-ab", users, 20.0, "multisine",
             7, 10.0, phase),
        )  # fmt: skip
        for slot, code in enumerate(patients):
            c.execute(
                "INSERT INTO trial_patients (trial_id, slot, patient_id)"
                f" SELECT {p}, {p}, id FROM patients WHERE code = {p}",
                (trial_id, slot, code),
            )
    return trial_id


def _old_finish(
    store: Store,
    trial_id: int,
    ended_s: float,
    status: str,
    metrics: dict[int, dict[str, float]],
) -> None:
    """finish_trial's writes on a database without the v9 columns (finish_trial reads the trial
    back): its end, and its metrics by slot (-1: the room)."""
    with store._tx(write=True) as c:
        p = c.placeholder
        c.execute(
            f"UPDATE trials SET ended_s = {p}, status = {p} WHERE id = {p}",
            (ended_s, status, trial_id),
        )
        c.executemany(
            f"INSERT INTO metrics (trial_id, slot, name, value) VALUES ({p}, {p}, {p}, {p})",
            [(trial_id, slot, k, v) for slot, m in metrics.items() for k, v in m.items()],
        )


def _log_rows(n: int, users: int = 3, start_seq: int = 0) -> list[LogRow]:
    # Awkward floats on purpose: only an exact (repr) round trip keeps these bit for bit.
    rows = []
    for k in range(start_seq, start_seq + n):
        t = k / 100 + 1e-9 / 3
        rows.append(
            LogRow(
                slot=k % users,
                seq=k,
                t_s=1_700_000_000.0 + t,
                game_t_s=t,
                rx_s=1_700_000_000.0 + t + 0.0345,
                x_m=math.sin(k) * 0.3,
                v_m_s=math.cos(k) / 7,
                box_x_m=0.1 + 0.2 * k / 3,
                box_v_m_s=-5e-324 if k == 1 else 1e-300 * k,
                force_n=math.pi * k / 11,
                flags=k % 4,
            )
        )
    return rows


# --- the database file ----------------------------------------------------------------------


def test_file_database_is_wal_with_parent_dirs_created(tmp_path: Path) -> None:
    path = tmp_path / "deep" / "er" / "records.db"
    with Store(path) as s:
        assert path.exists()
        raw = sqlite3.connect(path)
        assert raw.execute("PRAGMA journal_mode").fetchone()[0] == "wal"
        raw.close()
        assert isinstance(s._backend, SqliteBackend)
        conn = s._backend.conn
        assert conn is not None
        assert conn.execute("PRAGMA foreign_keys").fetchone()[0] == 1
        assert conn.execute("PRAGMA synchronous").fetchone()[0] == 1  # NORMAL


def test_new_database_is_at_the_latest_schema_version(tmp_path: Path) -> None:
    path = tmp_path / "r.db"
    with Store(path) as s:
        assert s.schema_version == records.SCHEMA_VERSION == len(migrations.MIGRATIONS)
    raw = sqlite3.connect(path)
    assert raw.execute("SELECT version FROM schema_version").fetchall() == [
        (records.SCHEMA_VERSION,)
    ]
    raw.close()


def _columns(path: Path, table: str) -> list[str]:
    raw = sqlite3.connect(path)
    names = [row[1] for row in raw.execute(f"PRAGMA table_info({table})")]
    raw.close()
    return names


def test_old_database_is_upgraded_in_place(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    path = tmp_path / "r.db"
    with Store(path) as s:
        s.add_patient("P01", None, "left hemiparesis", 1.0)
    # A hypothetical later issue: which clinic site a patient trains at.
    site = Column("site", TEXT, default="'unknown'", since=NEXT)
    v_next = Migration(
        NEXT,
        (AddColumn("patients", site), CreateIndex("patients", Index("patients_site", ("site",)))),
    )
    monkeypatch.setattr(migrations, "MIGRATIONS", [*migrations.MIGRATIONS, v_next])
    with Store(path) as s:
        assert s.schema_version == NEXT
        patient = s.patient("P01")
        assert patient is not None and patient.notes == "left hemiparesis"
    assert "site" in _columns(path, "patients")
    raw = sqlite3.connect(path)
    assert raw.execute("SELECT site FROM patients WHERE code = 'P01'").fetchone() == ("unknown",)
    raw.close()
    # Reopening does not apply version 2 again (it would fail on the duplicate column).
    with Store(path) as s:
        assert s.schema_version == NEXT


def test_migration_splits_statements_by_sqlite_grammar(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    sqlite = """
        CREATE TABLE scratch_notes (note TEXT NOT NULL);
        INSERT INTO scratch_notes VALUES ('semi;colon');
        CREATE TRIGGER patients_audit AFTER INSERT ON patients
        BEGIN
            INSERT INTO scratch_notes VALUES ('new;' || NEW.code);
        END;
    """
    step = Sql(sqlite=sqlite, postgresql="-- tests/server/cluster/test_pg_records.py has it")
    monkeypatch.setattr(
        migrations, "MIGRATIONS", [*migrations.MIGRATIONS, Migration(NEXT, (step,))]
    )
    path = tmp_path / "r.db"
    with Store(path) as s:
        s.add_patient("P07", None, "", 1.0)
    raw = sqlite3.connect(path)
    assert raw.execute("SELECT note FROM scratch_notes ORDER BY rowid").fetchall() == [
        ("semi;colon",),
        ("new;P07",),
    ]
    raw.close()


def test_failed_migration_is_rolled_back(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    path = tmp_path / "r.db"
    Store(path).close()
    bad = "ALTER TABLE patients ADD COLUMN site TEXT; SELECT * FROM no_such_table;"
    step = Sql(sqlite=bad, postgresql=bad)
    monkeypatch.setattr(
        migrations, "MIGRATIONS", [*migrations.MIGRATIONS, Migration(NEXT, (step,))]
    )
    with pytest.raises(
        RecordsError, match=rf"schema version {NEXT} failed.*left at version {NEXT - 1}"
    ):
        Store(path)
    assert "site" not in _columns(path, "patients")
    raw = sqlite3.connect(path)
    assert raw.execute("SELECT version FROM schema_version").fetchall() == [(NEXT - 1,)]
    raw.close()


def test_database_newer_than_the_code_is_refused(tmp_path: Path) -> None:
    path = tmp_path / "r.db"
    Store(path).close()
    raw = sqlite3.connect(path)
    raw.execute("UPDATE schema_version SET version = 99")
    raw.commit()
    raw.close()
    with pytest.raises(
        RecordsError, match=rf"schema version 99.*up to {records.SCHEMA_VERSION}; upgrade HaptiNet"
    ):
        Store(path)
    raw = sqlite3.connect(path)
    assert raw.execute("SELECT version FROM schema_version").fetchall() == [(99,)]
    raw.close()


def test_a_file_that_is_not_a_database_is_refused(tmp_path: Path) -> None:
    path = tmp_path / "r.db"
    path.write_bytes(b"definitely not sqlite " * 100)
    with pytest.raises(RecordsError, match="not a usable records database"):
        Store(path)


def test_closed_store_refuses_calls() -> None:
    s = Store(":memory:")
    s.close()
    s.close()  # twice is fine
    with pytest.raises(RecordsError, match="closed"):
        s.list_patients()


def test_usable_from_a_worker_thread(tmp_path: Path) -> None:
    # The server creates the Store on one thread and uses it from its records worker thread.
    s = Store(tmp_path / "r.db")
    errors: list[BaseException] = []

    def work() -> None:
        try:
            s.add_patient("P01", None, "", 1.0)
        except BaseException as e:
            errors.append(e)

    worker = threading.Thread(target=work)
    worker.start()
    worker.join()
    assert errors == []
    assert s.patient("P01") is not None
    s.close()


# --- therapists and sessions ----------------------------------------------------------------


def test_therapists_unique_and_validated(store: Store) -> None:
    t = store.add_therapist("dr.ana", "scrypt$hash", 5.0)
    assert store.therapist("dr.ana") == t
    assert store.therapist("nobody") is None
    with pytest.raises(RecordsError, match=r"'dr\.ana' already exists"):
        store.add_therapist("dr.ana", "other", 6.0)
    for bad in ("", "has space", "x" * 65, "semi;colon"):
        with pytest.raises(RecordsError, match="1–64 characters"):
            store.add_therapist(bad, "h", 1.0)


def test_set_password(store: Store) -> None:
    store.add_therapist("ana", "old", 1.0)
    store.set_password("ana", "new")
    therapist = store.therapist("ana")
    assert therapist is not None and therapist.password_hash == "new"
    with pytest.raises(RecordsError, match="unknown therapist 'bob'"):
        store.set_password("bob", "x")


def test_session_expiry_and_logout(store: Store) -> None:
    t = store.add_therapist("ana", "h", 1.0)
    store.add_session(_h("s1"), t.id, expires_s=100.0)
    assert store.session(_h("s1"), now_s=99.9) == t
    assert store.session(_h("s1"), now_s=100.0) is None  # expired at its expiry time
    assert store.session(_h("unknown"), now_s=0.0) is None
    store.delete_session(_h("s1"))
    assert store.session(_h("s1"), now_s=0.0) is None


def test_sessions_store_only_hashes(store: Store) -> None:
    t = store.add_therapist("ana", "h", 1.0)
    raw_token = "Xc9u2Q_t0kEn-looks-like-token_urlsafe-out"
    with pytest.raises(RecordsError, match="SHA-256"):
        store.add_session(raw_token, t.id, 100.0)
    with pytest.raises(RecordsError, match="unknown therapist id 999"):
        store.add_session(_h("s"), 999, 100.0)


def test_purge_expired_counts_sessions_and_tokens(store: Store) -> None:
    t = store.add_therapist("ana", "h", 1.0)
    _room(store)
    store.add_session(_h("s10"), t.id, 10.0)
    store.add_session(_h("s20"), t.id, 20.0)
    store.add_token(_h("k10"), "r1", "terminal", 0, 10.0)
    store.add_token(_h("k30"), "r1", "viewer", -1, 30.0)
    assert store.purge_expired(15.0) == 2
    assert store.session(_h("s20"), 16.0) == t
    assert store.session(_h("s10"), 0.0) is None  # the row is gone, not merely expired
    assert _token_row(store, _h("k10")) is None
    assert _token_row(store, _h("k30")) is not None


def test_delete_sessions_logs_out_everywhere(store: Store) -> None:
    t = store.add_therapist("ana", "h", 1.0)
    store.add_session(_h("a"), t.id, 100.0)
    store.add_session(_h("b"), t.id, 100.0)
    assert store.delete_sessions(t.id) == 2
    assert store.session(_h("a"), 0.0) is None


# --- patients -------------------------------------------------------------------------------


def test_patients_unique(store: Store) -> None:
    p = store.add_patient("P01", None, "", 1.0)
    assert store.patient("P01") == p
    with pytest.raises(RecordsError, match="patient code 'P01' already exists"):
        store.add_patient("P01", None, "again", 2.0)


@pytest.mark.parametrize(
    "code",
    ["", "P", "-P01", "_P01", "P 01", "Jane Doe", "JaneDoe", "P01\n", "x" * 33, "Pé01", "P.01"],
)
def test_bad_patient_code_is_rejected_naming_the_rule(store: Store, code: str) -> None:
    with pytest.raises(RecordsError, match=r"pseudonymous code.*2–32 characters") as info:
        store.add_patient(code, None, "", 1.0)
    assert "starting with a letter or digit" in str(info.value)
    assert store.list_patients() == []


@pytest.mark.parametrize("code", ["P01", "a1", "9z", "s1_b-2", "A" * 31 + "7"])
def test_good_patient_codes_are_accepted(store: Store, code: str) -> None:
    assert store.add_patient(code, None, "", 1.0).code == code


def test_patient_update_list_and_therapist_link(store: Store) -> None:
    t = store.add_therapist("ana", "h", 1.0)
    store.add_patient("P02", t.id, "", 1.0)
    store.add_patient("P01", None, "first", 2.0)
    updated = store.update_patient("P02", "prefers left hand")
    assert updated.notes == "prefers left hand" and updated.therapist_id == t.id
    assert [p.code for p in store.list_patients()] == ["P01", "P02"]
    assert store.patient("P02") == updated
    with pytest.raises(RecordsError, match="unknown patient code 'P09'"):
        store.update_patient("P09", "x")
    with pytest.raises(RecordsError, match="unknown therapist id 42"):
        store.add_patient("P03", 42, "", 1.0)


# --- rooms and tokens -----------------------------------------------------------------------


def test_rooms_round_trip_and_list_newest_first(store: Store) -> None:
    config = {"users": 3, "predictor": "ilmp", "link": {"delay_ms": 30.0, "loss": 0.01}}
    made = store.add_room("a", "Monday", config, None, 1.0)
    store.add_room("b", "Tuesday", {}, None, 2.0)
    store.add_room("c", "Wednesday", {}, None, 3.0)
    room = store.room("a")
    assert room == made and room is not None and room.config == config
    assert store.room("zzz") is None
    store.close_room("b", 5.0)
    store.close_room("b", 9.0)
    closed = store.room("b")
    assert closed is not None and closed.closed_s == 5.0  # the first close is kept
    assert [r.id for r in store.list_rooms()] == ["c", "b", "a"]
    assert [r.id for r in store.list_rooms(include_closed=False)] == ["c", "a"]
    with pytest.raises(RecordsError, match="room 'a' already exists"):
        store.add_room("a", "again", {}, None, 4.0)
    with pytest.raises(RecordsError, match="JSON"):
        store.add_room("d", "bad", {"x": object()}, None, 4.0)
    with pytest.raises(RecordsError, match="JSON"):
        store.add_room("d", "bad", {"x": math.nan}, None, 4.0)
    with pytest.raises(RecordsError, match="unknown room 'nope'"):
        store.close_room("nope", 1.0)


def test_tokens_are_stored_by_hash_and_validated(store: Store) -> None:
    _room(store)
    store.add_token(_h("t0"), "r1", "terminal", 0, 50.0)
    store.add_token(_h("t1"), "r1", "patient", 1, 5.0)
    assert _token_row(store, _h("t0")) == TokenRecord("r1", "terminal", 0, 50.0)
    # An expired token stays until purged (purge_expired); whoever reads it compares expires_s.
    assert _token_row(store, _h("t1")) == TokenRecord("r1", "patient", 1, 5.0)
    assert _token_row(store, _h("other")) is None
    with pytest.raises(RecordsError, match="already exists"):
        store.add_token(_h("t0"), "r1", "terminal", 2, 50.0)
    with pytest.raises(RecordsError, match="unknown room 'r9'"):
        store.add_token(_h("t9"), "r9", "terminal", 0, 50.0)
    with pytest.raises(RecordsError, match="SHA-256"):
        store.add_token("raw-token", "r1", "terminal", 0, 50.0)


def test_closing_a_room_revokes_and_refuses_tokens(store: Store) -> None:
    _room(store)
    store.add_token(_h("t0"), "r1", "terminal", 0, 50.0)
    store.close_room("r1", 2.0)
    assert _token_row(store, _h("t0")) is None
    with pytest.raises(RecordsError, match="closed"):
        store.add_token(_h("t1"), "r1", "terminal", 0, 50.0)
    with pytest.raises(RecordsError, match="closed"):
        _start(store)


# --- trials ---------------------------------------------------------------------------------


def test_start_trial_records_settings_and_seats(store: Store) -> None:
    _room(store)
    store.add_patient("P01", None, "", 1.0)
    store.add_patient("P02", None, "", 1.0)
    trial = _start(store, patients=["P02", None, "P01"])
    assert trial.status == "running" and trial.ended_s is None
    assert trial.patients == ("P02", None, "P01")
    assert (trial.condition, trial.resistance_n, trial.predictor) == ("haptic", 10.0, "cvmp")
    assert (trial.latency_profile, trial.users, trial.seconds) == ("intercity-ab", 3, 20.0)
    assert (trial.trajectory, trial.trajectory_seed, trial.started_s) == ("multisine", 7, 10.0)
    assert store.trial(trial.id) == trial
    assert store.trial(trial.id + 1000) is None
    # Fewer codes than users: the rest of the slots have no patient.
    assert _start(store, patients=["P01"], number=2).patients == ("P01", None, None)


def test_a_trial_started_by_the_room_keeps_its_channel_and_deadband(store: Store) -> None:
    """TrialStarted → the records writer → the trial row, read back by every reader: the trial,
    the room's and the patient's lists, and the patient CSV (schema v9)."""
    _room(store)
    store.add_patient("P01", None, "", 1.0)
    # What a room hands over; the channel and deadband at their defaults (what v1 rooms run).
    plain = TrialStarted(
        "r1", 2, "haptic", 10.0, "ilmp", "100ms", 2, 20.0, "multisine", 7, 40.0, ("P01", None),
        "training",
    )  # fmt: skip
    ran = dataclasses.replace(plain, number=1, started_s=10.0, channel="passivity", deadband=True)
    writer = RecordsWriter(store, wall=lambda t: t)
    try:
        writer.write([ran, plain])
    finally:
        writer.shutdown()  # waits for the DB thread
    first, second = store.list_trials(room_id="r1")
    assert (first.number, first.channel, first.deadband) == (1, "passivity", True)
    assert (second.number, second.channel, second.deadband) == (2, "gain", False)
    assert type(first.deadband) is bool and type(second.deadband) is bool
    assert store.trial(first.id) == first and store.list_trials(patient="P01") == [first, second]
    rows = list(csv.DictReader(io.StringIO(store.patient_csv("P01"))))
    assert [(r["channel"], r["deadband"]) for r in rows] == [("passivity", "1"), ("gain", "0")]


def test_start_trial_refuses_an_unknown_channel_and_a_deadband_that_is_not_a_bool(
    store: Store,
) -> None:
    _room(store)
    start = functools.partial(
        store.start_trial, "r1", 1, "haptic", 10.0, "cvmp", "0ms", 2, 20.0, "multisine", 7, 10.0, []
    )
    with pytest.raises(RecordsError, match="channel is one of gain, passivity; got 'magic'"):
        start(channel="magic")
    with pytest.raises(RecordsError, match="deadband must be true or false, got 1"):
        start(deadband=1)  # type: ignore[arg-type]
    assert store.list_trials() == []


def test_start_trial_with_unknown_patient_raises_and_records_nothing(store: Store) -> None:
    _room(store)
    store.add_patient("P01", None, "", 1.0)
    with pytest.raises(RecordsError, match="unknown patient code 'P99'"):
        _start(store, patients=["P01", "P99"])
    with pytest.raises(RecordsError, match="slot 0 and slot 2"):
        _start(store, patients=["P01", None, "P01"])
    with pytest.raises(RecordsError, match="unknown room 'r5'"):
        _start(store, room_id="r5")
    with pytest.raises(RecordsError, match="4 patients"):
        _start(store, patients=[None, None, None, None])
    assert store.list_trials() == []


def test_log_written_while_running_survives_close_and_reopen(tmp_path: Path) -> None:
    path = tmp_path / "records.db"
    s = Store(path)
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

    with Store(path) as s:
        again = s.trial(trial.id)
        assert again is not None and again.status == "running" and again.ended_s is None
        assert s.trial_log(trial.id) == first + second
        assert s.trial_frames(trial.id) == frames
        assert s.abort_unfinished(99.0) == [trial.id]
        aborted = s.trial(trial.id)
        assert aborted is not None and aborted.status == "aborted" and aborted.ended_s == 99.0
        assert len(s.trial_log(trial.id)) == 600


def test_a_bad_row_rejects_the_batch_with_a_clear_message(store: Store) -> None:
    _room(store)
    trial = _start(store, users=2)
    good = _log_rows(5, users=2)
    with pytest.raises(RecordsError, match="row 3 x_m must be finite"):
        store.append_log(trial.id, [*good[:3], good[3]._replace(x_m=math.nan), good[4]])
    with pytest.raises(RecordsError, match="slot 2"):
        store.append_log(trial.id, [good[0]._replace(slot=2)])
    with pytest.raises(RecordsError, match="row 0 seq must be an integer"):
        store.append_log(trial.id, [good[0]._replace(seq=1.5)])  # type: ignore[arg-type]
    with pytest.raises(RecordsError, match="unknown trial 999"):
        store.append_log(999, good)
    assert store.trial_log(trial.id) == []
    store.append_log(trial.id, [])  # an empty batch is fine
    store.append_log(trial.id, good)
    assert store.trial_log(trial.id) == good


def _stored_log(s: Store, trial_id: int) -> tuple[list[tuple[int, int]], int]:
    """(n_rows, bytes) of each of a trial's log blocks, and how many rows it has in trial_log."""
    with s._tx() as c:
        p = c.placeholder
        blocks = c.execute(
            f"SELECT n_rows, data FROM trial_log_blocks WHERE trial_id = {p} ORDER BY id",
            (trial_id,),
        ).fetchall()
        (old,) = c.execute(
            f"SELECT COUNT(*) FROM trial_log WHERE trial_id = {p}", (trial_id,)
        ).fetchone()
    return [(int(n), len(bytes(data))) for n, data in blocks], int(old)


def _bits(rows: Sequence[LogRow]) -> list[tuple[object, ...]]:
    """Each value with its type, floats by their bytes: equal only if bit for bit."""
    return [
        tuple((type(x), struct.pack("<d", x) if type(x) is float else x) for x in row)
        for row in rows
    ]


#: Values only an exact store keeps: -0.0, the extreme floats, the extreme exact integers.
EXTREME_ROWS = [
    LogRow(0, 2**53, sys.float_info.max, -0.0, 5e-324, -5e-324, sys.float_info.min, -1e308,
           0.1, 1 / 3, 0),
    LogRow(2, -(2**53), -sys.float_info.max, 0.0, math.pi, 2.2250738585072e-308, 1e-320, -0.0,
           1e300, -math.e, 2**53 - 1),
]  # fmt: skip


def test_each_batch_is_stored_as_one_block_and_read_back_bit_for_bit(store: Store) -> None:
    _room(store)
    trial = _start(store)
    other = _start(store, number=2)
    rows = _log_rows(300)
    store.append_log(trial.id, rows)
    store.append_log(other.id, _log_rows(7))  # another trial's block, in between
    store.append_log_block(trial.id, log_block.encode(EXTREME_ROWS))  # the server's path
    assert _stored_log(store, trial.id) == ([(300, 300 * 88), (2, 2 * 88)], 0)
    assert _stored_log(store, other.id) == ([(7, 7 * 88)], 0)
    back = store.trial_log(trial.id)
    assert _bits(back) == _bits(rows + EXTREME_ROWS)
    assert store.trial_log(other.id) == _log_rows(7)
    # The CSV writes each value by repr(): float(cell) is the stored value, -0.0 included.
    parsed = list(csv.DictReader(io.StringIO(store.trial_csv(trial.id))))
    assert len(parsed) == 302
    for cells, row in zip(parsed[300:], EXTREME_ROWS, strict=True):
        got = LogRow(
            *(
                int(cells[n]) if n in ("slot", "seq", "flags") else float(cells[n])
                for n in LogRow._fields
            )
        )
        assert _bits([got]) == _bits([row])


def test_a_bad_block_is_refused_whole_with_a_clear_message(store: Store) -> None:
    _room(store)
    trial = _start(store, users=2)
    rows = _log_rows(5, users=2)
    good = log_block.encode(rows)

    def spoilt(row: int, field: str, value: float) -> bytes:
        block = bytearray(good)
        struct.pack_into("<d", block, 8 * (11 * row + LogRow._fields.index(field)), value)
        return bytes(block)

    with pytest.raises(RecordsError, match="log row 3 x_m must be finite, got nan"):
        store.append_log_block(trial.id, spoilt(3, "x_m", math.nan))
    with pytest.raises(RecordsError, match="log row 4 force_n must be finite, got inf"):
        store.append_log_block(trial.id, spoilt(4, "force_n", math.inf))
    with pytest.raises(RecordsError, match=f"log row 4 has slot 2, but trial {trial.id} has slots"):
        store.append_log_block(trial.id, spoilt(4, "slot", 2.0))
    with pytest.raises(RecordsError, match=r"log row 0 seq must be an integer, got 0\.5"):
        store.append_log_block(trial.id, spoilt(0, "seq", 0.5))
    with pytest.raises(RecordsError, match=r"log row 1 flags must be an integer within ±2\^53"):
        store.append_log_block(trial.id, spoilt(1, "flags", 2.0**60))
    with pytest.raises(RecordsError, match="88 bytes a row"):
        store.append_log_block(trial.id, good[:-8])
    with pytest.raises(RecordsError, match="unknown trial 999"):
        store.append_log_block(999, good)
    # Through append_log: an int float64 would round, and a bool, are refused before any block.
    with pytest.raises(RecordsError, match=r"log row 2 seq must be an integer within ±2\^53"):
        store.append_log(trial.id, [*rows[:2], rows[2]._replace(seq=2**53 + 1)])
    with pytest.raises(RecordsError, match="row 0 flags must be an integer, got True"):
        store.append_log(trial.id, [rows[0]._replace(flags=True)])
    assert _stored_log(store, trial.id) == ([], 0)
    store.append_log_block(trial.id, b"")  # an empty block is fine, and writes nothing
    assert _stored_log(store, trial.id) == ([], 0)
    store.append_log_block(trial.id, good)
    assert store.trial_log(trial.id) == rows


def test_the_database_refuses_a_block_that_is_not_its_rows(store: Store) -> None:
    # The store checks first; the table's CHECKs are the backstop for a write that did not.
    _room(store)
    trial = _start(store)
    block = log_block.encode(_log_rows(2))
    insert = "INSERT INTO trial_log_blocks (trial_id, n_rows, data) VALUES ({0}, {0}, {0})"
    for n_rows, data in ((3, block), (0, b"")):
        with pytest.raises(RecordsError, match="refused"), store._tx(write=True) as c:
            c.execute(insert.format(c.placeholder), (trial.id, n_rows, data))
    assert _stored_log(store, trial.id) == ([], 0)


def test_trial_csv_round_trips_exactly(store: Store) -> None:
    _room(store)
    store.add_patient("P01", None, "", 1.0)
    store.add_patient("P03", None, "", 1.0)
    trial = _start(store, patients=["P01", None, "P03"])
    rows = _log_rows(60)
    store.append_log(trial.id, rows)
    # Slot 0 a real board (said twice: the second replaces the first), slot 1 the simulation,
    # slot 2 never said.
    store.set_trial_device(trial.id, TrialDevice(0, "haptinet-linear-v1", "7", "0.9.0", ""))
    store.set_trial_device(
        trial.id, TrialDevice(0, "haptinet-linear-v1", "42", "1.2.0", "2026-12-15")
    )
    store.set_trial_device(trial.id, TrialDevice(1, "sim", "", "sim seed=1", ""))
    with pytest.raises(RecordsError, match="slots 0–2, not 3"):
        store.set_trial_device(trial.id, TrialDevice(3, "sim", "", "", ""))
    text = store.trial_csv(trial.id)
    reader = csv.DictReader(io.StringIO(text))
    assert reader.fieldnames == [
        "trial_id", "slot", "patient", "seq", "t_s", "game_t_s", "rx_s",
        "x_m", "v_m_s", "box_x_m", "box_v_m_s", "force_n", "flags",
        "device_id", "device_serial", "device_firmware", "device_calibrated",
    ]  # fmt: skip
    parsed = list(reader)
    assert len(parsed) == len(rows)
    seat = {0: "P01", 1: "", 2: "P03"}
    hardware = {
        0: ["haptinet-linear-v1", "42", "1.2.0", "2026-12-15"],
        1: ["sim", "", "sim seed=1", ""],
        2: ["", "", "", ""],
    }
    for cells, row in zip(parsed, rows, strict=True):
        assert int(cells["trial_id"]) == trial.id
        assert cells["patient"] == seat[row.slot]
        assert [
            cells[k] for k in ("device_id", "device_serial", "device_firmware", "device_calibrated")
        ] == hardware[row.slot]
        for name in LogRow._fields:
            expected = getattr(row, name)
            value = int(cells[name]) if isinstance(expected, int) else float(cells[name])
            assert value == expected, name  # exact float equality, not approx
    assert math.copysign(1.0, float(parsed[1]["box_v_m_s"])) == -1.0  # the -5e-324 row
    with pytest.raises(RecordsError, match="unknown trial"):
        store.trial_csv(trial.id + 1)


def test_finish_trial_and_metrics_round_trip(store: Store) -> None:
    _room(store)
    store.add_patient("P01", None, "", 1.0)
    trial = _start(store, patients=[None, "P01"], users=2)
    during = store.trial_metrics(trial.id)
    assert during == {
        "room": {},
        "users": [{"slot": 0, "patient": None}, {"slot": 1, "patient": "P01"}],
    }
    done = store.finish_trial(
        trial.id,
        30.5,
        "complete",
        {"score": 87.5, "caught": 7, "dropped": 8, "tracking_mae_cm": None},
        [{"applied_force_n": 3.25, "normalised_effort": math.nan}, {"applied_force_n": 0.1}],
    )
    assert done.status == "complete" and done.ended_s == 30.5
    assert store.trial(trial.id) == done
    assert store.trial_metrics(trial.id) == {
        "room": {"score": 87.5, "caught": 7.0, "dropped": 8.0, "tracking_mae_cm": None},
        "users": [
            {"slot": 0, "patient": None, "applied_force_n": 3.25, "normalised_effort": None},
            {"slot": 1, "patient": "P01", "applied_force_n": 0.1},
        ],
    }
    with pytest.raises(RecordsError, match="already finished"):
        store.finish_trial(trial.id, 31.0, "stopped", {}, [])


def test_finish_trial_refuses_bad_input(store: Store) -> None:
    _room(store)
    trial = _start(store, users=1)
    with pytest.raises(RecordsError, match="finishes as one of"):
        store.finish_trial(trial.id, 1.0, "running", {}, [])
    with pytest.raises(RecordsError, match="finishes as one of"):
        store.finish_trial(trial.id, 1.0, "done", {}, [])
    with pytest.raises(RecordsError, match="2 users' metrics"):
        store.finish_trial(trial.id, 1.0, "complete", {}, [{}, {}])
    with pytest.raises(RecordsError, match="reserved"):
        store.finish_trial(trial.id, 1.0, "complete", {}, [{"patient": 1.0}])
    with pytest.raises(RecordsError, match="number or None"):
        store.finish_trial(trial.id, 1.0, "complete", {"score": "high"}, [])  # type: ignore[dict-item]
    with pytest.raises(RecordsError, match="unknown trial 77"):
        store.finish_trial(77, 1.0, "complete", {}, [])
    again = store.trial(trial.id)
    assert again is not None and again.status == "running"
    assert store.trial_metrics(trial.id)["room"] == {}


def test_list_trials_filters_oldest_first(store: Store) -> None:
    _room(store, "r1")
    _room(store, "r2")
    store.add_patient("P01", None, "", 1.0)
    late = _start(store, "r1", patients=["P01"], started_s=30.0)
    early = _start(store, "r2", patients=[None, "P01"], started_s=10.0)
    other = _start(store, "r1", started_s=20.0)
    assert [t.id for t in store.list_trials()] == [early.id, other.id, late.id]
    assert [t.id for t in store.list_trials(room_id="r1")] == [other.id, late.id]
    assert [t.id for t in store.list_trials(patient="P01")] == [early.id, late.id]
    assert [t.id for t in store.list_trials(room_id="r1", patient="P01")] == [late.id]
    assert store.list_trials(patient="P77") == []


def test_patient_csv_one_row_per_trial_sat_in(store: Store) -> None:
    _room(store)
    store.add_patient("P01", None, "", 1.0)
    store.add_patient("P02", None, "", 1.0)
    t1 = _start(store, patients=["P01", "P02"], users=2, number=1, started_s=10.0)
    t2 = _start(store, patients=[None, "P02"], users=2, number=2, started_s=40.0)
    t3 = _start(store, patients=[None, None, "P01"], users=3, number=3, started_s=70.0)
    store.finish_trial(
        t1.id,
        30.0,
        "complete",
        {"score": 62.5, "caught": 5, "dropped": 8, "tracking_mae_cm": None, "zeta": 1.5},
        [
            {"applied_force_n": 4.75, "normalised_effort": None, "alpha": 2.0},
            {"applied_force_n": 9.0, "normalised_effort": 0.5},
        ],
    )
    store.finish_trial(t2.id, 60.0, "stopped", {"score": 10.0}, [{}, {"applied_force_n": 1.0}])
    # P01's board in trial 1 (slot 0); slot 1's is P02's, not P01's; trial 3 never said.
    store.set_trial_device(t1.id, TrialDevice(0, "haptinet-linear-v1", "42", "1.2.0", "2026-12-15"))
    store.set_trial_device(t1.id, TrialDevice(1, "haptinet-linear-v1", "43", "1.2.0", "2026-12-01"))

    reader = csv.DictReader(io.StringIO(store.patient_csv("P01")))
    assert reader.fieldnames == [
        "trial_id", "room_id", "number", "started_s", "condition", "resistance_n", "predictor",
        "latency_profile", "users", "seconds", "status", "slot", "phase", "channel", "deadband",
        "device_id", "device_serial", "device_firmware", "device_calibrated",
        "room_score", "room_caught", "room_dropped", "room_tracking_mae_cm",
        "room_resultant_force_n", "user_applied_force_n", "user_normalised_effort",
        "user_sparc", "user_ldlj", "user_movement_time_s", "user_peaks_per_s",
        "user_path_length_ratio", "user_peak_speed_m_s", "user_n_movements",
        "room_zeta", "user_alpha",
        "q_engagement", "q_haptic_realism", "q_cooperation_difficulty", "q_cooperation_realism",
        # Schema v10: the slot's physiological recording, last.
        "physio_sha256", "physio_missing", "physio_dropped", "physio_synthetic",
        "ei_3_13_F3", "ei_3_13_F4", "ei_3_13_F3_F4", "coherence_1_3", "coherence_1_3_pairs",
    ]  # fmt: skip
    rows = list(reader)
    assert [(int(r["trial_id"]), int(r["slot"])) for r in rows] == [(t1.id, 0), (t3.id, 2)]
    first, third = rows
    hw = ("device_id", "device_serial", "device_firmware", "device_calibrated")
    assert [first[k] for k in hw] == ["haptinet-linear-v1", "42", "1.2.0", "2026-12-15"]
    assert [third[k] for k in hw] == ["", "", "", ""]
    assert (first["room_id"], first["number"], first["status"]) == ("r1", "1", "complete")
    assert float(first["started_s"]) == 10.0 and float(first["resistance_n"]) == 10.0
    assert float(first["room_score"]) == 62.5
    assert float(first["room_caught"]) == 5 and float(first["room_dropped"]) == 8
    assert first["room_tracking_mae_cm"] == ""  # a None metric is an empty cell
    assert first["room_resultant_force_n"] == ""  # never recorded: empty too
    assert float(first["user_applied_force_n"]) == 4.75  # slot 0's, not slot 1's 9.0
    assert first["user_normalised_effort"] == ""
    assert float(first["user_alpha"]) == 2.0 and float(first["room_zeta"]) == 1.5
    assert third["status"] == "running"
    assert third["phase"] == "training"  # the default of trials recorded without a plan
    assert (third["channel"], third["deadband"]) == ("gain", "0")  # start_trial's defaults
    assert reader.fieldnames[15] == "device_id"
    assert all(third[c] == "" for c in reader.fieldnames[15:])

    p2 = list(csv.DictReader(io.StringIO(store.patient_csv("P02"))))
    assert [(int(r["trial_id"]), r["user_applied_force_n"]) for r in p2] == [
        (t1.id, "9.0"),
        (t2.id, "1.0"),
    ]
    with pytest.raises(RecordsError, match="unknown patient code 'P55'"):
        store.patient_csv("P55")


def test_questionnaire_is_stored_with_the_phase_s_last_trial_and_in_the_patient_csv(
    tmp_path: Path,
) -> None:
    with Store(tmp_path / "r.db") as s:
        s.add_patient("P01", None, "", 1.0)
        s.add_room("r1", "room", {}, None, 1.0)
        base = {
            "condition": "haptic",
            "resistance_n": 10.0,
            "predictor": "ilmp",
            "latency_profile": "0ms",
            "users": 2,
            "seconds": 20.0,
            "trajectory": "multisine",
            "trajectory_seed": 1,
        }
        t1 = s.start_trial(
            "r1",
            1,
            started_s=2.0,
            patients=["P01"],
            phase="baseline",
            **{**base, "condition": "solo"},
        )
        t2 = s.start_trial("r1", 2, started_s=3.0, patients=[None, "P01"], phase="training", **base)
        assert (t1.phase, t2.phase) == ("baseline", "training")
        got = s.add_questionnaire(
            "r1",
            "training",
            1,
            {
                "engagement": 5,
                "haptic_realism": 4,
                "cooperation_difficulty": 2,
                "cooperation_realism": 3,
            },
            4.0,
        )
        assert got["trial_id"] == t2.id
        s.add_questionnaire("r1", "baseline", 0, {"engagement": 3, "haptic_realism": 2}, 4.5)
        with pytest.raises(RecordsError, match="1 to 5"):
            s.add_questionnaire("r1", "training", 1, {"engagement": 6, "haptic_realism": 4}, 5.0)
        with pytest.raises(RecordsError, match="haptic_realism"):
            s.add_questionnaire("r1", "training", 1, {"engagement": 3}, 5.0)
        stored = s.questionnaires(patient="P01")
        assert [(q["phase"], q["engagement"], q["cooperation_realism"]) for q in stored] == [
            ("training", 5, 3),
            ("baseline", 3, None),
        ]
        rows = list(csv.DictReader(io.StringIO(s.patient_csv("P01"))))
        by_phase = {r["phase"]: r for r in rows}
        assert by_phase["training"]["q_engagement"] == "5"
        assert by_phase["baseline"]["q_haptic_realism"] == "2"
        assert by_phase["baseline"]["q_cooperation_realism"] == ""


def test_one_questionnaire_answer_per_phase_and_slot_only_after_a_phase_that_ran(
    store: Store,
) -> None:
    """The records' own check (a room on another node, two answers racing): a second answer to
    (room, phase, slot) and a phase the room ran no trial of are refused; nothing is stored."""
    from server.records.model import RecordsConflict

    _room(store)
    store.start_trial(
        "r1", 1, "solo", 10.0, "cvmp", "0ms", 2, 20.0, "multisine", 1, 2.0, [], phase="baseline"
    )
    ok = {"engagement": 2, "haptic_realism": 5}
    store.add_questionnaire("r1", "baseline", 1, ok, 3.0)
    with pytest.raises(RecordsConflict, match="slot 1 has already answered the baseline"):
        store.add_questionnaire("r1", "baseline", 1, {"engagement": 4, "haptic_realism": 4}, 4.0)
    with pytest.raises(RecordsError, match="no trial of a phase 'training'"):
        store.add_questionnaire("r1", "training", 1, ok, 4.0)
    store.add_questionnaire("r1", "baseline", 0, ok, 5.0)
    stored = store.questionnaires("r1")
    assert [(q["slot"], q["engagement"], q["created_s"]) for q in stored] == [
        (1, 2, 3.0),
        (0, 2, 5.0),
    ]


def test_a_version_2_database_keeps_the_first_answer_and_the_database_then_refuses_a_second(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """Before version 3 a duplicate answer could be stored (issue 11, bug 2). Upgrading keeps
    each (room, phase, slot)'s first answer; afterwards the database itself refuses a second one,
    even written past the store's own check (two writers that both checked first)."""
    from server.records.model import RecordsConflict

    path = tmp_path / "v2.db"
    monkeypatch.setattr(migrations, "MIGRATIONS", migrations.MIGRATIONS[:2])
    with Store(path) as s:
        assert s.schema_version == 2
        _room(s)
        _old_start(s, 1, users=2, phase="baseline")
    raw = sqlite3.connect(path)
    insert = (
        "INSERT INTO questionnaires (room_id, trial_id, phase, slot, engagement, haptic_realism,"
        " created_s) VALUES ('r1', 1, 'baseline', ?, ?, 3, ?)"
    )
    for slot, engagement, t in ((0, 4, 3.0), (0, 1, 4.0), (1, 2, 5.0), (0, 5, 6.0)):
        raw.execute(insert, (slot, engagement, t))
    raw.commit()
    raw.close()
    monkeypatch.undo()
    with Store(path) as s:
        assert s.schema_version == records.SCHEMA_VERSION
        kept = [(q["slot"], q["engagement"], q["created_s"]) for q in s.questionnaires("r1")]
        assert kept == [(0, 4, 3.0), (1, 2, 5.0)]
        with pytest.raises(RecordsConflict, match="UNIQUE"), s._tx(write=True) as c:
            c.execute(insert.replace("?", "{}").format(1, 5, 7.0))
        assert len(s.questionnaires("r1")) == 2


# --- movement metrics (schema v4) -------------------------------------------------------------

MOVEMENT = ("sparc", "ldlj", "movement_time_s", "peaks_per_s", "path_length_ratio")
MOVEMENT_ALL = (*MOVEMENT, "peak_speed_m_s", "n_movements")


def test_movement_metrics_are_the_ones_recorded_and_exported() -> None:
    assert records.MOVEMENT_METRICS == MOVEMENT_ALL
    known = records.PATIENT_CSV_KNOWN_METRICS
    assert [f"user_{n}" for n in MOVEMENT_ALL] == [k for k in known if k[5:] in MOVEMENT_ALL]


def test_movement_metrics_round_trip_per_user_and_in_the_patient_csv(store: Store) -> None:
    _room(store)
    store.add_patient("P01", None, "", 1.0)
    trial = _start(store, patients=[None, "P01"], users=2)
    slot1 = {
        "applied_force_n": 2.5,
        "sparc": -1.5481234567,
        "ldlj": -4.125,
        "movement_time_s": 17.25,
        "peaks_per_s": 0.7,
        "path_length_ratio": 1.0625,
        "peak_speed_m_s": 0.3,
        "n_movements": 14,
    }
    slot0 = {**dict.fromkeys(MOVEMENT_ALL), "n_movements": 0}  # a motionless hand: None
    store.finish_trial(trial.id, 30.0, "complete", {"score": 50.0}, [slot0, slot1])
    users = store.trial_metrics(trial.id)["users"]
    assert users[1] == {"slot": 1, "patient": "P01", **slot1, "n_movements": 14.0}
    assert users[0] == {
        "slot": 0,
        "patient": None,
        **dict.fromkeys(MOVEMENT_ALL),
        "n_movements": 0.0,
    }
    (row,) = csv.DictReader(io.StringIO(store.patient_csv("P01")))
    assert row["user_sparc"] == "-1.5481234567" and row["user_ldlj"] == "-4.125"
    assert row["user_movement_time_s"] == "17.25" and row["user_peaks_per_s"] == "0.7"
    assert row["user_path_length_ratio"] == "1.0625" and row["user_n_movements"] == "14.0"


def _v3_trials(s: Store) -> tuple[int, int, int]:
    """Trials as a version-3 server left them: finished with metrics (2 users), still running
    (no metrics), and finished with one movement name already there (a metric by that name was
    always allowed). Written as such a server wrote them (the store now reads and writes the
    v9 columns)."""
    _room(s)
    s.add_patient("P01", None, "", 1.0)
    done = _old_start(s, 1, users=2, patients=["P01"])
    _old_finish(s, done, 30.0, "complete", {-1: {"score": 40.0}, 0: {"applied_force_n": 3.0}})
    running = _old_start(s, 2, users=1)
    named = _old_start(s, 3, users=1)
    _old_finish(s, named, 60.0, "stopped", {-1: {"score": 1.0}, 0: {"sparc": -2.0}})
    return done, running, named


def _check_v4_upgrade(s: Store, ids: tuple[int, int, int]) -> None:
    done, running, named = ids
    nulls = dict.fromkeys(MOVEMENT_ALL)
    assert s.trial_metrics(done)["users"] == [
        {"slot": 0, "patient": "P01", "applied_force_n": 3.0, **nulls},
        {"slot": 1, "patient": None, **nulls},
    ]
    assert s.trial_metrics(done)["room"] == {"score": 40.0}
    # No results, nothing added (it can still be finished, or marked aborted).
    assert s.trial_metrics(running)["users"] == [{"slot": 0, "patient": None}]
    assert s.trial_metrics(named)["users"] == [{"slot": 0, "patient": None, **nulls, "sparc": -2.0}]
    (row,) = csv.DictReader(io.StringIO(s.patient_csv("P01")))
    assert [row[f"user_{n}"] for n in MOVEMENT_ALL] == [""] * 7
    assert row["user_applied_force_n"] == "3.0"


def test_a_version_3_database_gets_null_movement_metrics(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    path = tmp_path / "v3.db"
    monkeypatch.setattr(migrations, "MIGRATIONS", migrations.MIGRATIONS[:3])
    with Store(path) as s:
        assert s.schema_version == 3
        ids = _v3_trials(s)
    monkeypatch.undo()
    with Store(path) as s:
        assert s.schema_version == records.SCHEMA_VERSION
        _check_v4_upgrade(s, ids)
        # A trial finished after the upgrade records its own values.
        s.finish_trial(ids[1], 90.0, "complete", {}, [{"sparc": -1.75, "n_movements": 3}])
        assert s.trial_metrics(ids[1])["users"][0]["sparc"] == -1.75
    raw = sqlite3.connect(path)
    (count,) = raw.execute("SELECT COUNT(*) FROM metrics WHERE value IS NULL").fetchone()
    raw.close()
    assert count == 2 * 7 + 6  # trial 1's two slots, trial 3's slot but its sparc


# --- reopening live rooms (schema v6) -------------------------------------------------------


def test_an_open_room_is_found_with_its_progress_unexpired_tokens_and_last_trial(
    store: Store,
) -> None:
    _room(store, "r1")
    _room(store, "r2", created_s=2.0)
    _room(store, "r3", created_s=3.0)  # no progress saved: not reopenable (an older server's)
    store.add_token(_h("t0"), "r1", "terminal", 0, 500.0)
    store.add_token(_h("v"), "r1", "viewer", -1, 500.0)
    store.add_token(_h("old"), "r1", "patient", 0, 50.0)  # expired by now (100)
    plan = {"index": 0, "complete": 1, "done": [1], "answered": {}}
    store.save_progress("r1", 1, {"index": 0, "complete": 0, "done": [0], "answered": {}}, 4.0)
    store.save_progress("r1", 2, plan, 5.0)  # the later save replaces the earlier one
    store.save_progress("r2", 0, plan, 5.0)
    _start(store, "r1", number=3)  # started, its progress not saved yet: the trial counts
    store.close_room("r2", 6.0)
    (found,) = store.open_rooms(100.0)
    assert found.room.id == "r1" and found.room.config == {"users": 3}
    assert found.trials_done == 3 and found.plan == plan
    assert found.tokens == {
        _h("t0"): TokenRecord("r1", "terminal", 0, 500.0),
        _h("v"): TokenRecord("r1", "viewer", -1, 500.0),
    }
    assert store.open_rooms(100.0, ["r2", "r3"]) == [] and store.open_rooms(100.0, []) == []
    with pytest.raises(RecordsError, match="unknown room"):
        store.save_progress("nope", 0, plan, 1.0)


def test_an_unfinished_trial_is_aborted_at_its_last_flush(store: Store) -> None:
    _room(store, "r1")
    _room(store, "r2")
    flushed = _start(store, "r1")
    store.append_log(flushed.id, _log_rows(30))
    store.mark_flushed(flushed.id, 41.0)
    store.mark_flushed(flushed.id, 42.0)
    other = _start(store, "r2")  # never flushed
    assert store.abort_unfinished(99.0, room_id="r1") == [flushed.id]
    aborted = store.trial(flushed.id)
    assert aborted is not None and (aborted.status, aborted.ended_s) == ("aborted", 42.0)
    assert len(store.trial_log(flushed.id)) == 30
    still = store.trial(other.id)
    assert still is not None and still.status == "running"
    store.mark_flushed(flushed.id, 50.0)  # a finished trial's end is not moved
    assert store.abort_unfinished(100.0) == [other.id]
    ended = [store.trial(t.id) for t in (flushed, other)]
    assert [(t.status, t.ended_s) for t in ended if t] == [("aborted", 42.0), ("aborted", 100.0)]


def test_a_flush_is_written_whole_or_not_at_all(store: Store) -> None:
    """A trial's flush — log block, frames, its time — is one transaction: a server killed
    during it cannot leave rows past the flush a later abort ends the trial at."""
    _room(store)
    trial = _start(store)
    rows = _log_rows(90)
    frames = [FrameRow(k / 100, 0.1, 0.2, 0, 0) for k in range(30)]
    store.append_flush(trial.id, log_block.encode(rows), frames, 41.0)
    bad = [FrameRow(0.5, math.nan, 0.2, 0, 0)]  # refused: a NaN frame
    with pytest.raises(RecordsError):
        store.append_flush(trial.id, log_block.encode(_log_rows(10, start_seq=90)), bad, 42.0)
    assert _bits(store.trial_log(trial.id)) == _bits(rows)  # the refused flush's block is not
    assert len(store.trial_frames(trial.id)) == 30
    assert store.abort_unfinished(99.0) == [trial.id]
    ended = store.trial(trial.id)
    assert ended is not None and ended.ended_s == 41.0  # not 42.0: that flush never was


def test_a_flush_of_a_trial_no_longer_running_writes_nothing(store: Store) -> None:
    """Another node aborted the trial (it took this one for dead): what this node still hands
    over of it is dropped, so its records end where the abort put them."""
    _room(store)
    trial = _start(store)
    rows = _log_rows(30)
    assert store.append_flush(trial.id, log_block.encode(rows), [], 41.0)
    assert store.abort_unfinished(99.0, room_id="r1") == [trial.id]
    late = log_block.encode(_log_rows(30, start_seq=30))
    assert not store.append_flush(trial.id, late, [FrameRow(0.3, 0.1, 0.2, 0, 0)], 42.0)
    assert _bits(store.trial_log(trial.id)) == _bits(rows) and store.trial_frames(trial.id) == []
    ended = store.trial(trial.id)
    assert ended is not None and (ended.status, ended.ended_s) == ("aborted", 41.0)
    with pytest.raises(RecordsError, match="unknown trial"):
        store.append_flush(trial.id + 1, b"", [], 43.0)


# --- schema v7: roles, the audit log, erasure and retention (run on PostgreSQL too) ---------------


def test_roles_and_the_audit_log_round_trip(store: Store) -> None:
    from server.records import AuditEntry

    store.add_therapist("ana", "h", 1.0)
    store.add_therapist("boss", "h", 1.0, role="admin")
    ana, boss = store.therapist("ana"), store.therapist("boss")
    assert ana is not None and boss is not None and (ana.role, boss.role) == ("therapist", "admin")
    store.set_role("ana", "admin")
    assert (store.therapist("ana") or ana).is_admin
    with pytest.raises(RecordsError, match="role must be one of"):
        store.set_role("ana", "root")
    entries = [
        AuditEntry(10.0 + k, "ana", f"a{k}", "code=P01", "10.0.0.1", 200, 'ok, "quoted"')
        for k in range(3)
    ]
    ids = [store.add_audit(e) for e in entries]
    assert ids == sorted(ids) and len(set(ids)) == 3
    got = store.list_audit()
    assert [e.action for e in got] == ["a2", "a1", "a0"]  # newest first
    assert got[0] == AuditEntry(
        12.0, "ana", "a2", "code=P01", "10.0.0.1", 200, 'ok, "quoted"', ids[2]
    )
    assert [e.action for e in store.list_audit(since_s=11.0, until_s=11.5)] == ["a1"]
    assert [e.action for e in store.list_audit(limit=1)] == ["a2"]
    rows = list(csv.DictReader(io.StringIO(store.audit_csv())))
    assert [r["action"] for r in rows] == ["a0", "a1", "a2"] and rows[0]["detail"] == 'ok, "quoted"'


def test_erasing_a_patient_removes_their_part_and_keeps_the_partners(store: Store) -> None:
    for code in ("P01", "P02"):
        store.add_patient(code, None, "", 1.0)
    _room(store, "r1")
    _room(store, "r2")
    shared = _start(store, "r1", patients=("P01", "P02"), users=2)
    store.append_log(shared.id, _log_rows(40, users=2))
    store.finish_trial(shared.id, 30.0, "complete", {"score": 50.0},
                       [{"score": 1.0}, {"score": 2.0}])  # fmt: skip
    solo = _start(store, "r2", patients=("P01",), users=1)
    store.append_log(solo.id, _log_rows(10, users=1))
    store.finish_trial(solo.id, 31.0, "complete", {"score": 9.0}, [{"score": 9.0}])
    erased = store.erase_patient("P01")
    assert (erased.trials_deleted, erased.slots_removed, erased.log_rows_removed) == (1, 1, 30)
    assert store.trial(solo.id) is None and store.patient("P01") is None
    log = store.trial_log(shared.id)
    assert len(log) == 20 and {r.slot for r in log} == {1}
    assert [r.seq for r in log] == [r.seq for r in _log_rows(40, users=2) if r.slot == 1]
    m = store.trial_metrics(shared.id)
    # Slot 0 is an empty seat now: no patient, no metric; slot 1 as it was.
    assert m["room"]["score"] == 50.0
    assert m["users"] == [{"slot": 0, "patient": None}, {"slot": 1, "patient": "P02", "score": 2.0}]
    with pytest.raises(RecordsError, match="unknown patient"):
        store.erase_patient("P01")
    # Retention: the shared trial's log goes, its metrics stay.
    assert store.purge_logs(29.0) == (0, 0)
    assert store.purge_logs(40.0) == (1, 20)
    assert (
        store.trial_log(shared.id) == [] and store.trial_metrics(shared.id)["room"]["score"] == 50.0
    )
