"""Bad input on the terminal socket: each case gets a clear error and a closed connection, and the
room and the other users go on. A real server on loopback, scripted terminals.

Every test runs on both event loops the server may run on (``haptinet serve --event-loop``):
asyncio's own and uvloop, the default where it is installed (tests/server/conftest.py)."""

from __future__ import annotations

import asyncio
import dataclasses
import itertools
import time
from pathlib import Path

import aiohttp
import orjson
import pytest
from websockets.asyncio.client import ClientConnection, connect
from websockets.exceptions import ConnectionClosed

from game import protocol as p
from tests.server.harness import (
    create_room,
    hello,
    recv_until,
    running_server,
    state_frame,
    therapist_session,
)


async def _error_and_close(ws: ClientConnection) -> tuple[dict[str, object], int | None]:
    """Read until the error frame, then the close; return both."""
    err: dict[str, object] = {}
    try:
        while True:
            msg = orjson.loads(await asyncio.wait_for(ws.recv(), 5))
            if msg["type"] == "error":
                err = msg
    except ConnectionClosed as exc:
        return err, exc.rcvd.code if exc.rcvd else None


BAD_FRAMES: list[tuple[str | bytes, str, int]] = [
    ("{not json", "malformed", 1007),
    (
        '{"type": "state", "seq": "one", "t": 0, "x": 0, "v": 0, "bx": 0, "bv": 0, "f": 0, '
        '"flags": 0}',
        "bad_field",
        1007,
    ),
    (
        '{"type": "state", "seq": 1, "t": NaN, "x": 0, "v": 0, "bx": 0, "bv": 0, "f": 0, '
        '"flags": 0}',
        "malformed",
        1007,
    ),
    (
        '{"type": "state", "seq": 1, "t": 0, "x": 1e999, "v": 0, "bx": 0, "bv": 0, "f": 0, '
        '"flags": 0}',
        "malformed",
        1007,
    ),
    ('{"type": "ping", "id": 1, "t0": 0, "pad": "' + "x" * 8000 + '"}', "too_big", 1009),
    (b"\x00\x01binary", "malformed", 1007),
    ('{"type": "start", "trial": 1}', "bad_field", 1007),
    ('{"type": "stop", "reason": "I am a terminal"}', "unexpected", 1008),
]


@pytest.mark.asyncio
@pytest.mark.parametrize(("frame", "code", "close"), BAD_FRAMES, ids=[c for _, c, _ in BAD_FRAMES])
async def test_bad_frames_close_only_the_offender(
    tmp_path: Path, frame: str | bytes, code: str, close: int
) -> None:
    async with running_server(tmp_path) as srv, therapist_session(srv.base) as s:
        room = await create_room(s, users=3, countdown_s=0, seconds=30, predictor="cvmp")
        toks = room["tokens"]["terminals"]
        rid = room["room"]["id"]
        conns = [(await hello(srv.ws_base, t))[0] for t in toks]
        assert (await s.post(f"/api/rooms/{rid}/start", json={})).status == 200
        for c in conns:
            await recv_until(c, "start")
        bad, good_a, good_b = conns
        await bad.send(frame)
        err, close_code = await _error_and_close(bad)
        assert err.get("code") == code and err.get("message")
        assert close_code == close
        # The room goes on: the two others still relay to each other.
        now = srv.hub.now()
        await good_a.send(state_frame(1, now, 0.05))
        got = await recv_until(good_b, "partner")
        assert got["slot"] == 1 and got["x"] == 0.05
        status = await (await s.get(f"/api/rooms/{rid}")).json()
        assert status["state"] == "running"
        assert [t["connected"] for t in status["terminals"]] == [False, True, True]


@pytest.mark.asyncio
async def test_hello_errors(tmp_path: Path) -> None:
    async with running_server(tmp_path) as srv, therapist_session(srv.base) as s:
        a = await create_room(s, users=1, condition="solo")
        b = await create_room(s, users=1, condition="solo")
        # A protocol version older than any this server speaks.
        ws, first = await hello(srv.ws_base, a["tokens"]["terminals"][0], protocol=0)
        assert first["type"] == "error" and first["code"] == "version"
        assert "protocol 1–2" in first["message"]
        # A made-up token.
        ws, first = await hello(srv.ws_base, "x" * 43)
        assert first == {"type": "error", "code": "auth", "message": "unknown or expired token"}
        # A viewer token on the terminal endpoint, a terminal token on the view endpoint.
        ws, first = await hello(srv.ws_base, a["tokens"]["viewer"])
        assert first["code"] == "auth" and "viewer" in first["message"]
        ws, first = await hello(srv.ws_base, a["tokens"]["terminals"][0], endpoint="view")
        assert first["code"] == "auth"
        # A state before hello.
        ws = await connect(f"{srv.ws_base}/ws/terminal")
        await ws.send(state_frame(1, 0.0))
        err, code = await _error_and_close(ws)
        assert err["code"] == "unexpected" and code == 1008
        # Each room's token opens its own room only.
        ws, first = await hello(srv.ws_base, b["tokens"]["terminals"][0])
        assert first["type"] == "welcome" and first["room"] == b["room"]["id"]
        await ws.close()


