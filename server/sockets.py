"""WebSocket endpoints: ``/ws/terminal`` for device agents, ``/ws/view`` for patient pages and
viewers. Each bad frame gets an ``error`` with a code and a sentence, then a closed connection;
the room and its other users go on (docs/protocol.md, "Errors and closing").
"""

from __future__ import annotations

import logging
import time
from collections.abc import Awaitable

from aiohttp import WSMsgType, web

from game import protocol as p
from server.hub import Conn, Hub
from server.keys import HUB
from server.room import Room, RoomError, RoomState
from server.terminal_wire import TerminalWire

log = logging.getLogger("haptinet.server")

HELLO_TIMEOUT_S = 5.0
#: A terminal sends ~102 frames/s (states, pings, reports); four times that is a flood.
FLOOD_FRAMES_PER_S = 400
#: aiohttp closes with 1009 by itself beyond this; up to it we answer ``too_big`` ourselves.
TRANSPORT_MAX_BYTES = 65536


class Reject(Exception):
    """A client frame or hello that is refused: answered with ``error`` and a close."""

    def __init__(self, code: p.ErrorCode, message: str, url: str = "") -> None:
        super().__init__(message)
        self.code: p.ErrorCode = code
        self.message = message
        self.url = url


class Flood:
    def __init__(self, limit: int) -> None:
        self.limit = limit
        self.window_start = time.monotonic()
        self.count = 0

    def hit(self) -> bool:
        now = time.monotonic()
        if now - self.window_start >= 1.0:
            self.window_start = now
            self.count = 0
        self.count += 1
        return self.count > self.limit


BINARY_REFUSED = "binary frames are not part of the protocol; send JSON text"


def read_message(data: bytes, flood: Flood, version: int = p.PROTOCOL_VERSION) -> p.Message:
    """A client's text frame, read at the connection's protocol ``version``, as a message;
    :class:`Reject` if it is bad or one too many."""
    if flood.hit():
        raise Reject("flood", f"more than {flood.limit} frames in one second")
    try:
        return p.decode(data, version=version)
    except p.ProtocolError as exc:
        raise Reject(exc.code, exc.reason) from None


async def next_message(
    ws: web.WebSocketResponse, flood: Flood, timeout: float | None
) -> p.Message | None:
    """The next valid message, None when the client closed; :class:`Reject` if it was bad."""
    try:
        msg = await ws.receive(timeout=timeout)
    except TimeoutError:
        raise Reject("unexpected", f"no hello within {HELLO_TIMEOUT_S:g} s") from None
    if msg.type in (WSMsgType.CLOSE, WSMsgType.CLOSING, WSMsgType.CLOSED):
        return None
    if msg.type is WSMsgType.ERROR:
        return None
    if msg.type is WSMsgType.BINARY:
        if flood.hit():
            raise Reject("flood", f"more than {flood.limit} frames in one second")
        raise Reject("malformed", BINARY_REFUSED)
    if msg.type is not WSMsgType.TEXT:
        return None
    return read_message(msg.data, flood)


async def next_wire_message(wire: TerminalWire, flood: Flood, timeout: float) -> p.Message | None:
    """:func:`next_message` for a terminal's own framing (the hello)."""
    try:
        data = await wire.first_text(timeout)
    except TimeoutError:
        raise Reject("unexpected", f"no hello within {HELLO_TIMEOUT_S:g} s") from None
    if data is None and wire.done.done():
        return None
    if data is None:
        if flood.hit():
            raise Reject("flood", f"more than {flood.limit} frames in one second")
        raise Reject("malformed", BINARY_REFUSED)
    return read_message(data, flood)


async def _reject(hub: Hub, c: Conn, code: p.ErrorCode, message: str, url: str = "") -> None:
    hub.close_conn(c, p.CLOSE_CODES[code], p.encode(p.Error(code, message, url)))


async def accept_hello(
    hub: Hub, first: Awaitable[p.Message | None], endpoint: str
) -> tuple[p.Hello, Room, int, str, int]:
    """Check the first message (``first``: its reading) as the hello of ``/ws/<endpoint>``:
    the hello, its room, slot and role, and the protocol version the connection runs."""
    msg = await first
    if msg is None:
        raise Reject("unexpected", "closed before hello")
    if not isinstance(msg, p.Hello):
        raise Reject("unexpected", f"the first message must be hello, got {msg.TYPE}")
    version = p.negotiate(msg.protocol)
    if version is None:
        raise Reject(
            "version",
            f"this server speaks protocol {p.OLDEST_PROTOCOL_VERSION}–{p.PROTOCOL_VERSION}, "
            f"the client {msg.protocol}",
        )
    rec = hub.lookup_token(msg.token)
    if rec is None:
        loc = await hub.locate_elsewhere(msg.token)
        if loc is not None:
            ws_base = "ws" + loc.base_url[4:] if loc.base_url.startswith("http") else loc.base_url
            raise Reject(
                "redirect", f"this room is hosted by node {loc.node_id}", f"{ws_base}/ws/{endpoint}"
            )
    if rec is None and await hub.in_transit(msg.token):
        # Its node died and another is taking the room over: not a bad token, a moment's wait.
        raise Reject("unavailable", "this room's node is down and another node is taking it over")
    if rec is None:
        raise Reject("auth", "unknown or expired token")
    allowed = ("terminal",) if endpoint == "terminal" else ("patient", "viewer")
    if rec.role not in allowed:
        raise Reject("auth", f"a {rec.role} token cannot open /ws/{endpoint}")
    room = hub.live_room(rec.room_id)
    if room is None or room.state is RoomState.CLOSED:
        raise Reject("auth", "the room of this token is closed")
    return msg, room, rec.slot, rec.role, version


