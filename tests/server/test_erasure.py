"""Erasing a patient (``POST /api/patients/{code}/erase``, ``haptinet records erase-patient``)
and the retention of the 100 Hz logs (``haptinet records purge-logs``): after an erasure no
table holds the patient's trials, log rows, metrics or answers, their CSV answers 404, their
partners' records stand, and the audit entry remains."""

from __future__ import annotations

import io
import json
import sqlite3
import time
from pathlib import Path

import aiohttp
import pytest

from game import protocol as p
from game.conditions import Condition
from haptinet.cli import main as haptinet_main
from server import auth
from server.app import DB_NAME, open_store
from server.config import RoomConfig
from server.hub import Hub
from server.records import Store
from server.room import Room
from tests.server.harness import running_server, therapist_session

ADMIN, ADMIN_PASSWORD = "admin1", "admin password 1"


def _play(room: Room, start: float, n: int, slots: int) -> float:
    t = start
    for k in range(n):
        t = start + 0.01 * (k + 1)
        for slot in range(slots):
            room.on_state(slot, p.State(k, t, 0.01 * slot, 0.0, 0.0, 0.0, 1.5, 0), t)
        room.tick(t)
    return t + 0.5


async def _records(data: Path) -> tuple[int, int]:
    """A shared trial (P01 in slot 0, P02 in slot 1) with an answer of each, and a solo trial of
    P01; their trial ids."""
    store = open_store(data)
    store.add_therapist(ADMIN, auth.hash_password(ADMIN_PASSWORD, n=2**10), 0.0, "admin")
    for code in ("P01", "P02"):
        store.add_patient(code, None, "", 0.0)
    hub = Hub(store)
    try:
        now = hub.now()
        pair, _ = hub.create_room(
            RoomConfig(users=2, countdown_s=0.0, seconds=2.0, patients=("P01", "P02")), None
        )
        solo, _ = hub.create_room(
            RoomConfig(
                users=1, condition=Condition.SOLO, countdown_s=0.0, seconds=2.0, patients=("P01",)
            ),
            None,
        )
        for room, slots in ((pair, 2), (solo, 1)):
            for s in range(slots):
                room.on_join(s, 10 * slots + s, now)
            room.start_trial(now)
            hub.drain(room)
            now = _play(room, now, 210, slots)
            hub.drain(room)
        await hub.flush_records()
        shared = store.list_trials(room_id=pair.id)[0].id
        alone = store.list_trials(room_id=solo.id)[0].id
        phase = store.list_trials(room_id=pair.id)[0].phase
        for slot in (0, 1):
            store.add_questionnaire(pair.id, phase, slot, {"engagement": 4, "haptic_realism": 3,
                                    "cooperation_difficulty": 2, "cooperation_realism": 3},
                                    time.time())  # fmt: skip
    finally:
        await hub.shutdown()
        store.close()
    return shared, alone


def _rows(db: Path, sql: str, *args: object) -> list[tuple[object, ...]]:
    c = sqlite3.connect(db)
    try:
        return c.execute(sql, args).fetchall()
    finally:
        c.close()


