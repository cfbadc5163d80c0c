"""A lone server SIGKILLed mid-trial and restarted on the same data directory reopens its room:
same id and configuration, the old join tokens taken again, the interrupted trial recorded as
aborted at its last flush with its rows up to there, and the next trial played by the same
agents, which waited through the outage without giving up."""

from __future__ import annotations

import asyncio
import csv
import io
import os
import signal
import time
from pathlib import Path

import aiohttp
import pytest

from harness.launch import ServerProcess, bench_session
from server.trial_run import FLUSH_PERIOD_S
from tests.e2e.cluster import agent_output, agents, stop_all, wait_exit, wait_for
from tests.e2e.patient_page import PatientPage

#: How long the server stays dead: several of the agents' reconnect attempts (0.1 s doubling to
#: 2 s), and longer than the 1-s silence after which a running trial counts its link lost.
OUTAGE_S = 3.0
ROOM = {
    "users": 2,
    "condition": "haptic",
    "predictor": "cvmp",
    "seconds": 5.0,
    "countdown_s": 0.5,
    "trials": 3,
    "name": "restart",
}


def _rows(text: str) -> list[dict[str, str]]:
    return list(csv.DictReader(io.StringIO(text)))


@pytest.mark.asyncio
async def test_a_killed_server_restarted_on_its_data_reopens_its_room(tmp_path: Path) -> None:
    data = tmp_path / "data"
    srv = ServerProcess(data)
    procs = []
    pages: list[PatientPage] = []
    s: aiohttp.ClientSession | None = None
    try:
        await srv.wait_ready()
        s = await bench_session(srv.base)
        created = await (await s.post("/api/rooms", json=ROOM)).json()
        rid, config = created["room"]["id"], created["room"]["config"]
        tokens = created["tokens"]
        procs = agents(srv, tokens["terminals"], tmp_path, exit_after=2)
        page = PatientPage(tokens["patients"][0])
        pages.append(page)
        assert (await page.connect(srv.ws_base))["type"] == "welcome"
        await wait_for(
            s,
            rid,
            lambda st: all(t["connected"] for t in st["terminals"]),
            60.0,
            "both agents",
            tmp_path,
        )
        assert (await (await s.post(f"/api/rooms/{rid}/start", json={})).json())["trial"] == 1
        before = await wait_for(
            s,
            rid,
            lambda st: st["trial"] is not None and st["trial"]["game_t_s"] > 2.5,
            30.0,
            "2.5 s of trial 1",
            tmp_path,
        )
        game_t_before = before["trial"]["game_t_s"]
        await s.close()
        s = None
        killed_wall = time.time()
        os.kill(srv.proc.pid, signal.SIGKILL)  # no STOP, no close frame, nothing flushed
        srv.proc.wait(5)
        await page.closed(5.0)  # the page's socket died with the server

        await asyncio.sleep(OUTAGE_S)
        # The agents wait it out: none gave up (an `auth` refusal or a lost server would have
        # ended them), and they said what they are doing.
        assert [pr.poll() for pr in procs] == [None, None], agent_output(tmp_path)
        assert "no connection" in agent_output(tmp_path)

        srv = ServerProcess(data, port=srv.port)  # where the agents and the page knew it
        await srv.wait_ready()
        s = await bench_session(srv.base)
        live = {r["id"]: r for r in (await (await s.get("/api/rooms")).json())["live"]}
        assert rid in live, live
        assert live[rid]["config"] == config and live[rid]["trials_done"] == 1
        assert live[rid]["state"] in ("lobby", "ready") and live[rid]["trial"] is None

        # The interrupted trial: aborted at its last flush, its rows up to there kept.
        (aborted,) = (await (await s.get(f"/api/rooms/{rid}/trials")).json())["trials"]
        assert aborted["status"] == "aborted" and aborted["number"] == 1
        assert aborted["ended_s"] <= killed_wall  # not the restart's time
        rows = _rows(await (await s.get(f"/api/trials/{aborted['id']}/csv")).text())
        assert {r["slot"] for r in rows} == {"0", "1"}
        last_game_t = max(float(r["game_t_s"]) for r in rows)
        # Rows reach the records once a flush period; the kill lost at most the one in flight
        # (two periods of slack for a slow machine's DB thread).
        assert last_game_t >= game_t_before - 3 * FLUSH_PERIOD_S, (last_game_t, game_t_before)
        # Its end is the last flush, which came after every row it holds (to the agents' clock
        # sync, a few ms).
        t0_wall = aborted["started_s"] + ROOM["countdown_s"]
        assert t0_wall + last_game_t <= aborted["ended_s"] + 0.05

        # The old tokens are taken again: the agents are back in their slots, the page too.
        st = await wait_for(
            s,
            rid,
            lambda st: all(t["connected"] for t in st["terminals"]),
            20.0,
            "the agents' reconnect",
            tmp_path,
        )
        assert st["state"] == "ready"
        page = PatientPage(tokens["patients"][0])
        pages.append(page)
        welcome = await page.connect(srv.ws_base)
        assert (welcome["type"], welcome["room"], welcome["slot"]) == ("welcome", rid, 0)
        stranger = PatientPage("not-a-token-of-this-room")
        pages.append(stranger)
        assert (await stranger.connect(srv.ws_base))["code"] == "auth"

        # Nothing starts by itself after the crash; the next trial runs when asked, to its end.
        await asyncio.sleep(0.5)
        assert (await (await s.get(f"/api/rooms/{rid}")).json())["trial"] is None
        assert (await (await s.post(f"/api/rooms/{rid}/start", json={})).json())["trial"] == 2
        assert await wait_exit(procs, 30.0) == [0, 0], agent_output(tmp_path)
        await wait_for(s, rid, lambda st: st["trial"] is None, 5.0, "trial 2's end")
        trials = (await (await s.get(f"/api/rooms/{rid}/trials")).json())["trials"]
        assert [(t["number"], t["status"]) for t in trials] == [(1, "aborted"), (2, "complete")]
        rows = _rows(await (await s.get(f"/api/trials/{trials[1]['id']}/csv")).text())
        assert {r["slot"] for r in rows} == {"0", "1"}
        assert max(float(r["game_t_s"]) for r in rows) > ROOM["seconds"] - 0.5
        assert any(f.get("trial") == 2 for f in page.frames)  # the page followed trial 2
    finally:
        stop_all(procs)
        for pg in pages:
            await pg.close()
        if s is not None:
            await s.close()
        srv.stop()