async def terminal_socket(request: web.Request) -> web.WebSocketResponse:
    """A device agent's connection. aiohttp answers the upgrade; the frames are read by the
    terminal's own framing (server.terminal_wire), each handled in the read that brought it."""
    hub = request.app[HUB]
    ws = web.WebSocketResponse(
        max_msg_size=TRANSPORT_MAX_BYTES, compress=False, decode_text=False, autoping=True
    )
    wire = TerminalWire.take_over(request, TRANSPORT_MAX_BYTES)
    await ws.prepare(request)
    if wire is None:
        return ws  # the client went away during the upgrade
    c = hub.add_conn(ws, request.transport)
    c.closer = wire
    flood = Flood(FLOOD_FRAMES_PER_S)
    room: Room | None = None
    slot = -1
    version = p.PROTOCOL_VERSION

    def reject(code: p.ErrorCode, message: str) -> None:
        log.info("terminal connection %s rejected: [%s] %s", c.key, code, message)
        hub.close_conn(c, p.CLOSE_CODES[code], p.encode(p.Error(code, message, "")))

    def on_text(data: bytes) -> None:
        if c.closing or room is None:
            return
        try:
            msg = read_message(data, flood, version)
            now = hub.now()
            if not hub.is_live(room):
                hub.close_conn(c, 1000, None)
            elif isinstance(msg, p.State):
                hub.guard(room, room.on_state, slot, msg, now)
            elif isinstance(msg, p.Ping):
                hub.send(c, p.encode(p.Pong(msg.id, msg.t0, now, hub.now())))
            elif isinstance(msg, p.Report):
                hub.guard(room, room.on_report, slot, msg, now)
            elif isinstance(msg, p.Stopped):
                hub.guard(room, room.on_stopped, slot, msg, now)
            elif isinstance(msg, p.Hardware):
                hub.guard(room, room.on_hardware, slot, msg, now)
            else:
                raise Reject("unexpected", f"a terminal does not send {msg.TYPE}")
        except Reject as rej:
            reject(rej.code, rej.message)
        except RoomError as exc:
            reject("unexpected", str(exc))

    def on_binary() -> None:
        if c.closing:
            return
        if flood.hit():
            reject("flood", f"more than {flood.limit} frames in one second")
        else:
            reject("malformed", BINARY_REFUSED)

    try:
        hello, room, slot, role, version = await accept_hello(
            hub, next_wire_message(wire, flood, HELLO_TIMEOUT_S), "terminal"
        )
        c.role, c.room_id, c.slot = role, room.id, slot
        now = hub.now()
        hub.send(c, p.encode(p.Welcome(version, room.id, role, slot, room.config.users, now)))
        hub.guard(room, room.on_join, slot, c.key, now, hello.client, hello.device, version)
        wire.on_text, wire.on_binary = on_text, on_binary
        wire.deliver_early()
        await wire.done
    except Reject as rej:
        log.info("terminal connection %s rejected: [%s] %s", c.key, rej.code, rej.message)
        await _reject(hub, c, rej.code, rej.message, rej.url)
    except RoomError as exc:
        await _reject(hub, c, "unexpected", str(exc))
    finally:
        wire.on_text = wire.on_binary = None
        if room is not None and slot >= 0 and hub.is_live(room):
            hub.guard(room, room.on_drop, slot, c.key, hub.now())
        await hub.remove_conn(c)
    return ws


async def view_socket(request: web.Request) -> web.WebSocketResponse:
    """Patient pages and viewers: read-only. They get frames at 30 Hz and events; anything but
    ping from them is refused."""
    hub = request.app[HUB]
    ws = web.WebSocketResponse(max_msg_size=TRANSPORT_MAX_BYTES, compress=False, decode_text=False)
    await ws.prepare(request)
    c = hub.add_conn(ws)
    flood = Flood(FLOOD_FRAMES_PER_S)
    room: Room | None = None
    try:
        _hello_msg, room, slot, role, version = await accept_hello(
            hub, next_message(c.ws, flood, HELLO_TIMEOUT_S), "view"
        )
        c.role, c.room_id, c.slot = role, room.id, slot
        hub.send(c, p.encode(p.Welcome(version, room.id, role, slot, room.config.users, hub.now())))
        hub.guard(room, room.add_viewer, c.key, slot if role == "patient" else None)
        while not c.closing:
            msg = await next_message(ws, flood, None)
            if msg is None:
                break
            if isinstance(msg, p.Ping):
                hub.send(c, p.encode(p.Pong(msg.id, msg.t0, hub.now(), hub.now())))
            else:
                raise Reject("unexpected", f"a {role} is read-only and cannot send {msg.TYPE}")
    except Reject as rej:
        await _reject(hub, c, rej.code, rej.message, rej.url)
    except RoomError as exc:
        await _reject(hub, c, "unexpected", str(exc))
    finally:
        if room is not None:
            room.remove_viewer(c.key)
        await hub.remove_conn(c)
    return ws
