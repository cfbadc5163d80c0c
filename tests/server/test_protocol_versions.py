"""Wire protocol versions on a real server (docs/protocol.md, "Versions"): the hello negotiates,
a version-1 terminal sees exactly the version-1 frames, and a room runs the passivity layer and
the deadband only when every terminal speaks version 2 (its trial record says what it ran)."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import aiohttp
import orjson
import pytest
from websockets.asyncio.client import ClientConnection

from tests.server.harness import (
    create_room,
    hello,
    recv_until,
    running_server,
    state_frame,
    therapist_session,
)

V2_START_FIELDS = {"channel", "deadband"}
#: Two terminals, a trial at once, the passivity layer and the deadband asked for.
PASSIVITY_ROOM: dict[str, Any] = {
    "users": 2, "countdown_s": 0, "seconds": 30, "predictor": "cvmp", "channel": "passivity",
    "deadband": True,
}  # fmt: skip


@pytest.mark.asyncio
async def test_the_hello_negotiates_the_newest_version_both_speak(tmp_path: Path) -> None:
    async with running_server(tmp_path) as srv, therapist_session(srv.base) as s:
        room = await create_room(s, users=3)
        toks = room["tokens"]["terminals"]
        for token, offered, runs in ((toks[0], 1, 1), (toks[1], 2, 2), (toks[2], 9, 2)):
            ws, first = await hello(srv.ws_base, token, protocol=offered)
            assert first["type"] == "welcome" and first["protocol"] == runs, (offered, first)
            await ws.close()
        ws, first = await hello(srv.ws_base, room["tokens"]["viewer"], "view", protocol=1)
        assert first["type"] == "welcome" and first["protocol"] == 1
        await ws.close()


async def _trial_of(
    s: aiohttp.ClientSession, rid: str, conns: list[ClientConnection]
) -> list[dict[str, Any]]:
    """Start the room's trial; each terminal's ``start``."""
    assert (await s.post(f"/api/rooms/{rid}/start", json={})).status == 200
    return [await recv_until(c, "start") for c in conns]


@pytest.mark.asyncio
async def test_a_passivity_room_of_version_2_terminals_runs_it_and_relays_the_energy(
    tmp_path: Path,
) -> None:
    async with running_server(tmp_path) as srv, therapist_session(srv.base) as s:
        room = await create_room(s, **PASSIVITY_ROOM)
        rid = room["room"]["id"]
        conns = [(await hello(srv.ws_base, t, protocol=2))[0] for t in room["tokens"]["terminals"]]
        starts = await _trial_of(s, rid, conns)
        assert [(st["channel"], st["deadband"]) for st in starts] == [("passivity", True)] * 2
        await conns[0].send(state_frame(1, srv.hub.now(), 0.05, e=0.375))
        got = await recv_until(conns[1], "partner")
        assert (got["slot"], got["x"], got["e"]) == (0, 0.05, 0.375)
        trials = await (await s.get(f"/api/rooms/{rid}/trials")).json()
        assert [(t["channel"], t["deadband"]) for t in trials["trials"]] == [("passivity", True)]
        for c in conns:
            await c.close()


@pytest.mark.asyncio
async def test_a_version_1_terminal_sees_version_1_and_the_room_runs_the_papers_channel(
    tmp_path: Path,
) -> None:
    async with running_server(tmp_path) as srv, therapist_session(srv.base) as s:
        room = await create_room(s, **PASSIVITY_ROOM)
        rid = room["room"]["id"]
        toks = room["tokens"]["terminals"]
        old = (await hello(srv.ws_base, toks[0], protocol=1))[0]
        new = (await hello(srv.ws_base, toks[1], protocol=2))[0]
        old_start, new_start = await _trial_of(s, rid, [old, new])
        # The version-1 terminal's start has exactly the version-1 fields; the other is told
        # the channel the room fell back to.
        assert not V2_START_FIELDS & old_start.keys()
        assert (new_start["channel"], new_start["deadband"]) == ("gain", False)
        # The version-2 terminal's energy is not relayed to the version-1 one.
        await new.send(state_frame(1, srv.hub.now(), 0.02, e=0.5))
        got = await recv_until(old, "partner")
        assert got["slot"] == 1 and "e" not in got
        # And the version-1 terminal may not send version-2 fields.
        await old.send(state_frame(1, srv.hub.now(), 0.0, e=0.5))
        err = orjson.loads(await old.recv())
        assert err["type"] == "error" and err["code"] == "bad_field"
        assert "protocol 2" in err["message"]
        trials = await (await s.get(f"/api/rooms/{rid}/trials")).json()
        assert [(t["channel"], t["deadband"]) for t in trials["trials"]] == [("gain", False)]
        await new.close()


@pytest.mark.asyncio
async def test_a_slot_back_on_version_1_mid_trial_gets_version_1_frames(tmp_path: Path) -> None:
    async with running_server(tmp_path) as srv, therapist_session(srv.base) as s:
        room = await create_room(s, **PASSIVITY_ROOM)
        rid = room["room"]["id"]
        toks = room["tokens"]["terminals"]
        conns = [(await hello(srv.ws_base, t, protocol=2))[0] for t in toks]
        await _trial_of(s, rid, conns)
        await conns[1].close()
        back, welcome = await hello(srv.ws_base, toks[1], protocol=1)
        assert welcome["protocol"] == 1
        start = await recv_until(back, "start")  # the running trial, re-sent at version 1
        assert not V2_START_FIELDS & start.keys()
        await conns[0].send(state_frame(1, srv.hub.now(), 0.03, e=0.25))
        got = await recv_until(back, "partner")
        assert got["x"] == 0.03 and "e" not in got
        await conns[0].close()
        await back.close()
