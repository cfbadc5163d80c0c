"""Who reads what (server.access): a therapist reads their own rooms and patients and those shared
with them, an administrator everything; accounts are managed over the API (server.accounts).

The wrong therapist's walk goes over every operation of the API's own document
(server.openapi.OPERATIONS), so an endpoint added later is walked too.
"""

from __future__ import annotations

import json
import time
from collections.abc import AsyncIterator
from contextlib import asynccontextmanager
from pathlib import Path
from typing import Any

import aiohttp
import pytest

from server import auth
from server.openapi import OPERATIONS
from tests.server.harness import USER, Running, create_room, running_server, therapist_session

OTHER, BOSS, OTHER_PW, BOSS_PW = "other", "boss", "other's password", "the boss's password"
#: Marks the owner's records carry (room name, patient notes, trial trajectory): none of them
#: may reach the other therapist in any answer.
SECRET = "SECRET"


@asynccontextmanager
async def session(base: str, user: str, password: str) -> AsyncIterator[aiohttp.ClientSession]:
    async with aiohttp.ClientSession(base, cookie_jar=aiohttp.CookieJar(unsafe=True)) as s:
        r = await s.post("/api/login", json={"username": user, "password": password})
        assert r.status == 200, await r.text()
        yield s


async def _accounts(srv: Running) -> None:
    w = srv.hub.writer
    for user, pw, role in ((OTHER, OTHER_PW, "therapist"), (BOSS, BOSS_PW, "admin")):
        hashed = auth.hash_password(pw, n=2**10)
        await w.call(w.store.add_therapist, user, hashed, time.time(), role)


@asynccontextmanager
async def clinic(tmp_path: Path) -> AsyncIterator[tuple[Running, aiohttp.ClientSession]]:
    """A server with three accounts (the owner, logged in; OTHER, a therapist; BOSS, an admin)."""
    async with running_server(tmp_path) as srv, therapist_session(srv.base) as owner:
        await _accounts(srv)
        yield srv, owner


async def _owned(srv: Running, s: aiohttp.ClientSession) -> dict[str, Any]:
    """The owner's patient, live room (the patient seated) and a recorded trial in it."""
    r = await s.post("/api/patients", json={"code": "P01", "notes": f"{SECRET} notes"})
    assert r.status == 201, await r.text()
    room = await create_room(s, users=1, condition="solo", name=f"{SECRET} room", patients=["P01"])
    rid = room["room"]["id"]
    w = srv.hub.writer
    rec = await w.call(
        w.store.start_trial, rid, 1, "solo", 10.0, "cvmp", "0ms", 1, 20.0, f"{SECRET}-sine", 7,
        time.time(), ["P01"],
    )  # fmt: skip
    await w.call(
        w.store.finish_trial, rec.id, time.time(), "complete", {"score": 50.0}, [{"score": 50.0}]
    )
    return {"room": rid, "trial": rec.id, "code": "P01"}


def _fill(path: str, owned: dict[str, Any], action: str) -> str:
    return (
        path.replace("{room_id}", owned["room"])
        .replace("{trial_id}", str(owned["trial"]))
        .replace("{code}", owned["code"])
        .replace("{slot}", "0")
        .replace("{username}", USER)
        .replace("{action}", action)
    )


#: Bodies that would succeed for someone allowed (so a refusal is the access rule's, not a
#: malformed request's).
BODIES: dict[str, dict[str, Any]] = {
    "/api/patients/{code}": {"notes": "overwritten"},
    "/api/patients/{code}/erase": {"confirm": "P01"},
    "/api/rooms/{room_id}/share": {"username": OTHER},
    "/api/patients/{code}/share": {"username": OTHER},
    "/api/rooms": {"users": 1, "condition": "solo", "patients": ["P01"]},
    "/api/patients": {"code": "P01", "notes": "mine now"},
    "/api/therapists": {"username": "newcomer", "password": "a long enough one"},
    "/api/therapists/{username}/password": {"password": "a long enough one"},
}