@pytest.mark.asyncio
async def test_an_erased_patient_is_in_no_table_and_the_partner_s_records_stand(
    tmp_path: Path,
) -> None:
    shared, alone = await _records(tmp_path)
    db = tmp_path / DB_NAME
    store = Store(db)
    partner_log = [r for r in store.trial_log(shared) if r.slot == 1]
    partner_metrics = store.trial_metrics(shared)["users"][1]
    room_metrics = store.trial_metrics(shared)["room"]
    store.close()
    assert partner_log and any(r.slot == 0 for r in Store(db).trial_log(shared))

    async with running_server(tmp_path) as srv:
        async with therapist_session(srv.base) as s:  # a therapist may not erase
            assert (await s.post("/api/patients/P01/erase", json={"confirm": "P01"})).status == 403
        jar = aiohttp.CookieJar(unsafe=True)
        async with aiohttp.ClientSession(srv.base, cookie_jar=jar) as a:
            r = await a.post("/api/login", json={"username": ADMIN, "password": ADMIN_PASSWORD})
            assert r.status == 200
            # Before: everything about P01, and nothing of P02's, in the JSON export.
            doc = await (await a.get("/api/patients/P01/export")).json()
            assert doc["patient"]["code"] == "P01"
            assert sorted(t["id"] for t in doc["trials"]) == sorted((shared, alone))
            for t in doc["trials"]:
                slot = t["log"]["fields"].index("slot")
                assert t["log"]["rows"] and {row[slot] for row in t["log"]["rows"]} == {0}
            assert [q["slot"] for q in doc["questionnaires"]] == [0]
            r = await a.post("/api/patients/P01/erase", json={"confirm": "P02"})
            assert r.status == 400 and "cannot be undone" in (await r.json())["error"]
            r = await a.post("/api/patients/P01/erase", json={"confirm": "P01"})
            assert r.status == 200, await r.text()
            said = await r.json()
            assert (said["trials_deleted"], said["slots_removed"]) == (1, 1)
            assert said["questionnaires_removed"] == 1 and said["rooms_updated"] == 2
            assert (await a.get("/api/patients/P01/csv")).status == 404
            assert (await a.get("/api/patients/P01/export")).status == 404
            assert (await a.get(f"/api/trials/{alone}")).status == 404
            assert (await a.post("/api/patients/P01/erase", json={"confirm": "P01"})).status == 404
            audit = (await (await a.get("/api/audit")).json())["entries"]
            erases = [e for e in audit if e["action"] == "patient.erase"]
            assert [(e["actor"], e["target"], e["status"]) for e in erases][::-1] == [
                ("ther", "code=P01", 403), (ADMIN, "code=P01", 400), (ADMIN, "code=P01", 200),
                (ADMIN, "code=P01", 404),
            ]  # fmt: skip

    # No table holds P01: the solo trial is gone whole, the shared one has no slot-0 part.
    assert _rows(db, "SELECT * FROM patients WHERE code = 'P01'") == []
    tables = [r[0] for r in _rows(db, "SELECT name FROM sqlite_master WHERE type = 'table'")]
    for table in tables:
        cols = [r[1] for r in _rows(db, f"PRAGMA table_info({table})")]
        if "trial_id" in cols:
            assert _rows(db, f"SELECT 1 FROM {table} WHERE trial_id = ?", alone) == [], table
        if "trial_id" in cols and "slot" in cols:
            assert _rows(db, f"SELECT 1 FROM {table} WHERE trial_id = ? AND slot = 0", shared) == []
    assert _rows(db, "SELECT 1 FROM trials WHERE id = ?", alone) == []
    assert all("P01" not in str(r[0]) for r in _rows(db, "SELECT config FROM rooms"))
    store = Store(db)
    try:
        log = store.trial_log(shared)
        assert {r.slot for r in log} == {1} and log == partner_log  # the partner's, untouched
        m = store.trial_metrics(shared)
        assert m["users"][1] == partner_metrics and m["room"] == room_metrics
        assert [q["slot"] for q in store.questionnaires()] == [1]
        assert [pt.code for pt in store.list_patients()] == ["P02"]
    finally:
        store.close()


@pytest.mark.asyncio
async def test_the_command_asks_for_the_code_again_and_purge_keeps_the_metrics(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    shared, alone = await _records(tmp_path)
    out = tmp_path / "P02.json"
    argv = ["records", "export-patient", "P02", "--data-dir", str(tmp_path), "--out", str(out)]
    assert haptinet_main(argv) == 0
    assert f"P02: 1 trials written to {out}" in capsys.readouterr().out
    doc = json.loads(out.read_text())
    assert [t["id"] for t in doc["trials"]] == [shared] and doc["trials"][0]["slot"] == 1
    monkeypatch.setattr("sys.stdin", io.StringIO("P0\n"))
    argv = ["records", "erase-patient", "P02", "--data-dir", str(tmp_path)]
    assert haptinet_main(argv) == 1
    assert "nothing erased" in capsys.readouterr().err
    monkeypatch.setattr("sys.stdin", io.StringIO("P02\n"))
    assert haptinet_main(argv) == 0
    assert "P02: 0 trials deleted, 1 shared trials' slots removed" in capsys.readouterr().out
    # Retention: nothing ended more than a day ago; everything ended before now.
    purge = ["records", "purge-logs", "--data-dir", str(tmp_path), "--older-than"]
    assert haptinet_main([*purge, "1"]) == 0
    assert capsys.readouterr().out.startswith("0 trials' logs purged")
    store = Store(tmp_path / DB_NAME)
    metrics = {t: store.trial_metrics(t) for t in (shared, alone)}
    store.close()
    # The trials above ended seconds ahead of the wall clock (they ran in virtual time): purge
    # everything that ended before an hour from now.
    store = Store(tmp_path / DB_NAME)
    assert store.purge_logs(time.time() + 3600.0)[0] == 2
    store.close()
    store = Store(tmp_path / DB_NAME)
    try:
        for t in (shared, alone):
            assert store.trial_log(t) == [] and store.trial_frames(t) == []
            assert store.trial_metrics(t) == metrics[t]
        actions = [e.action for e in store.list_audit()][::-1]
    finally:
        store.close()
    assert actions == ["export.patient_json", "patient.erase", "records.purge_logs"]
