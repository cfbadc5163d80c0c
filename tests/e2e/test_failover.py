"""Failover end to end (issue 16): two nodes share a private Redis directory and PostgreSQL
records on loopback. Node A hosts two rooms, node B one, each with simulated agents in a trial.
A is SIGKILLed. Within 10 s every room of A's is open on B (adopted: same id, config and tokens)
with every one of its agents connected to B; they play the next trial there; the interrupted
trials are aborted at their last flush with their rows up to there; the patient page follows;
and B's own room is not disturbed: its agents never lose their link, its trial runs to its end
with its records whole, and its latency over the failover is its own from before the kill, in
the same trial (bounds in ticks)."""

from __future__ import annotations

import asyncio
import contextlib
import csv
import io
import itertools
import os
import signal
import statistics
import subprocess
import time
from collections.abc import Iterator, Sequence
from pathlib import Path
from typing import Any

import aiohttp
import pytest

from tests.server.cluster import redis_and_postgres, require_modules

require_modules("redis", "psycopg")

from harness.launch import (  # noqa: E402 (after the dependency check)
    ServerProcess,
    bench_session,
    start_agent,
)
from server.trial_run import FLUSH_PERIOD_S  # noqa: E402
from tests.e2e.cluster import agent_output, stop_all, wait_exit  # noqa: E402
from tests.e2e.patient_page import PatientPage  # noqa: E402
from tests.server.cluster.services import (  # noqa: E402
    PostgresService,
    RedisService,
)

#: The issue's bound: every room of the dead node open elsewhere, its agents there, within this.
FAILOVER_S = 10.0
#: The 100 Hz tick (the server's and the agents' state period): the unit of the timing bounds.
TICK_S = 0.01
#: A's rooms: a co-op pair and a solo player, both in trial 1 when A dies.
ROOM_A1 = {
    "users": 2,
    "condition": "haptic",
    "predictor": "cvmp",
    "seconds": 8.0,
    "countdown_s": 0.5,
    "trials": 3,
    "name": "A1",
}
ROOM_A2 = {"users": 1, "condition": "solo", "seconds": 8.0, "countdown_s": 0.5, "trials": 3,
           "name": "A2"}  # fmt: skip
#: B's room: a co-op pair (so its states are relayed), its trial begun well before A dies and
#: running through the failover and beyond.
ROOM_B = {
    "users": 2,
    "condition": "haptic",
    "predictor": "cvmp",
    "seconds": 18.0,
    "countdown_s": 0.5,
    "trials": 1,
    "name": "B1",
}
#: A gap this long in a trial's log would have counted as a lost link (protocol: 1 s of silence).
SILENCE_S = 1.0
#: B's figures after the kill are compared over this long after the adoption too (the adopted
#: rooms' agents reconnecting, their rooms now ticking on B).
AFTER_ADOPTION_S = 2.0


@pytest.fixture(scope="module")
def services() -> Iterator[tuple[RedisService, PostgresService]]:
    with redis_and_postgres() as services:
        yield services


async def _get(s: aiohttp.ClientSession, path: str) -> tuple[int, Any]:
    r = await s.get(path)
    return r.status, await r.json()


async def _until(s: aiohttp.ClientSession, paths: Sequence[str], pred: Any, timeout_s: float,
                 what: str, tmp: Path) -> list[dict[str, Any]]:  # fmt: skip
    """Poll every path until ``pred`` holds for each answer; the answers."""
    deadline = time.monotonic() + timeout_s
    last: list[Any] = []
    while time.monotonic() < deadline:
        got = [await _get(s, p) for p in paths]
        last = [body for _code, body in got]
        if all(code == 200 and pred(body) for code, body in got):
            return [dict(b) for b in last]
        await asyncio.sleep(0.1)
    raise AssertionError(f"timed out waiting for {what}: {last}\n{agent_output(tmp)}")


def _agent(tmp: Path, name: str, servers: Sequence[str], token: str, person: str,
           exit_after: int) -> subprocess.Popen[bytes]:  # fmt: skip
    """An agent for ``token`` trying ``servers`` in turn; ``person``: its simulated person."""
    with open(tmp / f"agent-{name}.err", "wb") as err:
        return start_agent(
            servers[0],
            token,
            f"sim:{person}",
            exit_after_trials=exit_after,
            quiet=False,
            stderr=err,
            more_servers=servers[1:],
        )


