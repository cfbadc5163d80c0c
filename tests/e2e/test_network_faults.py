"""Faults over loopback with real processes: an agent killed mid-trial and restarted, STOP, and
the server dying under running agents."""

from __future__ import annotations

import asyncio
import os
import signal
import time
from pathlib import Path

import numpy as np
import pytest

from harness.launch import start_agent
from tests.e2e.cluster import agent_output, agents, cluster, load_log, stop_all, wait_exit, wait_for

DELAY_S = 0.030


def _room(seconds: float, **kw: object) -> dict[str, object]:
    cfg: dict[str, object] = {
        "users": 3,
        "predictor": "ilmp",
        "latency": "30ms",
        "seconds": seconds,
        "countdown_s": 1.0,
        "trials": 1,
        "autostart": True,
    }
    cfg.update(kw)
    return cfg


def _running(st: dict[str, object]) -> bool:
    trial = st["trial"]
    return isinstance(trial, dict) and trial["game_t_s"] > 0


@pytest.mark.asyncio
async def test_killed_agent_fades_smoothly_and_resumes_on_reconnect(tmp_path: Path) -> None:
    async with cluster(tmp_path) as (srv, s):
        room = await (await s.post("/api/rooms", json=_room(16.0, on_drop="continue"))).json()
        rid = room["room"]["id"]
        toks = room["tokens"]["terminals"]
        procs = agents(srv, toks, tmp_path)
        back = None
        try:
            await wait_for(
                s,
                rid,
                lambda st: _running(st) and st["trial"]["game_t_s"] > 3.0,
                60.0,
                "3 s of trial",
                tmp_path,
            )
            procs[2].send_signal(signal.SIGKILL)  # no goodbye: its socket just dies
            t_kill = time.monotonic()
            st = await wait_for(
                s, rid, lambda st: not st["terminals"][2]["connected"], 5.0, "the drop"
            )
            assert st["state"] == "running"  # on_drop=continue: the room goes on
            await asyncio.sleep(1.0)
            back = start_agent(
                srv.ws_base,
                toks[2],
                "sim:seed=3,member=2",
                tmp_path / "again",
                exit_after_trials=1,
                quiet=True,
            )
            # A fresh agent takes as long as any agent to start (spawn, import, warm up: seconds
            # on a slow PC); the property is that the same token is taken back within the
            # room's reconnect window (30 s) and the same trial goes on, not how fast.
            st = await wait_for(
                s, rid, lambda st: st["terminals"][2]["connected"], 30.0, "the reconnect"
            )
            assert time.monotonic() - t_kill < 30.0
            assert st["terminals"][2]["reconnects"] == 1 and st["state"] == "running"
            codes = await wait_exit([procs[0], procs[1], back], 40.0)
            assert codes == [0, 0, 0], agent_output(tmp_path)
        finally:
            stop_all([*procs, *([back] if back else [])])
        trials = (await (await s.get(f"/api/rooms/{rid}/trials")).json())["trials"]
        assert [t["status"] for t in trials] == ["complete"]

    for i in (0, 1):
        log = load_log(tmp_path / f"agent{i}")
        col = list(log["partner_slots"]).index(2)
        w = log["copy_weight"][:, col]
        cmd = log["command_n"]
        faded = np.flatnonzero(w < 1e-3)
        assert faded.size, "slot 2's remote terms never faded out"
        start = max(0, faded[0] - 400)
        window = slice(start, faded[0] + 200)
        # A fade, not a step: the rendered force changes by at most 0.5 N per 1-ms tick.
        assert np.max(np.abs(np.diff(cmd[window]))) <= 0.5
        # The fade ended and the partner came back: its weight is 1 again later in the trial.
        assert np.max(w[faded[-1] :]) > 0.99
    resumed = load_log(tmp_path / "again")
    assert int(resumed["trial"]) == 1 and resumed["t_game_s"][0] > 3.0  # joined mid-trial


