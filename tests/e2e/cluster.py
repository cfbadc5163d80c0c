"""A server process and agent processes on loopback, for end-to-end tests. Bounded in time."""

from __future__ import annotations

import asyncio
import subprocess
import time
from collections.abc import AsyncIterator, Callable
from contextlib import asynccontextmanager
from pathlib import Path
from typing import Any

import aiohttp
import numpy as np

from harness.launch import BENCH_PASSWORD, BENCH_USER, ServerProcess, start_agent


@asynccontextmanager
async def cluster(tmp: Path) -> AsyncIterator[tuple[ServerProcess, aiohttp.ClientSession]]:
    srv = ServerProcess(tmp / "server")
    session: aiohttp.ClientSession | None = None
    try:
        await srv.wait_ready()
        session = aiohttp.ClientSession(srv.base, cookie_jar=aiohttp.CookieJar(unsafe=True))
        r = await session.post(
            "/api/login", json={"username": BENCH_USER, "password": BENCH_PASSWORD}
        )
        assert r.status == 200
        yield srv, session
    finally:
        if session is not None:
            await session.close()
        srv.stop()


def agents(
    srv: ServerProcess,
    tokens: list[str],
    tmp: Path,
    seed: int = 3,
    exit_after: int | None = 1,
    extra_args: Callable[[int], list[str]] | None = None,
) -> list[subprocess.Popen[bytes]]:
    """One agent per token; each one's stderr goes to ``tmp/agent<i>.err`` (read by
    :func:`agent_output` when a test fails); ``extra_args(i)``: more options for agent i."""
    procs = []
    for i, tok in enumerate(tokens):
        with open(tmp / f"agent{i}.err", "wb") as err:
            procs.append(
                start_agent(
                    srv.ws_base,
                    tok,
                    f"sim:seed={seed},member={i}",
                    tmp / f"agent{i}",
                    exit_after_trials=exit_after,
                    quiet=False,
                    stderr=err,
                    extra_args=extra_args(i) if extra_args is not None else (),
                )
            )
    return procs


def agent_output(tmp: Path) -> str:
    return "\n".join(f"--- {f.name}\n{f.read_text()}" for f in sorted(tmp.glob("agent*.err")))


async def wait_exit(procs: list[subprocess.Popen[bytes]], timeout_s: float) -> list[int]:
    deadline = time.monotonic() + timeout_s
    codes = []
    for pr in procs:
        try:
            codes.append(await asyncio.to_thread(pr.wait, max(0.1, deadline - time.monotonic())))
        except subprocess.TimeoutExpired:
            pr.kill()
            codes.append(-9)
    return codes


def stop_all(procs: list[subprocess.Popen[bytes]]) -> None:
    for pr in procs:
        if pr.poll() is None:
            pr.kill()
            pr.wait(5)


async def status(s: aiohttp.ClientSession, room_id: str) -> dict[str, Any]:
    r = await s.get(f"/api/rooms/{room_id}")
    data: dict[str, Any] = await r.json()
    return data


async def wait_for(
    s: aiohttp.ClientSession,
    room_id: str,
    pred: Any,
    timeout_s: float,
    what: str,
    tmp: Path | None = None,
) -> dict[str, Any]:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        st = await status(s, room_id)
        if pred(st):
            return st
        await asyncio.sleep(0.05)
    logs = agent_output(tmp) if tmp is not None else ""
    raise AssertionError(f"timed out waiting for {what}: {st}\n{logs}")


def load_log(directory: Path) -> dict[str, np.ndarray]:
    files = sorted(directory.glob("*.npz"))
    assert files, f"no 1 kHz log in {directory}"
    with np.load(files[-1]) as z:
        return {k: z[k] for k in z.files}