def _rows(text: str) -> list[dict[str, str]]:
    return list(csv.DictReader(io.StringIO(text)))


def _connected(st: dict[str, Any]) -> bool:
    return all(t["connected"] for t in st["terminals"])


def _quantiles(values: Sequence[float]) -> tuple[float, float, float]:
    """p50, p95, p99 (rounded to 0.01 ms, for the messages)."""
    q = statistics.quantiles(values, n=100, method="inclusive")
    return round(q[49], 2), round(q[94], 2), round(q[98], 2)


def _assert_whole(rows: list[dict[str, str]], slots: int, until_s: float, what: str) -> None:
    """Every slot's states from the trial's start to ``until_s`` of game time, without a hole a
    lost link would have left."""
    for slot in range(slots):
        game_t = sorted(float(r["game_t_s"]) for r in rows if r["slot"] == str(slot))
        game_t = [t for t in game_t if t >= 0]
        assert game_t, f"{what}: no states of slot {slot}"
        assert game_t[0] < 50 * TICK_S and game_t[-1] > until_s, (what, slot, game_t[::200])
        gap = max(b - a for a, b in itertools.pairwise(game_t))
        assert gap < SILENCE_S, (what, slot, gap)


class ReportLog:
    """Every ``report`` B's room's terminals made (one a second each: the agent's partner-packet
    delay, which is the relay latency as the terminal feels it), read from the room's status."""

    def __init__(self, s: aiohttp.ClientSession, room_id: str) -> None:
        self.s = s
        self.room_id = room_id
        #: (slot, server time of the report) → link_delay_ms.
        self.delays: dict[tuple[int, float], float] = {}
        self._task = asyncio.create_task(self._poll())

    async def _poll(self) -> None:
        while True:
            with contextlib.suppress(aiohttp.ClientError):
                code, st = await _get(self.s, f"/api/rooms/{self.room_id}")
                if code == 200 and st["trial"] is not None:
                    for t in st["terminals"]:
                        rep = t.get("report")
                        if rep and rep.get("link_delay_ms") is not None:
                            self.delays[(t["slot"], rep["t_s"])] = rep["link_delay_ms"]
            await asyncio.sleep(0.25)

    def between(self, t0: float, t1: float) -> list[float]:
        return [d for (_slot, t), d in self.delays.items() if t0 <= t < t1]

    async def stop(self) -> None:
        self._task.cancel()
        with contextlib.suppress(asyncio.CancelledError):
            await self._task


