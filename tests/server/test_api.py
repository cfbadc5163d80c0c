"""The HTTP API: nothing works without the right credential; therapist flows work with it."""

from __future__ import annotations

import csv
import io
from pathlib import Path

import aiohttp
import pytest

from server.app import DEFAULT_HOST
from tests.server.harness import PASSWORD, USER, create_room, running_server, therapist_session

#: Every endpoint, with a path that would exist. {room} and {trial} are filled in per test.
ENDPOINTS = [
    ("GET", "/api/me"),
    ("GET", "/api/status"),
    ("GET", "/api/rooms"),
    ("POST", "/api/rooms"),
    ("GET", "/api/rooms/{room}"),
    ("POST", "/api/rooms/{room}/start"),
    ("POST", "/api/rooms/{room}/stop"),
    ("POST", "/api/rooms/{room}/close"),
    ("GET", "/api/rooms/{room}/trials"),
    ("GET", "/api/trials/{trial}"),
    ("GET", "/api/trials/{trial}/csv"),
    ("GET", "/api/patients"),
    ("POST", "/api/patients"),
    ("GET", "/api/patients/P01/trials"),
    ("GET", "/api/patients/P01/csv"),
]


def test_the_server_binds_loopback_by_default() -> None:
    assert DEFAULT_HOST == "127.0.0.1"


@pytest.mark.asyncio
async def test_no_endpoint_works_without_a_credential(tmp_path: Path) -> None:
    async with running_server(tmp_path) as srv, therapist_session(srv.base) as s:
        room = await create_room(s, users=1, condition="solo")
        rid = room["room"]["id"]
        viewer = room["tokens"]["viewer"]
        terminal = room["tokens"]["terminals"][0]
        async with aiohttp.ClientSession(srv.base) as anon:
            for method, path in ENDPOINTS:
                url = path.format(room=rid, trial=1)
                r = await anon.request(method, url, json={})
                assert r.status == 401, (method, url, r.status)
                assert "error" in await r.json()
                # A room token is no therapist credential: only the read-only room status (and
                # the server status filtered to that room) accept it.
                for tok in (viewer, terminal):
                    r = await anon.request(
                        method, url, json={}, headers={"Authorization": f"Bearer {tok}"}
                    )
                    readable = method == "GET" and url in (f"/api/rooms/{rid}", "/api/status")
                    assert (r.status == 200) == readable, (method, url, r.status)


@pytest.mark.asyncio
async def test_a_room_token_opens_its_own_room_only(tmp_path: Path) -> None:
    async with running_server(tmp_path) as srv, therapist_session(srv.base) as s:
        a = await create_room(s, users=1, condition="solo", name="A")
        b = await create_room(s, users=1, condition="solo", name="B")
        async with aiohttp.ClientSession(srv.base) as anon:
            tok = a["tokens"]["viewer"]
            r = await anon.get(f"/api/rooms/{a['room']['id']}", params={"token": tok})
            assert r.status == 200 and (await r.json())["name"] == "A"
            r = await anon.get(f"/api/rooms/{b['room']['id']}", params={"token": tok})
            assert r.status == 401
            r = await anon.get("/api/status", params={"token": tok})
            assert [room["name"] for room in (await r.json())["rooms"]] == ["A"]


@pytest.mark.asyncio
async def test_login_logout_and_wrong_password(tmp_path: Path) -> None:
    async with running_server(tmp_path) as srv:
        jar = aiohttp.CookieJar(unsafe=True)
        async with aiohttp.ClientSession(srv.base, cookie_jar=jar) as s:
            for user, pw in ((USER, "wrong password"), ("nobody", PASSWORD)):
                r = await s.post("/api/login", json={"username": user, "password": pw})
                assert r.status == 401
                assert (await r.json())["error"] == "wrong username or password"
            assert (await s.get("/api/me")).status == 401
            r = await s.post("/api/login", json={"username": USER, "password": PASSWORD})
            assert r.status == 200
            cookie = r.cookies["haptinet_session"]
            assert cookie["httponly"] and cookie["samesite"] == "Strict"
            assert (await (await s.get("/api/me")).json()) == {"username": USER}
            assert (await s.post("/api/logout", json={})).status == 200
            assert (await s.get("/api/me")).status == 401


@pytest.mark.asyncio
async def test_state_changes_need_json(tmp_path: Path) -> None:
    async with running_server(tmp_path) as srv, therapist_session(srv.base) as s:
        r = await s.post(
            "/api/rooms",
            data="users=1",
            headers={"Content-Type": "application/x-www-form-urlencoded"},
        )
        assert r.status == 415
        r = await s.post("/api/rooms", json={"users": 9})
        assert r.status == 400 and "users" in (await r.json())["error"]


@pytest.mark.asyncio
async def test_patients_and_their_csv(tmp_path: Path) -> None:
    async with running_server(tmp_path) as srv, therapist_session(srv.base) as s:
        assert (await s.post("/api/patients", json={"code": "P01"})).status == 201
        r = await s.post("/api/patients", json={"code": "Jane Doe"})
        assert r.status == 400  # codes only: a name with a space is refused with the rule
        r = await s.post("/api/rooms", json={"users": 1, "condition": "solo", "patients": ["P99"]})
        assert r.status == 400 and "P99" in (await r.json())["error"]
        room = await create_room(s, users=1, condition="solo", patients=["P01"])
        assert room["room"]["config"]["patients"] == ["P01"]
        r = await s.get("/api/patients")
        assert [p["code"] for p in (await r.json())["patients"]] == ["P01"]
        text = await (await s.get("/api/patients/P01/csv")).text()
        assert list(csv.DictReader(io.StringIO(text))) == []  # no trials yet, but a header
        assert text.startswith("trial_id,")
        assert (await s.get("/api/patients/P02/csv")).status == 404
