"""Failover end to end: two nodes share a Redis directory and PostgreSQL records, each hosting a
room with agents in a trial. One node is SIGKILLed: within 10 s its room is open on the other
node (adopted: same id, config and tokens), its agents and patient page are connected there and
play the next trial, the interrupted trial is aborted at its last flush with its rows up to
there, and the surviving node's own room is not disturbed (its trial runs to its end, its
records complete)."""

from __future__ import annotations

import asyncio
import contextlib
import csv
import io
import itertools
import os
import signal
import subprocess
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import aiohttp
import pytest

from tests.server.cluster import missing, require_modules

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
    ServiceUnavailable,
    postgres_service,
    redis_service,
)

#: The issue's bound: every room of the dead node open elsewhere, its agents there, within this.
FAILOVER_S = 10.0
ROOM_A = {
    "users": 2,
    "condition": "haptic",
    "predictor": "cvmp",
    "seconds": 6.0,
    "countdown_s": 0.5,
    "trials": 3,
    "name": "on A",
}
#: B's room: its trial starts just before A dies and runs through the failover.
ROOM_B = {"users": 1, "condition": "solo", "seconds": 12.0, "countdown_s": 0.5, "name": "on B"}
#: A gap this long in a trial's log would have counted as a lost link (protocol: 1 s of silence).
SILENCE_S = 1.0


@pytest.fixture(scope="module")
def services() -> Iterator[tuple[RedisService, PostgresService]]:
    with contextlib.ExitStack() as stack:
        try:
            r = stack.enter_context(redis_service())
            pg = stack.enter_context(postgres_service())
        except ServiceUnavailable as e:
            missing(str(e))
        yield r, pg


async def _get(s: aiohttp.ClientSession, path: str) -> tuple[int, Any]:
    r = await s.get(path)
    return r.status, await r.json()


async def _until(s: aiohttp.ClientSession, path: str, pred: Any, timeout_s: float, what: str,
                 tmp: Path) -> dict[str, Any]:  # fmt: skip
    deadline = time.monotonic() + timeout_s
    last: Any = None
    while time.monotonic() < deadline:
        code, last = await _get(s, path)
        if code == 200 and pred(last):
            return dict(last)
        await asyncio.sleep(0.1)
    raise AssertionError(f"timed out waiting for {what}: {last}\n{agent_output(tmp)}")


def _agent(tmp: Path, name: str, servers: list[str], token: str, member: int,
           exit_after: int) -> subprocess.Popen[bytes]:  # fmt: skip
    with open(tmp / f"agent-{name}.err", "wb") as err:
        return start_agent(
            servers[0],
            token,
            f"sim:seed=3,member={member}",
            exit_after_trials=exit_after,
            quiet=False,
            stderr=err,
            more_servers=servers[1:],
        )


def _rows(text: str) -> list[dict[str, str]]:
    return list(csv.DictReader(io.StringIO(text)))


def _connected(st: dict[str, Any]) -> bool:
    return all(t["connected"] for t in st["terminals"])


