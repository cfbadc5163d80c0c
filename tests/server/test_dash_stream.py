"""``/ws/dashboard`` on a lone server: who may open it, and that it pushes the server's own room
list as it changes (created, changed, closed) with no poll; a logout ends it."""

from __future__ import annotations

import asyncio
import json
import time
from collections.abc import AsyncIterator
from contextlib import asynccontextmanager
from pathlib import Path
from typing import Any

import aiohttp
import pytest

from server import dash_stream
from server.api_base import SESSION_COOKIE
from server.dash_stream import CLOSE_SESSION_ENDED
from tests.server.harness import USER, create_room, hello, running_server, therapist_session

#: Every wait is bounded by this; a change is pushed within server.hub.LISTING_WATCH_S (0.25 s).
WAIT_S = 5.0


@asynccontextmanager
async def stream(s: aiohttp.ClientSession) -> AsyncIterator[aiohttp.ClientWebSocketResponse]:
    async with s.ws_connect("/ws/dashboard") as ws:
        yield ws


async def next_json(ws: aiohttp.ClientWebSocketResponse) -> dict[str, Any]:
    msg = await ws.receive(timeout=WAIT_S)
    assert msg.type is aiohttp.WSMsgType.TEXT, msg
    data: dict[str, Any] = json.loads(msg.data)
    return data


async def until(ws: aiohttp.ClientWebSocketResponse, kind: str) -> dict[str, Any]:
    deadline = time.monotonic() + WAIT_S
    while time.monotonic() < deadline:
        msg = await next_json(ws)
        if msg["type"] == kind:
            return msg
    raise AssertionError(f"no {kind} within {WAIT_S} s")


@pytest.mark.asyncio
async def test_the_stream_needs_the_therapist_session_and_this_servers_origin(
    tmp_path: Path,
) -> None:
    async with running_server(tmp_path) as srv, therapist_session(srv.base) as s:
        room = await create_room(s, users=1, condition="solo")
        async with aiohttp.ClientSession(srv.base) as anon:
            for headers in ({}, {"Authorization": f"Bearer {room['tokens']['viewer']}"}):
                with pytest.raises(aiohttp.WSServerHandshakeError) as refused:
                    await anon.ws_connect("/ws/dashboard", headers=headers)
                assert refused.value.status == 401
            with pytest.raises(aiohttp.WSServerHandshakeError) as refused:
                await anon.ws_connect("/ws/dashboard", params={"token": room["tokens"]["viewer"]})
            assert refused.value.status == 401
        # The cookie is right, the page is another site's: refused.
        with pytest.raises(aiohttp.WSServerHandshakeError) as refused:
            await s.ws_connect("/ws/dashboard", origin="http://evil.example")
        assert refused.value.status == 403
        host = srv.base.removeprefix("http://")
        async with s.ws_connect("/ws/dashboard", origin=f"http://{host}") as ws:
            assert await next_json(ws) == {"type": "welcome", "node_id": None, "live": True}


@pytest.mark.asyncio
async def test_created_changed_and_closed_rooms_are_pushed(tmp_path: Path) -> None:
    async with (
        running_server(tmp_path) as srv,
        therapist_session(srv.base) as s,
        stream(s) as ws,
        stream(s) as ws2,
    ):
        assert (await next_json(ws))["type"] == "welcome"
        assert (await next_json(ws2))["type"] == "welcome"
        room = await create_room(s, users=1, condition="solo", name="morning")
        rid = room["room"]["id"]
        created = await next_json(ws)
        assert created["type"] == "room_created" and isinstance(created.pop("t_s"), float)
        owner = await srv.hub.therapist_named(USER)
        assert owner is not None
        assert created == {
            "type": "room_created",
            "room": {
                "id": rid,
                "node_id": None,
                "name": "morning",
                "state": "lobby",
                "users": 1,
                "condition": "solo",
                "trials_done": 0,
                "phase": "training",
                "readers": [owner.id],  # who may read it (server.access): its therapist
            },
        }
        assert (await next_json(ws2))["room"]["id"] == rid  # every dashboard of theirs hears it

        # A terminal joins: the room is ready, and the list hears the new state.
        term, welcome = await hello(srv.ws_base, room["tokens"]["terminals"][0])
        assert welcome["type"] == "welcome"
        changed = await next_json(ws)
        assert changed["type"] == "room_changed" and changed["room"]["state"] == "ready"
        await term.close()
        # (the slot is held for the reconnect window: the room goes back to the lobby)
        assert (await until(ws, "room_changed"))["room"]["state"] == "lobby"

        r = await s.post(f"/api/rooms/{rid}/close", json={})
        assert r.status == 200
        closed = await until(ws, "room_closed")
        assert (closed["room_id"], closed["node_id"]) == (rid, None)
        assert srv.hub.dashboards.count() == 2


@pytest.mark.asyncio
async def test_a_logout_ends_the_stream_and_the_stream_is_read_only(tmp_path: Path) -> None:
    async with running_server(tmp_path) as srv, therapist_session(srv.base) as s:
        async with stream(s) as ws:
            assert (await next_json(ws))["type"] == "welcome"
            await ws.send_str('{"type": "hello"}')
            err = await next_json(ws)
            assert err["type"] == "error" and "read-only" in err["message"]
            closing = await ws.receive(timeout=WAIT_S)
            assert closing.type is aiohttp.WSMsgType.CLOSE and closing.data == 1008
        async with stream(s) as ws:
            assert (await next_json(ws))["type"] == "welcome"
            r = await s.post("/api/logout", json={})
            assert r.status == 200
            err = await next_json(ws)
            assert err == {"type": "error", "message": "logged out"}
            closing = await ws.receive(timeout=WAIT_S)
            assert closing.type is aiohttp.WSMsgType.CLOSE
            assert closing.data == CLOSE_SESSION_ENDED
        # Gone from the server's list of dashboards (nothing is pushed to a closed stream).
        deadline = time.monotonic() + WAIT_S
        while srv.hub.dashboards.count():
            assert time.monotonic() < deadline
            await asyncio.sleep(0.02)


@pytest.mark.asyncio
async def test_a_session_that_ends_elsewhere_ends_the_stream_at_its_next_check(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setattr(dash_stream, "SESSION_RECHECK_S", 0.1)  # 30 s in production
    async with running_server(tmp_path) as srv, therapist_session(srv.base) as s, stream(s) as ws:
        assert (await next_json(ws))["type"] == "welcome"
        # The session is gone from the records (it expired; another tab's logout would end the
        # stream at once instead), while this stream never said a word.
        cookie = next(c for c in s.cookie_jar if c.key == SESSION_COOKIE)
        await srv.hub.delete_session(cookie.value)
        assert await next_json(ws) == {"type": "error", "message": "session expired"}
        closing = await ws.receive(timeout=WAIT_S)
        assert closing.type is aiohttp.WSMsgType.CLOSE and closing.data == CLOSE_SESSION_ENDED