@pytest.mark.asyncio
async def test_a_dead_nodes_rooms_are_adopted_and_the_survivors_room_goes_on(
    services: tuple[RedisService, PostgresService], tmp_path: Path
) -> None:
    redis, pg = services
    a, b = (
        ServerProcess(
            tmp_path / name,
            records=pg.dsn,
            extra_args=["--redis-url", redis.url, "--node-id", name],
        )
        for name in ("node-a", "node-b")
    )
    procs: list[subprocess.Popen[bytes]] = []
    sessions: list[aiohttp.ClientSession] = []
    page: PatientPage | None = None
    reports: ReportLog | None = None
    try:
        await a.wait_ready()
        await b.wait_ready()
        sa, sb = await bench_session(a.base), await bench_session(b.base)
        sessions = [sa, sb]
        made = {
            name: await (await s.post("/api/rooms", json=cfg)).json()
            for name, s, cfg in (("a1", sa, ROOM_A1), ("a2", sa, ROOM_A2), ("b1", sb, ROOM_B))
        }
        ids = {name: m["room"]["id"] for name, m in made.items()}
        terminals = {name: m["tokens"]["terminals"] for name, m in made.items()}
        a_rooms = [f"/api/rooms/{ids['a1']}", f"/api/rooms/{ids['a2']}"]
        b_room = f"/api/rooms/{ids['b1']}"
        # A1's agents know both nodes; A2's knows only B, which leads it to A (a redirect) and,
        # once A is dead, to the room's new host; B1's know both, B first.
        agents_a = [
            _agent(tmp_path, f"a1-{i}", [a.ws_base, b.ws_base], tok, f"seed=3,member={i}", 2)
            for i, tok in enumerate(terminals["a1"])
        ] + [_agent(tmp_path, "a2-0", [b.ws_base], terminals["a2"][0], "seed=3,member=2", 2)]
        agents_b = [
            _agent(tmp_path, f"b1-{i}", [b.ws_base, a.ws_base], tok, f"seed=4,member={i}", 1)
            for i, tok in enumerate(terminals["b1"])
        ]
        procs = [*agents_a, *agents_b]
        page = PatientPage(made["a1"]["tokens"]["patients"][0])
        assert (await page.connect(a.ws_base))["type"] == "welcome"
        await _until(sa, a_rooms, _connected, 60.0, "A's agents", tmp_path)
        await _until(sb, [b_room], _connected, 60.0, "B's agents", tmp_path)
        assert "redirected" in (tmp_path / "agent-a2-0.err").read_text()

        # B's trial first, then A's; A dies with all three running.
        reports = ReportLog(sb, ids["b1"])
        assert (await (await sb.post(f"{b_room}/start", json={})).json())["trial"] == 1
        await _until(sb, [b_room], lambda st: st["trial"] is not None
                     and st["trial"]["game_t_s"] > 1.5, 30.0, "B's trial", tmp_path)  # fmt: skip
        for path in a_rooms:
            assert (await (await sa.post(f"{path}/start", json={})).json())["trial"] == 1
        await _until(sa, a_rooms, lambda st: st["trial"] is not None
                     and st["trial"]["game_t_s"] > 2.5, 30.0, "A's trials", tmp_path)  # fmt: skip
        b_kill = (await _get(sb, "/api/status"))[1]["server_time_s"]  # B's clock at the kill
        killed_wall = time.time()
        t_kill = time.monotonic()
        os.kill(a.proc.pid, signal.SIGKILL)  # no goodbye, no unregistering, nothing flushed
        a.proc.wait(5)
        await sessions.pop(0).close()

        # Within the bound: each of A's rooms is B's now, with every one of its agents on B.
        adopted = await _until(sb, a_rooms, _connected, FAILOVER_S, "the adoption", tmp_path)
        took = time.monotonic() - t_kill
        assert took <= FAILOVER_S, took
        print(f"failover took {took:.1f} s")  # the figure the docs quote (pytest -s)
        for name, st in zip(("a1", "a2"), adopted, strict=True):
            assert st["config"] == made[name]["room"]["config"] and st["trial"] is None
            assert st["state"] == "ready" and st["trials_done"] == 1
        live = {r["id"]: r for r in (await (await sb.get("/api/rooms")).json())["live"]}
        for name in ("a1", "a2"):
            assert live[ids[name]]["node_id"] == "node-b" and not live[ids[name]].get("remote")
        assert (await _get(sb, "/api/status"))[1]["nodes"] == [b.base]  # what pages try next
        for name in ("a1-0", "a1-1", "a2-0"):
            assert f"connected to {b.ws_base}" in (tmp_path / f"agent-{name}.err").read_text()
        # The patient page comes back the same way: A is gone, B serves the room.
        await page.closed(5.0)
        await page.close()
        page = PatientPage(made["a1"]["tokens"]["patients"][0])
        welcome = await page.follow([a.ws_base, b.ws_base], FAILOVER_S)
        assert (welcome["room"], welcome["slot"]) == (ids["a1"], 0)
        # The records are read (CSV exports: the records thread's work) once B's figures for
        # the failover have been taken, so that what B is measured on is the failover's doing.
        await asyncio.sleep(max(0.0, t_kill + took + AFTER_ADOPTION_S - time.monotonic()))

        # The interrupted trials: aborted at their last flush, with every row up to there.
        for name, cfg in (("a1", ROOM_A1), ("a2", ROOM_A2)):
            (aborted,) = (await (await sb.get(f"/api/rooms/{ids[name]}/trials")).json())["trials"]
            assert (aborted["number"], aborted["status"]) == (1, "aborted")
            # The last flush came within a flush period of the kill (and its commit with it).
            assert killed_wall - 2 * FLUSH_PERIOD_S < aborted["ended_s"] <= killed_wall
            rows = _rows(await (await sb.get(f"/api/trials/{aborted['id']}/csv")).text())
            t0_wall = aborted["started_s"] + float(cfg["countdown_s"])
            last = max(float(r["game_t_s"]) for r in rows)
            # The flush took every state received by its tick: the last is a few ticks before
            # it (the agents' clock sync to within a tick), and none is after it.
            assert -5 * TICK_S < aborted["ended_s"] - (t0_wall + last) < 10 * TICK_S, name
            # Every slot's states up to there (a slot's next state may have come a tick late).
            _assert_whole(rows, int(cfg["users"]), last - 10 * TICK_S, f"{name}'s aborted trial")

        # The next trial, started on B, is played by A's agents to its end.
        for path in a_rooms:
            assert (await (await sb.post(f"{path}/start", json={})).json())["trial"] == 2
        assert await wait_exit(agents_a, 40.0) == [0, 0, 0], agent_output(tmp_path)
        for name, cfg in (("a1", ROOM_A1), ("a2", ROOM_A2)):
            trials = (await (await sb.get(f"/api/rooms/{ids[name]}/trials")).json())["trials"]
            assert [(t["number"], t["status"]) for t in trials] == [(1, "aborted"), (2, "complete")]
            rows = _rows(await (await sb.get(f"/api/trials/{trials[1]['id']}/csv")).text())
            _assert_whole(rows, int(cfg["users"]), float(cfg["seconds"]) - 0.5, f"{name} trial 2")
        assert any(f.get("trial") == 2 for f in page.frames)  # the page followed trial 2

        # B's own room was not disturbed: its agents never lost their link, its trial ran
        # through the whole failover to its end, and its records hold all of it.
        assert await wait_exit(agents_b, 30.0) == [0, 0], agent_output(tmp_path)
        await reports.stop()
        st_b = (await _get(sb, b_room))[1]
        assert [t["reconnects"] for t in st_b["terminals"]] == [0, 0]
        for i in range(2):
            said = (tmp_path / f"agent-b1-{i}.err").read_text()
            during_trial = said[said.index("trial 1: starts") : said.index("trial 1: end")]
            assert "link lost" not in during_trial and "reconnect" not in during_trial, said
        (trial_b,) = (await (await sb.get(f"{b_room}/trials")).json())["trials"]
        assert trial_b["status"] == "complete"
        assert trial_b["started_s"] < killed_wall and trial_b["ended_s"] > killed_wall + took
        rows = _rows(await (await sb.get(f"/api/trials/{trial_b['id']}/csv")).text())
        _assert_whole(rows, 2, float(ROOM_B["seconds"]) - 0.5, "B's trial")

        # Its latency: each state's way to B (per packet, as B's records stamp it: a stall of
        # B's event loop shows here), and the relay as its terminals felt it (their reports),
        # over the failover and the adoption's aftermath, against B's own figures in the same
        # trial before the kill: the median and the p95 each within a tick of before. Not the
        # p99: on this 2-core machine, loaded, B's event loop is starved for 30-140 ms every few
        # seconds before the kill as after it (its tick lateness shows them), and one such stall
        # in a 5-s window is its whole p99. A stall of its own making — a blocking adoption, a
        # flood of reconnects — long enough to matter (a quarter second and up) moves the p95.
        t0_b = min(float(r["rx_s"]) - float(r["game_t_s"]) for r in rows)  # ~ t0 on B's clock
        during = (b_kill, b_kill + took + AFTER_ADOPTION_S)
        before = (t0_b + 0.5, b_kill)
        up = {
            w: [1e3 * (float(r["rx_s"]) - float(r["t_s"])) for r in rows
                if w[0] <= float(r["rx_s"]) < w[1]]
            for w in (before, during)
        }  # fmt: skip
        assert len(up[before]) > 500 and len(up[during]) > 500, {k: len(v) for k, v in up.items()}
        q = {w: _quantiles(v) for w, v in up.items()}
        print(f"B's states' way in, p50/p95/p99 ms: {q[before]} before the kill, {q[during]} after")
        tick_ms = 1e3 * TICK_S
        assert q[during][0] <= q[before][0] + tick_ms, q
        assert q[during][1] <= q[before][1] + tick_ms, q
        felt = {w: reports.between(*w) for w in (before, during)}
        assert len(felt[before]) >= 4 and len(felt[during]) >= 4, felt
        print(f"B's relay as its terminals felt it, ms: {felt}")
        assert statistics.median(felt[during]) <= statistics.median(felt[before]) + tick_ms, felt
    finally:
        if reports is not None:
            await reports.stop()
        stop_all(procs)
        if page is not None:
            await page.close()
        for s in sessions:
            await s.close()
        a.stop()
        b.stop()
