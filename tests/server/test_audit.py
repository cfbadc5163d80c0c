"""The audit log: every state-changing endpoint and every export writes exactly one entry —
who, what, to which, from where, and the answer — whatever the outcome; administrators read it
(JSON and CSV), therapists may not; account changes on the command line are entries too."""

from __future__ import annotations

import csv
import io
import time
from pathlib import Path
from typing import Any

import aiohttp
import pytest

from haptinet.cli import main as haptinet_main
from server import auth
from server.app import make_app, open_store
from server.audit import ACTIONS, ROOM_ACTION_ROUTE
from server.keys import STORE
from server.records import AuditEntry
from tests.server.harness import USER, create_room, running_server, therapist_session

ADMIN, ADMIN_PASSWORD = "admin1", "admin password 1"


def test_every_route_that_changes_state_or_exports_has_a_named_action(tmp_path: Path) -> None:
    app = make_app(tmp_path)
    try:
        routes = {(r.method, r.resource.canonical) for r in app.router.routes() if r.resource}
    finally:
        app[STORE].close()
    changing = {(m, path) for m, path in routes if m not in ("GET", "HEAD")}
    exports = {(m, path) for m, path in routes if m == "GET" and path.endswith(("/csv", "/export"))}
    assert len(exports) == 3  # the trial's and the patient's CSV, the patient's JSON
    named = set(ACTIONS) | {("POST", ROOM_ACTION_ROUTE)}
    assert changing | exports <= named, sorted((changing | exports) - named)
    assert ("GET", "/api/audit") in ACTIONS


async def _entries(srv: Any) -> list[AuditEntry]:
    writer = srv.hub.writer
    entries: list[AuditEntry] = await writer.call(writer.store.list_audit, None, None, 10_000)
    return entries[::-1]  # oldest first


@pytest.mark.asyncio
async def test_each_state_changing_request_and_export_writes_one_entry(tmp_path: Path) -> None:
    async with running_server(tmp_path) as srv, therapist_session(srv.base) as s:
        expected: list[tuple[str, str, str, int]] = [("login", USER, "", 200)]

        async def step(
            method: str, path: str, action: str, target: str, status: int | None, **kw: Any
        ) -> Any:
            """The request; ``status`` None: whatever the room's state makes of it."""
            before = len(await _entries(srv))
            r = await s.request(method, path, **kw)
            assert status is None or r.status == status, (path, await r.text())
            status = r.status
            after = await _entries(srv)
            assert len(after) == before + 1, (path, after[before:])
            e = after[-1]
            got = (e.action, e.target, e.status, e.address)
            assert got == (action, target, status, "127.0.0.1")
            expected.append((e.action, e.actor, e.target, e.status))
            return await r.json() if r.content_type == "application/json" else await r.text()

        await step("POST", "/api/patients", "patient.create", "", 201, json={"code": "P01"})
        await step("POST", "/api/patients", "patient.create", "", 400, json={"code": "Jane Doe"})
        await step(
            "POST", "/api/patients/P01", "patient.edit", "code=P01", 200, json={"notes": "left"}
        )
        before = len(await _entries(srv))
        room = await create_room(s, users=1, condition="solo", patients=["P01"], seconds=2)
        assert [e.action for e in (await _entries(srv))[before:]] == ["room.create"]
        rid = room["room"]["id"]
        target = f"room_id={rid}"
        # A patient token answering (its phase never ended: refused, and still an entry).
        patient = room["tokens"]["patients"][0]
        before = len(await _entries(srv))
        async with aiohttp.ClientSession(srv.base) as anon:
            r = await anon.post(
                "/api/questionnaire",
                json={"phase": "baseline", "engagement": 3, "haptic_realism": 3},
                headers={"Authorization": f"Bearer {patient}"},
            )
            assert r.status >= 400
            r2 = await anon.post("/api/rooms", json={"users": 1})  # no session
            assert r2.status == 401
        q, no_session = (await _entries(srv))[before:]
        assert (q.action, q.status) == ("questionnaire.answer", r.status)
        assert q.actor == f"patient:{rid}/0"
        assert (no_session.action, no_session.actor, no_session.status) == ("room.create", "-", 401)
        # No terminal has joined: start, pause and next are refused (409); each is an entry.
        for action, status in (("start", 409), ("pause", None), ("next", None), ("stop", None),
                               ("bogus", 404), ("close", 200), ("start", 404)):  # fmt: skip
            await step("POST", f"/api/rooms/{rid}/{action}", f"room.{action}", target, status,
                       json={"skip_questionnaires": True})  # fmt: skip
        # Exports.
        await step("GET", "/api/patients/P01/csv", "export.patient_csv", "code=P01", 200)
        await step("GET", "/api/trials/999/csv", "export.trial_csv", "trial_id=999", 404)
        # Plain reads are not entries.
        before = len(await _entries(srv))
        for path in ("/api/rooms", "/api/patients", "/api/patients/P01/trials", "/api/status"):
            assert (await s.get(path)).status == 200
        assert len(await _entries(srv)) == before
        await step("POST", "/api/logout", "logout", "", 200, json={})
        assert all(actor == USER for _, actor, _, _ in expected)


