"""Scale-out end to end: two server processes share a Redis room directory and PostgreSQL
records. A join link given to the wrong node leads the agent to the node hosting its room; every
room and record is visible from either node; a killed node's rooms are taken over by the other
(tests/e2e/test_failover.py holds what the agents and the records do then)."""

from __future__ import annotations

import asyncio
import os
import signal
import subprocess
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import aiohttp
import pytest

from tests.server.cluster import redis_and_postgres, require_modules

require_modules("redis", "psycopg")

from harness.launch import (  # noqa: E402 (after the dependency check)
    BENCH_PASSWORD,
    BENCH_USER,
    ServerProcess,
    start_agent,
)
from tests.server.cluster.services import (  # noqa: E402
    PostgresService,
    RedisService,
)


@pytest.fixture(scope="module")
def services() -> Iterator[tuple[RedisService, PostgresService]]:
    with redis_and_postgres() as services:
        yield services


async def _session(base: str) -> aiohttp.ClientSession:
    s = aiohttp.ClientSession(base, cookie_jar=aiohttp.CookieJar(unsafe=True))
    r = await s.post("/api/login", json={"username": BENCH_USER, "password": BENCH_PASSWORD})
    assert r.status == 200, await r.text()
    return s


async def _live(s: aiohttp.ClientSession) -> dict[str, Any]:
    data = await (await s.get("/api/rooms")).json()
    return {r["id"]: r for r in data["live"]}


@pytest.mark.asyncio
async def test_two_nodes_share_rooms_and_records_and_take_over_a_dead_nodes_room(
    services: tuple[RedisService, PostgresService], tmp_path: Path
) -> None:
    redis, pg = services
    nodes = [
        ServerProcess(
            tmp_path / name,
            records=pg.dsn,
            extra_args=["--redis-url", redis.url, "--node-id", name],
        )
        for name in ("node-a", "node-b")
    ]
    agent: subprocess.Popen[bytes] | None = None
    sessions: list[aiohttp.ClientSession] = []
    try:
        for n in nodes:
            await n.wait_ready()
        a, b = nodes
        sa, sb = await _session(a.base), await _session(b.base)
        sessions = [sa, sb]
        room_a = await (
            await sa.post(
                "/api/rooms",
                json={
                    "users": 1,
                    "condition": "solo",
                    "seconds": 3,
                    "countdown_s": 0.5,
                    "trials": 1,
                    "autostart": True,
                    "name": "on A",
                },
            )
        ).json()
        room_b = await (
            await sb.post(
                "/api/rooms", json={"users": 1, "condition": "solo", "seconds": 3, "name": "on B"}
            )
        ).json()
        ida, idb = room_a["room"]["id"], room_b["room"]["id"]

        # Either node's dashboard sees both rooms (the directory), with the hosting node.
        for s in sessions:
            live = await _live(s)
            assert {ida, idb} <= set(live)
            assert live[ida]["node_id"] == "node-a" and live[idb]["node_id"] == "node-b"

        # A's join link handed to B: the agent is sent on to A and runs the trial there.
        with open(tmp_path / "agent.err", "wb") as err:
            agent = start_agent(
                b.ws_base,
                room_a["tokens"]["terminals"][0],
                "sim:seed=3",
                exit_after_trials=1,
                quiet=False,
                stderr=err,
            )
        code = await asyncio.to_thread(agent.wait, 40)
        log = (tmp_path / "agent.err").read_text()
        assert code == 0, log
        assert "redirected" in log and a.ws_base in log

        # The trial's records are in the shared PostgreSQL: B serves them too.
        for s in sessions:
            trials = (await (await s.get(f"/api/rooms/{ida}/trials")).json())["trials"]
            assert [t["status"] for t in trials] == ["complete"]
        tid = trials[0]["id"]
        rows = (await (await sb.get(f"/api/trials/{tid}/csv")).text()).splitlines()
        assert len(rows) > 250  # ~3 s at 100 Hz, written by node A, read through node B

        # Node A dies without a goodbye: B takes its room over within a few seconds (it is
        # B's own then, not a remote listing); B's own room and every record stay.
        os.kill(a.proc.pid, signal.SIGKILL)
        a.proc.wait(5)
        t_kill = time.monotonic()

        def adopted(live: dict[str, Any]) -> bool:
            room = live.get(ida)
            return room is not None and room["node_id"] == "node-b" and not room.get("remote")

        while not adopted(live := await _live(sb)):
            assert time.monotonic() - t_kill < 10.0, f"the dead node's room was not adopted: {live}"
            await asyncio.sleep(0.2)
        assert idb in live and live[idb]["node_id"] == "node-b"
        trials = (await (await sb.get(f"/api/rooms/{ida}/trials")).json())["trials"]
        assert [t["status"] for t in trials] == ["complete"]
    finally:
        for s in sessions:
            await s.close()
        if agent is not None and agent.poll() is None:
            agent.kill()
        for n in nodes:
            n.stop()
