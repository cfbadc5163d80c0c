"""The 3D lab view's socket, ``/ws/lab``: meshcat's browser viewer driven over our own WebSocket.

The scene and its commands are ``server.lab_scene`` (sans-IO, one per connection); this module
streams them.

Wire: the page sends ``hello`` (JSON text, as on ``/ws/view``) first; the server answers
``welcome`` (text), the replay (binary), then at ~30 Hz binary updates and, when they change,
``lab`` text messages for the overlay: ``{"type": "lab", "state", "trial", "game_t", "seconds",
"score", "caught", "dropped", "users"}``. Errors are ``error`` text messages and a close, with the
codes of docs/protocol.md; the page may send only ``ping``.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
from collections.abc import Sequence

import orjson
from aiohttp import web

from game import protocol as p
from server.hub import Hub
from server.keys import HUB
from server.lab_scene import LabScene, encode, scene_frames, translation
from server.room import VIEW_PERIOD_S, Room, RoomState
from server.sockets import (
    FLOOD_FRAMES_PER_S,
    HELLO_TIMEOUT_S,
    TRANSPORT_MAX_BYTES,
    Flood,
    Reject,
    accept_hello,
    next_message,
)

log = logging.getLogger("haptinet.server")

# -- the socket ----------------------------------------------------------------------------------


LAB_SOCKETS: web.AppKey[set[web.WebSocketResponse]] = web.AppKey("lab_sockets")


async def _close(ws: web.WebSocketResponse, code: p.ErrorCode, message: str, close: int) -> None:
    with contextlib.suppress(ConnectionError, RuntimeError):
        if not ws.closed:
            await ws.send_str(p.encode(p.Error(code, message)).decode())
            await ws.close(code=close)


async def _reader(ws: web.WebSocketResponse, pongs: list[str], hub: Hub) -> None:
    """Read-only socket: a ping gets a pong (sent by the pusher); anything else is refused."""
    flood = Flood(FLOOD_FRAMES_PER_S)
    while True:
        msg = await next_message(ws, flood, None)
        if msg is None:
            return
        if isinstance(msg, p.Ping):
            t = hub.now()
            pongs.append(p.encode(p.Pong(msg.id, msg.t0, t, t)).decode())
        else:
            raise Reject("unexpected", f"the lab view is read-only and cannot send {msg.TYPE}")


async def _pusher(ws: web.WebSocketResponse, hub: Hub, room: Room, pongs: list[str]) -> None:
    """Replay the scene, then send what changed at the view rate until the room closes."""
    scene = LabScene(room.config.users)
    now = hub.now()
    frame = room.view_frame(now)
    for data in scene.replay(frame):
        await ws.send_bytes(data)
    loop = asyncio.get_running_loop()
    next_t = loop.time()
    while not ws.closed:
        while pongs:
            await ws.send_str(pongs.pop(0))
        if not hub.is_live(room) or room.state is RoomState.CLOSED:
            raise Reject("room_closed", room.closed_reason or "the room is closed")
        now = hub.now()
        frame = room.view_frame(now)
        for data in scene.update(frame):
            await ws.send_bytes(data)
        ov = scene.overlay(frame, now)
        if ov is not None:
            await ws.send_str(orjson.dumps(ov).decode())
        # A fixed rhythm; after a stall (a slow client's backpressure) it skips, never bursts.
        next_t = max(next_t + VIEW_PERIOD_S, loop.time())
        await asyncio.sleep(next_t - loop.time())


async def lab_socket(request: web.Request) -> web.WebSocketResponse:
    hub = request.app[HUB]
    ws = web.WebSocketResponse(max_msg_size=TRANSPORT_MAX_BYTES, compress=False)
    await ws.prepare(request)
    sockets = request.app[LAB_SOCKETS]
    sockets.add(ws)
    tasks: list[asyncio.Task[None]] = []
    try:
        first = next_message(ws, Flood(FLOOD_FRAMES_PER_S), HELLO_TIMEOUT_S)
        _, room, slot, role, version = await accept_hello(hub, first, "lab")
        welcome = p.Welcome(version, room.id, role, slot, room.config.users, hub.now())
        await ws.send_str(p.encode(welcome).decode())
        pongs: list[str] = []
        tasks = [
            asyncio.create_task(_reader(ws, pongs, hub)),
            asyncio.create_task(_pusher(ws, hub, room, pongs)),
        ]
        done, _ = await asyncio.wait(tasks, return_when=asyncio.FIRST_COMPLETED)
        # Both tasks stop before anything else touches the socket: aiohttp allows one reader,
        # and the error frame must not interleave with a half-sent update.
        await _cancel(tasks)
        for t in done:
            t.result()  # a Reject from either side is answered below
    except Reject as rej:
        await _cancel(tasks)
        await _close(ws, rej.code, rej.message, p.CLOSE_CODES[rej.code])
    except (ConnectionError, RuntimeError):
        pass  # the client went away mid-send
    finally:
        await _cancel(tasks)
        sockets.discard(ws)
        if not ws.closed:
            await ws.close()
    return ws


async def _cancel(tasks: list[asyncio.Task[None]]) -> None:
    for t in tasks:
        t.cancel()
    for t in tasks:
        with contextlib.suppress(asyncio.CancelledError):
            await asyncio.wait([t])


async def _on_shutdown(app: web.Application) -> None:
    live = app[LAB_SOCKETS]
    for ws in list(live):
        await _close(
            ws, "server_shutdown", "the server is stopping", p.CLOSE_CODES["server_shutdown"]
        )


def add_routes(app: web.Application) -> None:
    """Register ``/ws/lab``."""
    live: set[web.WebSocketResponse] = set()
    app[LAB_SOCKETS] = live
    app.router.add_get("/ws/lab", lab_socket)
    app.on_shutdown.append(_on_shutdown)


__all__: Sequence[str] = (
    "LabScene",
    "add_routes",
    "encode",
    "lab_socket",
    "scene_frames",
    "translation",
)