@pytest.mark.asyncio
async def test_the_wrong_therapist_reads_and_changes_nothing_through_any_endpoint(
    tmp_path: Path,
) -> None:
    async with clinic(tmp_path) as (srv, owner):
        owned = await _owned(srv, owner)
        before = await (await owner.get(f"/api/rooms/{owned['room']}")).json()
        walked = []
        async with session(srv.base, OTHER, OTHER_PW) as other:
            for op in OPERATIONS:
                if op.access in ("public", "metrics", "patient_token", "terminal_token"):
                    continue  # no therapist session involved (tests/server/test_api.py)
                if op.path == "/api/password":
                    continue  # one's own account only: below
                actions = ("start", "stop", "close") if "{action}" in op.path else ("",)
                for action in actions:
                    url = _fill(op.path, owned, action)
                    body = BODIES.get(op.path, {})
                    r = await other.request(op.method, url, json=body)
                    text = await r.text()
                    walked.append((op.method, url, r.status))
                    assert SECRET not in text, (op.method, url, text)
                    if op.access == "admin":
                        assert r.status == 403, (op.method, url, r.status)
                    elif "{" in op.path:  # names the owner's room, trial or patient
                        assert r.status == 404, (op.method, url, r.status, text)
                    elif op.path == "/api/rooms" and op.method == "POST":  # seating P01
                        assert r.status == 400 and "unknown patient code 'P01'" in text, text
                    elif op.path == "/api/patients" and op.method == "POST":
                        # Codes are unique in the records: that this one is taken is all the
                        # answer says (a pseudonymous code, no record of the patient's).
                        assert r.status == 400 and "already exists" in text, text
                    else:  # the lists: the other's are empty
                        assert r.status == 200, (url, text)
                        data = json.loads(text)
                        assert not data.get("rooms") and not data.get("live"), data
                        assert not data.get("closed") and not data.get("patients"), data
        # Nothing of the owner's changed: the room was not started, stopped nor closed, the
        # notes are the owner's, the patient is still there.
        r = await owner.get(f"/api/rooms/{owned['room']}")
        assert r.status == 200 and (await r.json())["state"] == before["state"] == "lobby"
        r = await owner.get("/api/patients")
        assert [p["notes"] for p in (await r.json())["patients"]] == [f"{SECRET} notes"]
        assert len(walked) >= 25, walked


@pytest.mark.asyncio
async def test_a_shared_room_and_patient_are_read_by_the_colleague_and_an_admin_reads_all(
    tmp_path: Path,
) -> None:
    async with clinic(tmp_path) as (srv, owner):
        owned = await _owned(srv, owner)
        rid, tid = owned["room"], owned["trial"]
        async with session(srv.base, OTHER, OTHER_PW) as other:
            # Only the owner (or an administrator) shares; not a colleague for themself.
            r = await other.post(f"/api/rooms/{rid}/share", json={"username": OTHER})
            assert r.status == 404
            r = await owner.post(f"/api/rooms/{rid}/share", json={"username": "nobody"})
            assert r.status == 400 and "unknown therapist 'nobody'" in await r.text()
            r = await owner.post(f"/api/rooms/{rid}/share", json={"username": OTHER})
            assert r.status == 200, await r.text()
            # The room and its trial are the colleague's to read now; the patient is not yet.
            assert (await other.get(f"/api/rooms/{rid}")).status == 200
            assert (await other.get(f"/api/trials/{tid}")).status == 200
            assert [r["id"] for r in (await (await other.get("/api/rooms")).json())["live"]] == [
                rid
            ]
            assert (await other.get("/api/patients/P01/trials")).status == 404
            # A colleague who reads a shared room may not share it on.
            r = await other.post(f"/api/rooms/{rid}/share", json={"username": BOSS})
            assert r.status == 403
            r = await owner.post("/api/patients/P01/share", json={"username": OTHER})
            assert r.status == 200, await r.text()
            r = await other.get("/api/patients/P01/trials")
            assert r.status == 200 and [t["id"] for t in (await r.json())["trials"]] == [tid]
            assert [
                p["code"] for p in (await (await other.get("/api/patients")).json())["patients"]
            ] == ["P01"]
        async with session(srv.base, BOSS, BOSS_PW) as boss:
            assert (await boss.get(f"/api/trials/{tid}/csv")).status == 200
            listed = (await (await boss.get("/api/rooms")).json())["live"]
            assert [r["id"] for r in listed] == [rid]


