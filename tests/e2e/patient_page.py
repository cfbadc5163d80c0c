"""What a patient page does on /ws/view, as a plain WebSocket client (no browser): hello with
its token, keep the frames it is sent, and when the server is lost, come back as the page's
``ViewSocket`` does (clients/web/js/view_socket.js) — follow a ``redirect`` (after 0.5 s if it
names the server that just failed), ask again after ``unavailable``, try the next server when
one cannot be reached."""

from __future__ import annotations

import asyncio
import time
from collections.abc import Sequence
from typing import Any

import aiohttp


class PatientPage:
    def __init__(self, token: str) -> None:
        self.token = token
        self.frames: list[dict[str, Any]] = []
        self.welcome: dict[str, Any] = {}
        self._http = aiohttp.ClientSession()
        self._reader: asyncio.Task[None] | None = None

    async def connect(self, ws_base: str) -> dict[str, Any]:
        """Say hello at ``ws_base``; the server's first answer (a welcome, or an error)."""
        return await self._hello(f"{ws_base}/ws/view")

    async def _hello(self, url: str) -> dict[str, Any]:
        ws = await self._http.ws_connect(url)
        await ws.send_json({"type": "hello", "protocol": 1, "token": self.token})
        first: dict[str, Any] = await ws.receive_json(timeout=5.0)
        if first["type"] == "welcome":
            self.welcome = first
            self._reader = asyncio.create_task(self._read(ws))
        else:
            await ws.close()
        return first

    async def follow(self, ws_bases: Sequence[str], timeout_s: float) -> dict[str, Any]:
        """Connect again through any of ``ws_bases`` until welcomed; the welcome."""
        deadline = time.monotonic() + timeout_s
        urls = [f"{b}/ws/view" for b in ws_bases]
        url = urls[0]
        failed: str | None = None  # the server of the last attempt that could not connect
        answers: list[str] = []
        while time.monotonic() < deadline:
            try:
                first = await self._hello(url)
            except (aiohttp.ClientError, OSError, TimeoutError) as exc:
                answers.append(f"{url}: {type(exc).__name__}")
                failed = url
                url = urls[(urls.index(url) + 1) % len(urls)] if url in urls else urls[0]
                await asyncio.sleep(0.1)
                continue
            answers.append(f"{url}: {first['type']} {first.get('code', '')}")
            if first["type"] == "welcome":
                return first
            if first.get("code") == "redirect" and first.get("url"):
                if first["url"] == failed:  # the redirecting node does not know it died yet
                    await asyncio.sleep(0.5)
                url = first["url"]
            elif first.get("code") == "unavailable":
                await asyncio.sleep(0.5)
            else:
                raise AssertionError(f"the page was refused: {first}")
        raise AssertionError(f"no welcome within {timeout_s} s: {answers}")

    async def _read(self, ws: aiohttp.ClientWebSocketResponse) -> None:
        async for msg in ws:
            if msg.type is aiohttp.WSMsgType.TEXT:
                data = msg.json()
                if data.get("type") == "frame":
                    self.frames.append(data)

    async def closed(self, timeout_s: float) -> None:
        """Wait until the server ended the page's connection."""
        assert self._reader is not None
        await asyncio.wait_for(self._reader, timeout_s)

    async def close(self) -> None:
        if self._reader is not None:
            self._reader.cancel()
        await self._http.close()
