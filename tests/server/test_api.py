"""The HTTP API: nothing works without the right credential; therapist flows work with it."""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import csv
import io
import ipaddress
import signal
import socket
from pathlib import Path

import aiohttp
import pytest

from server.app import serve
from server.cli import configure_serve
from server.openapi import OPERATIONS
from tests.server.harness import PASSWORD, USER, create_room, running_server, therapist_session

#: Every endpoint that needs a credential, from the API's own document (server.openapi), with
#: paths that would exist: {room} and {trial} are filled in per test, each room action named.
#: (GET /api/me answers everyone — {"username": null} without a session — and is tested below.)
_FILL = {
    "{room_id}": "{room}",
    "{trial_id}": "{trial}",
    "{code}": "P01",
    "{slot}": "0",
    "{username}": "someone",
}


def _concrete(path: str) -> list[str]:
    for k, v in _FILL.items():
        path = path.replace(k, v)
    actions = ("start", "next", "pause", "stop", "close")
    return [path.replace("{action}", a) for a in actions] if "{action}" in path else [path]


ENDPOINTS = [
    (op.method, concrete)
    for op in OPERATIONS
    if op.access not in ("public", "metrics")
    for concrete in _concrete(op.path)
] + [("GET", "/ws/dashboard")]  # the room list pushed: refused before any upgrade


def _listening(port: int) -> list[str]:
    """The local addresses of the TCP sockets listening on ``port`` (Linux /proc/net)."""
    found = []
    for table in ("/proc/net/tcp", "/proc/net/tcp6"):
        with open(table) as f:
            next(f)  # the header
            for line in f:
                local, _remote, st = line.split()[1:4]
                addr, port_hex = local.rsplit(":", 1)
                if st == "0A" and int(port_hex, 16) == port:  # 0A: LISTEN
                    raw = bytes.fromhex(addr)
                    # /proc prints each 32-bit word in host (little-endian) byte order.
                    words = b"".join(raw[i : i + 4][::-1] for i in range(0, len(raw), 4))
                    family = socket.AF_INET if len(raw) == 4 else socket.AF_INET6
                    found.append(socket.inet_ntop(family, words))
    return found


@pytest.mark.asyncio
async def test_the_server_binds_loopback_by_default(tmp_path: Path) -> None:
    parser = argparse.ArgumentParser()
    configure_serve(parser)
    args = parser.parse_args([])  # what `haptinet serve` does when given no --host
    with socket.socket() as probe:
        probe.bind(("127.0.0.1", 0))
        port = probe.getsockname()[1]
    ready = asyncio.Event()
    task = asyncio.create_task(serve(tmp_path, args.host, port, ready=ready))
    try:
        await asyncio.wait_for(ready.wait(), 10.0)
        addresses = _listening(port)
        assert addresses, f"nothing listens on port {port}"
        assert all(ipaddress.ip_address(a).is_loopback for a in addresses), addresses
    finally:
        task.cancel()
        with contextlib.suppress(asyncio.CancelledError):
            await task
        loop = asyncio.get_running_loop()
        for sig in (signal.SIGINT, signal.SIGTERM):  # serve() installed these on this loop
            loop.remove_signal_handler(sig)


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
                # the server status filtered to that room) accept it, and a terminal's its own
                # physiological stream report (an empty one here: JSON {}).
                for tok in (viewer, terminal):
                    r = await anon.request(
                        method, url, json={}, headers={"Authorization": f"Bearer {tok}"}
                    )
                    readable = method == "GET" and url in (f"/api/rooms/{rid}", "/api/status")
                    readable |= tok == terminal and url == "/api/terminal/physio/status"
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
            assert (await (await s.get("/api/me")).json()) == {"username": None, "role": None}
            r = await s.post("/api/login", json={"username": USER, "password": PASSWORD})
            assert r.status == 200
            cookie = r.cookies["haptinet_session"]
            assert cookie["httponly"] and cookie["samesite"] == "Strict"
            assert (await (await s.get("/api/me")).json()) == {
                "username": USER,
                "role": "therapist",
            }
            assert (await s.post("/api/logout", json={})).status == 200
            assert (await (await s.get("/api/me")).json()) == {"username": None, "role": None}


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


