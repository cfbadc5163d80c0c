"""Test helpers: a real server on an ephemeral loopback port, a logged-in API client, and a
scripted terminal that speaks the wire protocol (no robot, no 1 kHz loop)."""

from __future__ import annotations

import asyncio
import time
from collections.abc import AsyncIterator
from contextlib import asynccontextmanager
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import aiohttp
import orjson
from aiohttp import web
from websockets.asyncio.client import ClientConnection, connect

from game import protocol as p
from server import auth
from server.app import make_app, open_store
from server.hub import Hub
from server.keys import HUB
from server.physio_files import DEFAULT_MAX_BYTES

USER = "ther"
PASSWORD = "correct horse battery"


@dataclass
class Running:
    base: str
    ws_base: str
    hub: Hub
    app: web.Application


@asynccontextmanager
async def running_server(
    data_dir: Path,
    with_user: bool = True,
    metrics_token: str | None = None,
    trusted_proxies: tuple[str, ...] = (),
    physio_max_bytes: int | None = None,
) -> AsyncIterator[Running]:
    if with_user:
        store = open_store(data_dir)
        store.add_therapist(USER, auth.hash_password(PASSWORD, n=2**10), time.time())
        store.close()
    app = make_app(
        data_dir,
        metrics_token=metrics_token,
        trusted_proxies=trusted_proxies,
        physio_max_bytes=DEFAULT_MAX_BYTES if physio_max_bytes is None else physio_max_bytes,
    )
    runner = web.AppRunner(app, handle_signals=False, shutdown_timeout=1.0)
    await runner.setup()
    site = web.TCPSite(runner, "127.0.0.1", 0)
    await site.start()
    port = runner.addresses[0][1]
    try:
        yield Running(f"http://127.0.0.1:{port}", f"ws://127.0.0.1:{port}", app[HUB], app)
    finally:
        await runner.cleanup()


@asynccontextmanager
async def therapist_session(base: str) -> AsyncIterator[aiohttp.ClientSession]:
    # unsafe=True: aiohttp's client refuses cookies from IP hosts by default; browsers do not.
    async with aiohttp.ClientSession(base, cookie_jar=aiohttp.CookieJar(unsafe=True)) as s:
        r = await s.post("/api/login", json={"username": USER, "password": PASSWORD})
        assert r.status == 200, await r.text()
        yield s


async def create_room(s: aiohttp.ClientSession, **config: Any) -> dict[str, Any]:
    r = await s.post("/api/rooms", json=config)
    assert r.status == 201, await r.text()
    data: dict[str, Any] = await r.json()
    return data


async def hello(
    ws_base: str, token: str, endpoint: str = "terminal", protocol: int = p.PROTOCOL_VERSION
) -> tuple[ClientConnection, dict[str, Any]]:
    ws = await connect(f"{ws_base}/ws/{endpoint}", open_timeout=5)
    await ws.send(p.encode(p.Hello(protocol, token, "test", "scripted")).decode())
    first = orjson.loads(await asyncio.wait_for(ws.recv(), 5))
    return ws, first


async def recv_until(ws: ClientConnection, kind: str, timeout: float = 5.0) -> dict[str, Any]:
    deadline = time.monotonic() + timeout
    while True:
        left = deadline - time.monotonic()
        if left <= 0:
            raise TimeoutError(f"no {kind!r} within {timeout} s")
        msg: dict[str, Any] = orjson.loads(await asyncio.wait_for(ws.recv(), left))
        if msg["type"] == kind:
            return msg


def state_frame(seq: int, t: float, x: float = 0.0, f: float = 0.0, e: float | None = None) -> str:
    """A state as a version-1 terminal sends it, or with the hand energy ``e`` (version 2)."""
    version = 1 if e is None else 2
    return p.encode(p.State(seq, t, x, 0.0, x, 0.0, f, 0, e or 0.0), version).decode()