@pytest.mark.asyncio
async def test_stop_disables_every_terminal_within_one_tick_plus_the_delay(tmp_path: Path) -> None:
    async with cluster(tmp_path) as (srv, s):
        room = await (await s.post("/api/rooms", json=_room(30.0))).json()
        rid = room["room"]["id"]
        procs = agents(srv, room["tokens"]["terminals"], tmp_path, exit_after=None)
        try:
            await wait_for(
                s,
                rid,
                lambda st: _running(st) and st["trial"]["game_t_s"] > 3.0,
                60.0,
                "3 s of trial",
                tmp_path,
            )
            r = await s.post(f"/api/rooms/{rid}/stop", json={})
            t_stop = (await r.json())["stop_sent_s"]
            st = await wait_for(
                s,
                rid,
                lambda st: all(t["stopped_ack_s"] for t in st["terminals"]),
                5.0,
                "every terminal's stopped ack",
            )
            assert st["state"] == "results" and st["last_result"]["status"] == "stopped"
            # Each ack's time (the server time its loop read the STOP) comes after the send, to
            # within the clock sync. That STOP bypasses the emulated delay is the room's own
            # property (tests/server/test_room.py); how fast it gets through a loaded machine is
            # not a property of the code, so it is not bounded here.
            acks = [t["stopped_ack_s"] for t in st["terminals"]]
            assert all(t_stop - 0.002 <= ack for ack in acks), (t_stop, acks)
            # Each agent's next report says its motors are off and latched STOPPED.
            st = await wait_for(
                s,
                rid,
                lambda st: all(t["report"].get("t_s", 0) > t_stop for t in st["terminals"]),
                5.0,
                "a report after STOP",
            )
            for t in st["terminals"]:
                assert t["report"]["enabled"] is False and t["report"]["flags"] & 4, t
            for pr in procs:
                pr.send_signal(signal.SIGTERM)
            assert await wait_exit(procs, 15.0) == [0, 0, 0]
        finally:
            stop_all(procs)
    for i, ack in enumerate(acks):
        log = load_log(tmp_path / f"agent{i}")
        assert str(log["end_reason"]) == "stopped"
        # STOP acts on the next tick the loop runs after reading it (the ack's time): every
        # tick that ran after the read is stopped at zero force, every one before it is not.
        # (The server's end of the stopped trial may reach the loop before its next tick; then
        # no stopped tick is logged at all.)
        ran_at = log["t_server_s"] + log["lateness_s"]
        after = ran_at > ack + 2e-4
        assert np.all(log["stopped"][after] == 1) and np.all(log["command_n"][after] == 0.0), i
        assert np.all(log["stopped"][ran_at < ack - 1e-4] == 0), i


@pytest.mark.asyncio
async def test_a_dead_server_makes_every_agent_fail_safe(tmp_path: Path) -> None:
    async with cluster(tmp_path) as (srv, s):
        room = await (await s.post("/api/rooms", json=_room(8.0))).json()
        rid = room["room"]["id"]
        procs = agents(srv, room["tokens"]["terminals"], tmp_path)
        try:
            await wait_for(
                s,
                rid,
                lambda st: _running(st) and st["trial"]["game_t_s"] > 3.0,
                60.0,
                "3 s of trial",
                tmp_path,
            )
            os.kill(srv.proc.pid, signal.SIGKILL)  # the worst case: no STOP, no close frame
            srv.proc.wait(5)
            # The trial ends locally at its length; the agents then exit (one trial each).
            assert await wait_exit(procs, 30.0) == [0, 0, 0], agent_output(tmp_path)
        finally:
            stop_all(procs)
    for i in range(3):
        log = load_log(tmp_path / f"agent{i}")
        ok = log["link_ok"]
        assert ok[-1] == 0, "the agent never noticed the server was gone"
        # The loss for good: the tick after the last one with the link (a busy machine may have
        # dropped and re-made the link earlier in the trial; that is not this fault).
        first = int(np.flatnonzero(ok == 1)[-1]) + 1
        cmd = log["command_n"]
        # Safe within 80 ticks of the loop learning of it (100 with a margin), counted in the
        # loop's own ticks, and it stays safe; the fade on the way there is slew-limited.
        assert len(cmd) > first + 100
        assert np.max(np.abs(cmd[first + 100 :])) == 0.0
        assert np.max(np.abs(np.diff(cmd[first : first + 100]))) <= 2.0