@pytest.mark.asyncio
async def test_a_dead_nodes_rooms_are_adopted_and_the_survivors_rooms_go_on(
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
    try:
        await a.wait_ready()
        await b.wait_ready()
        sa, sb = await bench_session(a.base), await bench_session(b.base)
        sessions = [sa, sb]
        made_a = await (await sa.post("/api/rooms", json=ROOM_A)).json()
        made_b = await (await sb.post("/api/rooms", json=ROOM_B)).json()
        ida, idb = made_a["room"]["id"], made_b["room"]["id"]
        config_a = made_a["room"]["config"]
        both = [a.ws_base, b.ws_base]
        agents_a = [
            _agent(tmp_path, f"a{i}", both, tok, i, exit_after=2)
            for i, tok in enumerate(made_a["tokens"]["terminals"])
        ]
        (agent_b,) = [
            _agent(tmp_path, "b0", both[::-1], made_b["tokens"]["terminals"][0], 2, exit_after=1)
        ]
        procs = [*agents_a, agent_b]
        page = PatientPage(made_a["tokens"]["patients"][0])
        assert (await page.connect(a.ws_base))["type"] == "welcome"
        await _until(sa, f"/api/rooms/{ida}", _connected, 60.0, "A's agents", tmp_path)
        await _until(sb, f"/api/rooms/{idb}", _connected, 60.0, "B's agent", tmp_path)
        assert (await (await sa.post(f"/api/rooms/{ida}/start", json={})).json())["trial"] == 1
        before = await _until(
            sa,
            f"/api/rooms/{ida}",
            lambda st: st["trial"] is not None and st["trial"]["game_t_s"] > 2.5,
            30.0,
            "2.5 s of A's trial",
            tmp_path,
        )
        game_t_before = before["trial"]["game_t_s"]
        assert (await (await sb.post(f"/api/rooms/{idb}/start", json={})).json())["trial"] == 1

        killed_wall = time.time()
        t_kill = time.monotonic()
        os.kill(a.proc.pid, signal.SIGKILL)  # no goodbye, no unregistering, nothing flushed
        a.proc.wait(5)
        await sessions.pop(0).close()

        # Within the bound: A's room is B's own now, with every agent connected to it.
        adopted = await _until(
            sb, f"/api/rooms/{ida}", _connected, FAILOVER_S, "the adoption", tmp_path
        )
        took = time.monotonic() - t_kill
        assert took <= FAILOVER_S, took
        print(f"failover took {took:.1f} s")  # the figure the report quotes (pytest -s)
        assert adopted["config"] == config_a and adopted["trial"] is None
        assert adopted["state"] == "ready" and adopted["trials_done"] == 1
        live = {r["id"]: r for r in (await (await sb.get("/api/rooms")).json())["live"]}
        assert live[ida]["node_id"] == "node-b" and not live[ida].get("remote")
        assert (await _get(sb, "/api/status"))[1]["nodes"] == [b.base]  # what pages try next
        # The patient page comes back the same way: A is gone, B serves the room.
        await page.closed(5.0)
        page = PatientPage(made_a["tokens"]["patients"][0])
        welcome = await page.follow(both, FAILOVER_S)
        assert (welcome["room"], welcome["slot"]) == (ida, 0)

        # The interrupted trial: aborted at its last flush, its rows up to there kept.
        (aborted,) = (await (await sb.get(f"/api/rooms/{ida}/trials")).json())["trials"]
        assert (aborted["number"], aborted["status"]) == (1, "aborted")
        assert aborted["ended_s"] <= killed_wall
        rows = _rows(await (await sb.get(f"/api/trials/{aborted['id']}/csv")).text())
        assert {r["slot"] for r in rows} == {"0", "1"}
        last_game_t = max(float(r["game_t_s"]) for r in rows)
        assert last_game_t >= game_t_before - 3 * FLUSH_PERIOD_S, (last_game_t, game_t_before)
        t0_wall = aborted["started_s"] + ROOM_A["countdown_s"]
        assert t0_wall + last_game_t <= aborted["ended_s"] + 0.05

        # The next trial, started on B, is played by A's agents to its end.
        assert (await (await sb.post(f"/api/rooms/{ida}/start", json={})).json())["trial"] == 2
        assert await wait_exit(procs, 40.0) == [0, 0, 0], agent_output(tmp_path)
        trials_a = (await (await sb.get(f"/api/rooms/{ida}/trials")).json())["trials"]
        assert [(t["number"], t["status"]) for t in trials_a] == [(1, "aborted"), (2, "complete")]
        rows = _rows(await (await sb.get(f"/api/trials/{trials_a[1]['id']}/csv")).text())
        assert {r["slot"] for r in rows} == {"0", "1"}
        assert max(float(r["game_t_s"]) for r in rows) > ROOM_A["seconds"] - 0.5
        assert any(f.get("trial") == 2 for f in page.frames)  # the page followed trial 2

        # B's own room was not disturbed: its agent never lost its link, its trial ran to the
        # end, and its records hold the whole trial without a hole.
        st_b = (await _get(sb, f"/api/rooms/{idb}"))[1]
        assert st_b["terminals"][0]["reconnects"] == 0
        assert "link lost" not in (tmp_path / "agent-b0.err").read_text()
        (trial_b,) = (await (await sb.get(f"/api/rooms/{idb}/trials")).json())["trials"]
        assert trial_b["status"] == "complete"
        # It ran through the whole failover: begun before the kill, ended after the adoption.
        assert trial_b["started_s"] < killed_wall and trial_b["ended_s"] > killed_wall + took
        game_t = sorted(float(r["game_t_s"]) for r in _rows(
            await (await sb.get(f"/api/trials/{trial_b['id']}/csv")).text()
        ) if float(r["game_t_s"]) >= 0)  # fmt: skip
        assert game_t[0] < 0.5 and game_t[-1] > ROOM_B["seconds"] - 0.5
        assert max(later - earlier for earlier, later in itertools.pairwise(game_t)) < SILENCE_S
    finally:
        stop_all(procs)
        if page is not None:
            await page.close()
        for s in sessions:
            await s.close()
        a.stop()
        b.stop()