@pytest.mark.asyncio
async def test_a_flood_is_cut_off_and_the_partner_goes_on(tmp_path: Path) -> None:
    async with running_server(tmp_path) as srv, therapist_session(srv.base) as s:
        room = await create_room(s, users=2, countdown_s=0, seconds=30, predictor="cvmp")
        rid = room["room"]["id"]
        a, _ = await hello(srv.ws_base, room["tokens"]["terminals"][0])
        b, _ = await hello(srv.ws_base, room["tokens"]["terminals"][1])
        await s.post(f"/api/rooms/{rid}/start", json={})
        await recv_until(a, "start")
        frame = p.encode(p.Ping(1, 0.0)).decode()
        try:
            for _ in range(1000):
                await a.send(frame)
        except ConnectionClosed:
            pass
        err, code = await _error_and_close(a)
        assert err.get("code") == "flood" and code == 1008
        await b.send(state_frame(1, srv.hub.now()))
        status = await (await s.get(f"/api/rooms/{rid}")).json()
        assert status["state"] == "running"
        assert status["terminals"][1]["connected"]


@pytest.mark.asyncio
async def test_a_viewer_is_read_only(tmp_path: Path) -> None:
    async with running_server(tmp_path) as srv, therapist_session(srv.base) as s:
        room = await create_room(s, users=1, condition="solo")
        ws, first = await hello(srv.ws_base, room["tokens"]["viewer"], endpoint="view")
        assert first["type"] == "welcome" and first["role"] == "viewer"
        await ws.send(state_frame(1, 0.0))
        err, code = await _error_and_close(ws)
        assert err["code"] == "unexpected" and "read-only" in str(err["message"])
        assert code == 1008


@pytest.mark.asyncio
async def test_an_exception_in_one_room_closes_that_room_only(tmp_path: Path) -> None:
    async with running_server(tmp_path) as srv, therapist_session(srv.base) as s:
        bad = await create_room(s, users=2, countdown_s=0, seconds=30, predictor="cvmp")
        good = await create_room(s, users=2, countdown_s=0, seconds=30, predictor="cvmp")
        conns = {}
        for name, r in (("bad", bad), ("good", good)):
            conns[name] = [(await hello(srv.ws_base, t))[0] for t in r["tokens"]["terminals"]]
            await s.post(f"/api/rooms/{r['room']['id']}/start", json={})
        broken = srv.hub.live_room(bad["room"]["id"])
        assert broken is not None

        def explode(*_: object) -> None:
            raise ZeroDivisionError("a bug in the referee")

        broken.trial.referees[0].advance = explode  # type: ignore[union-attr,method-assign]
        err, code = await _error_and_close(conns["bad"][0])
        assert err["code"] == "room_closed" and "internal error" in str(err["message"])
        assert code == 4001
        assert srv.hub.live_room(bad["room"]["id"]) is None and srv.hub.crash_count() == 1
        a, b = conns["good"]
        await a.send(state_frame(1, srv.hub.now(), 0.07))
        assert (await recv_until(b, "partner"))["x"] == 0.07
        await srv.hub.flush_records()
        trials = await (await s.get(f"/api/rooms/{bad['room']['id']}/trials")).json()
        assert [t["status"] for t in trials["trials"]] == ["stopped"]


@pytest.mark.asyncio
async def test_pause_policy_ends_the_trial_and_waits_for_the_terminal(tmp_path: Path) -> None:
    async with running_server(tmp_path) as srv, therapist_session(srv.base) as s:
        room = await create_room(
            s,
            users=2,
            countdown_s=0,
            seconds=30,
            predictor="cvmp",
            on_drop="pause",
            autostart=True,
            rest_s=0.0,
        )
        rid = room["room"]["id"]
        toks = room["tokens"]["terminals"]
        a, _ = await hello(srv.ws_base, toks[0])
        b, _ = await hello(srv.ws_base, toks[1])
        assert (await recv_until(a, "start"))["trial"] == 1
        await b.close()
        end = await recv_until(a, "end")
        assert end == {"type": "end", "trial": 1, "reason": "paused"}
        status = await (await s.get(f"/api/rooms/{rid}")).json()
        assert status["state"] == "lobby"
        b, _ = await hello(srv.ws_base, toks[1])  # back: the autostart loop runs trial 2
        assert (await recv_until(a, "start"))["trial"] == 2
        await srv.hub.flush_records()
        trials = (await (await s.get(f"/api/rooms/{rid}/trials")).json())["trials"]
        assert [t["status"] for t in trials] == ["paused", "running"]