@pytest.mark.asyncio
async def test_logins_are_entries_with_their_outcome_and_lockouts(tmp_path: Path) -> None:
    async with running_server(tmp_path) as srv, aiohttp.ClientSession(srv.base) as s:
        for _ in range(6):
            await s.post("/api/login", json={"username": USER, "password": "not it at all"})
        await s.post("/api/login", json={"username": "ghost", "password": "whatever 123"})
        logins = [e for e in await _entries(srv) if e.action == "login"]
        assert [(e.actor, e.status) for e in logins] == [(USER, 401)] * 5 + [(USER, 429)] + [
            ("ghost", 401)
        ]
        assert logins[0].detail == "wrong password"
        assert logins[4].detail == "wrong password; lockout of account+address for 1 s"
        assert logins[5].detail.startswith("locked out: ")
        assert logins[6].detail == "no such account"


@pytest.mark.asyncio
async def test_only_an_administrator_reads_the_audit_log(tmp_path: Path) -> None:
    store = open_store(tmp_path)
    store.add_therapist(ADMIN, auth.hash_password(ADMIN_PASSWORD, n=2**10), time.time(), "admin")
    store.close()
    async with running_server(tmp_path) as srv:
        async with therapist_session(srv.base) as s:
            r = await s.get("/api/audit")
            assert r.status == 403
        jar = aiohttp.CookieJar(unsafe=True)
        async with aiohttp.ClientSession(srv.base, cookie_jar=jar) as a:
            r = await a.post("/api/login", json={"username": ADMIN, "password": ADMIN_PASSWORD})
            assert r.status == 200
            body = await (await a.get("/api/audit")).json()
            seen = [(e["actor"], e["action"], e["status"]) for e in body["entries"]][::-1]
            assert seen == [(USER, "login", 200), (USER, "audit.read", 403), (ADMIN, "login", 200)]
            text = await (await a.get("/api/audit", params={"format": "csv"})).text()
            rows = list(csv.DictReader(io.StringIO(text)))
            # Oldest first, and the JSON read before it is an entry of its own.
            assert [r["action"] for r in rows] == ["login", "audit.read", "login", "audit.read"]
            assert rows[1]["status"] == "403" and rows[3]["actor"] == ADMIN
            assert (await a.get("/api/audit", params={"limit": "x"})).status == 400


def test_account_changes_on_the_command_line_are_entries(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    monkeypatch.setattr("sys.stdin", io.StringIO("a long password 1\n"))
    argv = ["user", "add", "boss", "--admin", "--data-dir", str(tmp_path), "--password-stdin"]
    assert haptinet_main(argv) == 0
    assert haptinet_main(["user", "role", "boss", "therapist", "--data-dir", str(tmp_path)]) == 0
    assert haptinet_main(["user", "role", "nobody", "admin", "--data-dir", str(tmp_path)]) == 1
    assert "unknown therapist 'nobody'" in capsys.readouterr().err
    store = open_store(tmp_path)
    try:
        entries = store.list_audit()[::-1]
        who = store.therapist("boss")
    finally:
        store.close()
    assert who is not None and who.role == "therapist"
    assert [(e.action, e.target, e.address) for e in entries] == [
        ("account.create", "username=boss", "local"),
        ("account.role.therapist", "username=boss", "local"),
    ]
    assert all(e.actor.startswith("cli:") for e in entries)