async def _events(ws: aiohttp.ClientWebSocketResponse, until: str) -> list[dict[str, Any]]:
    """The stream's messages up to and including the first room event naming ``until``."""
    seen = []
    while True:
        msg = json.loads((await ws.receive(timeout=5.0)).data)
        seen.append(msg)
        if until in (msg.get("room", {}).get("name"), msg.get("room_id")):
            return seen


@pytest.mark.asyncio
async def test_each_dashboard_is_pushed_only_the_rooms_its_account_may_read(
    tmp_path: Path,
) -> None:
    async with (
        clinic(tmp_path) as (srv, owner),
        session(srv.base, OTHER, OTHER_PW) as other,
        session(srv.base, BOSS, BOSS_PW) as boss,
    ):
        streams = [await s.ws_connect("/ws/dashboard") for s in (owner, other, boss)]
        for ws in streams:
            assert json.loads((await ws.receive(timeout=5.0)).data)["type"] == "welcome"
        mine = await create_room(owner, users=1, condition="solo", name="mine")
        await create_room(other, users=1, condition="solo", name="theirs")
        # The events of one server come in order: by the time the colleague hears of their
        # own room, they would have heard of the owner's, had it been pushed to them.
        heard = await _events(streams[1], "theirs")
        assert "mine" not in json.dumps(heard), heard
        assert {m["room"]["name"] for m in await _events(streams[0], "mine")} == {"mine"}
        boss_heard = await _events(streams[2], "theirs")
        assert {"mine", "theirs"} <= {m.get("room", {}).get("name") for m in boss_heard}
        # Shared: the colleague is pushed the room now, and its closing later.
        r = await owner.post(f"/api/rooms/{mine['room']['id']}/share", json={"username": OTHER})
        assert r.status == 200
        shared = await _events(streams[1], "mine")
        assert shared[-1]["type"] in ("room_changed", "room_created"), shared
        r = await owner.post(f"/api/rooms/{mine['room']['id']}/close", json={})
        assert r.status == 200
        closed = await _events(streams[1], mine["room"]["id"])
        assert closed[-1]["type"] == "room_closed"
        for ws in streams:
            await ws.close()


@pytest.mark.asyncio
async def test_an_administrator_creates_accounts_and_resets_a_password(tmp_path: Path) -> None:
    async with running_server(tmp_path) as srv:
        await _accounts(srv)
        async with session(srv.base, OTHER, OTHER_PW) as other:
            assert (await other.get("/api/therapists")).status == 403
            async with session(srv.base, BOSS, BOSS_PW) as boss:
                listed = (await (await boss.get("/api/therapists")).json())["therapists"]
                assert {(a["username"], a["role"]) for a in listed} == {
                    (USER, "therapist"),
                    (OTHER, "therapist"),
                    (BOSS, "admin"),
                }
                short = {"username": "new", "password": "short"}
                r = await boss.post("/api/therapists", json=short)
                assert r.status == 400 and "at least 8" in await r.text()
                r = await boss.post(
                    "/api/therapists", json={"username": OTHER, "password": "long enough!"}
                )
                assert r.status == 409
                # The colleague forgot their password: reset, and their open session ends.
                r = await boss.post(
                    f"/api/therapists/{OTHER}/password", json={"password": "a fresh one!"}
                )
                assert r.status == 200 and (await r.json())["sessions_ended"] == 1
                audit = (await (await boss.get("/api/audit")).json())["entries"]
            assert (await other.get("/api/rooms")).status == 401
        async with session(srv.base, OTHER, "a fresh one!") as other:
            assert (await other.get("/api/rooms")).status == 200
            # One's own change: the current password first; this session goes on.
            r = await other.post(
                "/api/password", json={"old_password": "wrong", "new_password": "another one!"}
            )
            assert r.status == 403
            r = await other.post(
                "/api/password",
                json={"old_password": "a fresh one!", "new_password": "another one!"},
            )
            assert r.status == 200, await r.text()
            assert (await other.get("/api/rooms")).status == 200
        async with aiohttp.ClientSession(srv.base) as anon:
            r = await anon.post("/api/login", json={"username": OTHER, "password": "a fresh one!"})
            assert r.status == 401
        # The reset is in the audit log, by whom and of whom, without the password.
        reset = [e for e in audit if e["action"] == "account.password_reset"]
        assert len(reset) == 1 and reset[0]["actor"] == BOSS
        assert OTHER in reset[0]["target"] and "fresh" not in json.dumps(audit)