@pytest.mark.asyncio
async def test_links_qr_plan_results_and_questionnaire(tmp_path: Path) -> None:
    from tests.server.harness import hello, recv_until, state_frame

    async with running_server(tmp_path) as srv, therapist_session(srv.base) as s:
        assert (await s.post("/api/patients", json={"code": "P01"})).status == 201
        r = await s.post("/api/patients/P01", json={"notes": "left hemiparesis"})
        assert (await r.json())["notes"] == "left hemiparesis"
        room = await create_room(
            s,
            users=2,
            countdown_s=0,
            seconds=2,
            predictor="cvmp",
            autostart=True,
            rest_s=0,
            patients=["P01", ""],
            plan=[
                {"phase": "baseline", "condition": "solo", "trials": 1},
                {"phase": "training", "condition": "haptic", "trials": 1},
            ],
        )
        rid = room["room"]["id"]
        links = await (await s.get(f"/api/rooms/{rid}/links")).json()
        assert [t["token"] for t in links["terminals"]] == room["tokens"]["terminals"]
        assert links["patients"][1]["url"].endswith(
            f"/patient?token={room['tokens']['patients'][1]}"
        )
        r = await s.get(f"/api/rooms/{rid}/qr/0.svg")
        assert r.status == 200 and r.content_type == "image/svg+xml"
        assert (await r.text()).lstrip().startswith(("<?xml", "<svg"))
        assert (await s.get(f"/api/rooms/{rid}/qr/5.svg")).status == 404
        conns = [(await hello(srv.ws_base, t))[0] for t in room["tokens"]["terminals"]]
        for phase_users in (1, 2):  # baseline: solo games of 1; training: the shared game of 2
            starts = [await recv_until(c, "start") for c in conns]
            assert [m["users"] for m in starts] == [phase_users, phase_users]
            k = 0
            while True:
                k += 1
                now = srv.hub.now()
                for i, c in enumerate(conns):
                    await c.send(state_frame(k, now, 0.01 * i, 2.0))
                st = await (await s.get(f"/api/rooms/{rid}")).json()
                if st["trial"] is None or st["trial"]["number"] != starts[0]["trial"]:
                    break
                await asyncio.sleep(0.02)
        await srv.hub.flush_records()
        patient = room["tokens"]["patients"][0]
        viewer = room["tokens"]["viewer"]
        answers = {
            "phase": "training",
            "engagement": 5,
            "haptic_realism": 4,
            "cooperation_difficulty": 2,
            "cooperation_realism": 4,
        }
        async with aiohttp.ClientSession(srv.base) as anon:
            r = await anon.post(
                "/api/questionnaire", json=answers, headers={"Authorization": f"Bearer {viewer}"}
            )
            assert r.status == 401  # a viewer cannot answer for a patient
            r = await anon.post(
                "/api/questionnaire",
                json={**answers, "engagement": 9},
                headers={"Authorization": f"Bearer {patient}"},
            )
            assert r.status == 400 and "1 to 5" in (await r.json())["error"]
            r = await anon.post(
                "/api/questionnaire", json=answers, headers={"Authorization": f"Bearer {patient}"}
            )
            assert r.status == 201
        res = await (await s.get(f"/api/rooms/{rid}/results")).json()
        assert [p["phase"] for p in res["phases"]] == ["baseline", "training"]
        assert [p["summary"]["complete_trials"] for p in res["phases"]] == [1, 1]
        assert [p["condition"] for p in res["phases"]] == ["solo", "haptic"]
        assert res["phases"][1]["questionnaires"][0]["engagement"] == 5
        b, t = (p["summary"]["score"] for p in res["phases"])
        assert res["improvement"]["baseline_to_training_score"] == pytest.approx(t - b)
        hist = await (await s.get("/api/patients/P01/trials")).json()
        assert [h["phase"] for h in hist["trials"]] == ["baseline", "training"]
        assert hist["trials"][1]["questionnaire"]["haptic_realism"] == 4
        assert hist["trials"][0]["metrics"]["user"]["slot"] == 0
        text = await (await s.get("/api/patients/P01/csv")).text()
        rows = list(csv.DictReader(io.StringIO(text)))
        assert [r["q_engagement"] for r in rows] == ["", "5"]
        st = await (await s.get(f"/api/rooms/{rid}")).json()
        assert st["phase"] is None  # the plan is complete
        r = await s.post(f"/api/rooms/{rid}/next", json={})
        assert r.status == 409 and "plan is complete" in (await r.json())["error"]