@pytest.mark.asyncio
async def test_rooms_are_isolated_and_viewers_get_frames(tmp_path: Path) -> None:
    async with running_server(tmp_path) as srv, therapist_session(srv.base) as s:
        one = await create_room(s, users=2, countdown_s=0, seconds=30, predictor="cvmp")
        two = await create_room(s, users=2, countdown_s=0, seconds=30, predictor="cvmp")
        c1 = [(await hello(srv.ws_base, t))[0] for t in one["tokens"]["terminals"]]
        c2 = [(await hello(srv.ws_base, t))[0] for t in two["tokens"]["terminals"]]
        view, _ = await hello(srv.ws_base, one["tokens"]["viewer"], endpoint="view")
        for r in (one, two):
            await s.post(f"/api/rooms/{r['room']['id']}/start", json={})
        for c in (*c1, *c2):
            await recv_until(c, "start")
        await c2[0].send(state_frame(1, srv.hub.now(), 0.2))
        await c1[0].send(state_frame(1, srv.hub.now(), 0.1))
        assert (await recv_until(c2[1], "partner"))["x"] == 0.2
        assert (await recv_until(c1[1], "partner"))["x"] == 0.1  # not room two's 0.2
        # Frames from before the trial started may still be queued for the viewer: skip them.
        first = await recv_until(view, "frame")
        while first["state"] != "running":
            first = await recv_until(view, "frame")
        frames = [first, *[await recv_until(view, "frame") for _ in range(7)]]
        assert all(f["state"] == "running" and f["trial"] == 1 for f in frames)
        # The viewer sees its own room's terminals (0.1), never the other room's (0.2).
        assert any(f["replicas"][0] == 0.1 for f in frames)
        assert not any(0.2 in f["replicas"] for f in frames)
        gaps = [b["t"] - a["t"] for a, b in itertools.pairwise(frames)]
        assert all(0.02 <= g <= 0.1 for g in gaps), gaps  # ~30 Hz


@pytest.mark.asyncio
async def test_an_expired_token_is_refused(tmp_path: Path) -> None:
    async with running_server(tmp_path) as srv, therapist_session(srv.base) as s:
        room = await create_room(s, users=1, condition="solo")
        tok = room["tokens"]["terminals"][0]
        tokens = srv.hub.registry.tokens
        for h, rec in list(tokens.items()):
            tokens[h] = dataclasses.replace(rec, expires_s=time.time() - 1.0)
        _, first = await hello(srv.ws_base, tok)
        assert first == {"type": "error", "code": "auth", "message": "unknown or expired token"}
        r = await s.get(f"/api/rooms/{room['room']['id']}", params={"token": tok})
        assert r.status == 200  # the therapist's session still works; the token alone would not
        async with aiohttp.ClientSession(srv.base) as anon:
            r = await anon.get(f"/api/rooms/{room['room']['id']}", params={"token": tok})
            assert r.status == 401


@pytest.mark.asyncio
async def test_partner_frames_take_the_direct_write_path(tmp_path: Path) -> None:
    """Relayed frames go straight to the socket's transport on either loop (uvloop's transports
    are not asyncio.WriteTransport subclasses: the path is chosen by what they can do)."""
    async with running_server(tmp_path) as srv, therapist_session(srv.base) as s:
        room = await create_room(s, users=2, countdown_s=0, seconds=30, predictor="cvmp")
        a, b = [(await hello(srv.ws_base, t))[0] for t in room["tokens"]["terminals"]]
        assert (await s.post(f"/api/rooms/{room['room']['id']}/start", json={})).status == 200
        for c in (a, b):
            await recv_until(c, "start")
        tr = srv.hub.transport
        direct, queued = tr.direct_frames, tr.queued_frames
        for k in range(20):
            await a.send(state_frame(k + 1, srv.hub.now(), 0.001 * k))
            got = await recv_until(b, "partner")
            assert got["seq"] == k + 1
        assert tr.direct_frames - direct >= 20 and tr.queued_frames == queued
