"""``/ws/dashboard``: the therapist dashboards' push stream of room-list events.

What it replaces is polling ``GET /api/rooms``, so it asks for what that asks for: the
therapist's session cookie, checked before the upgrade (401 without one, as the API answers; the
checks are :func:`server.api.room_events`', the socket is :meth:`DashStream.serve`'s). A
browser sends the cookie (``SameSite=Strict``) only from this server's own pages; the
``Origin`` must be this server as well, so another site's page cannot open it even where a
browser is lax about cookies on WebSocket handshakes. The session is checked again every
:data:`SESSION_RECHECK_S` and a logout ends its streams at once.

The stream is one way (server → browser), JSON text frames:

* ``{"type": "welcome", "node_id", "live"}`` first;
* the events of :mod:`server.dash_events` (``room_created`` … ``node_left``);
* ``{"type": "feed", "live"}`` whenever this server's source of events goes down or comes back.
  A lone server's source is itself (always live); a cluster node's is its Redis subscription
  (server.cluster.subscriber). While not live the dashboard polls ``GET /api/rooms``, and when
  live again reads the list once, since the events in between were missed.

A browser that sends anything is closed (1008): the stream is read-only.
"""

from __future__ import annotations

import json
from collections.abc import Awaitable, Callable

from aiohttp import WSMsgType, web

from server import auth
from server.dash_events import DashEvent, NodeGone, NodeJoined, RoomClosed, RoomListed, encode
from server.transport import Conn, Transport

#: How often an open stream's session is checked again (it expires after 12 h; a logout ends it
#: at once, see :meth:`DashStream.end_session`).
SESSION_RECHECK_S = 30.0
#: aiohttp pings the browser this often and closes the stream when no pong comes back, so a
#: vanished browser does not keep a connection and its queue.
HEARTBEAT_S = 20.0
CLOSE_SESSION_ENDED = 4401


class DashStream:
    """The connected dashboards and what is pushed to them."""

    def __init__(self) -> None:
        # A transport of its own: dashboards are not the terminals and viewers /api/status counts.
        self.transport = Transport()
        #: Connection key → the SHA-256 of its login session (a logout ends those streams).
        self._sessions: dict[int, str] = {}
        #: Connection key → the therapist whose dashboard it is (None: an administrator's, told
        #: every room), and the rooms it has been told of (so it hears of their closing).
        self._reader: dict[int, int | None] = {}
        self._told: dict[int, set[str]] = {}
        self.node_id: str | None = None
        #: Whether this server hears every room-list event (a cluster node: its subscription).
        self.live = True

    def count(self) -> int:
        return len(self._sessions)

    def publish(self, event: DashEvent) -> None:
        """Push one event to every dashboard that may read its room (server.access: a room's
        listing names its ``readers``; an administrator's dashboard is told every room). Never
        blocks: a slow dashboard queues or is closed."""
        if not self._sessions:
            return
        if isinstance(event, NodeGone):
            self._send_all(encode(event).encode())
            return
        frames: dict[tuple[str, ...], bytes] = {}  # one encoding per distinct set of rooms told
        conns = self.transport.conns
        for key in self._sessions:
            c = conns.get(key)
            if c is None:
                continue
            told = self._told.setdefault(key, set())
            shown = self._shown(event, self._reader[key], told)
            if shown is None:
                continue
            frame = frames.get(shown[0])
            if frame is None:
                frame = frames[shown[0]] = encode(shown[1]).encode()
            self.transport.send(c, frame)

    @staticmethod
    def _shown(
        event: RoomListed | RoomClosed | NodeJoined, reader: int | None, told: set[str]
    ) -> tuple[tuple[str, ...], DashEvent] | None:
        """What of ``event`` a dashboard of ``reader`` (None: an administrator) is told, keyed by
        the rooms it names; None: nothing. ``told`` (the rooms it was told of) is updated."""
        match event:
            case RoomListed(_, room):
                if reader is not None and reader not in room.get("readers", ()):
                    return None
                told.add(event.room_id)
                return (event.room_id,), event
            case RoomClosed(room_id):
                if room_id not in told and reader is not None:
                    return None
                told.discard(room_id)
                return (room_id,), event
            case NodeJoined(node_id, base_url, rooms, t_s):
                own = tuple(r for r in rooms if reader is None or reader in r.get("readers", ()))
                told.update(str(r["id"]) for r in own)
                key = ("node_joined", *(str(r["id"]) for r in own))
                return key, NodeJoined(node_id, base_url, own, t_s)

    def set_live(self, live: bool) -> None:
        if live != self.live:
            self.live = live
            self._send_all(json.dumps({"type": "feed", "live": live}).encode())

    def _send_all(self, frame: bytes) -> None:
        conns = self.transport.conns
        for key in self._sessions:
            c = conns.get(key)
            if c is not None:
                self.transport.send(c, frame)

    def add(
        self,
        ws: web.WebSocketResponse,
        request: web.Request,
        session_hash: str,
        reader: int | None = None,
    ) -> Conn:
        c = self.transport.add_conn(ws, request.transport)
        self._sessions[c.key] = session_hash
        self._reader[c.key] = reader
        welcome = {"type": "welcome", "node_id": self.node_id, "live": self.live}
        self.transport.send(c, json.dumps(welcome).encode())
        return c

    async def remove(self, c: Conn) -> None:
        self._sessions.pop(c.key, None)
        self._reader.pop(c.key, None)
        self._told.pop(c.key, None)
        await self.transport.remove_conn(c)

    def end_session(self, session_token: str) -> None:
        """The therapist logged out: their streams end now."""
        gone = auth.token_hash(session_token)
        for key, h in list(self._sessions.items()):
            c = self.transport.conns.get(key)
            if h == gone and c is not None:
                self.transport.close_conn(c, CLOSE_SESSION_ENDED, _error("logged out"))

    async def close_all(self, timeout_s: float) -> None:
        err = _error("the server is stopping")
        await self.transport.close_all(1001, err, timeout_s)

    async def serve(
        self,
        request: web.Request,
        session_token: str,
        still_valid: Callable[[], Awaitable[bool]],
        reader: int | None = None,
    ) -> web.WebSocketResponse:
        """Run one dashboard's stream until it closes. The caller has checked the credential
        (server.api: the session cookie, the origin); ``still_valid`` checks it again.
        ``reader``: the therapist it is told the rooms of (None: an administrator, every room)."""
        ws = web.WebSocketResponse(heartbeat=HEARTBEAT_S, compress=False, max_msg_size=4096)
        await ws.prepare(request)
        c = self.add(ws, request, auth.token_hash(session_token), reader)
        try:
            while not c.closing:
                try:
                    msg = await ws.receive(timeout=SESSION_RECHECK_S)
                except TimeoutError:
                    if not await still_valid():
                        self.transport.close_conn(c, CLOSE_SESSION_ENDED, _error("session expired"))
                    continue
                if msg.type in _CLOSED:
                    break
                self.transport.close_conn(c, 1008, _error("the dashboard stream is read-only"))
        finally:
            await self.remove(c)
        return ws


_CLOSED = (WSMsgType.CLOSE, WSMsgType.CLOSING, WSMsgType.CLOSED, WSMsgType.ERROR)


def _error(message: str) -> bytes:
    return json.dumps({"type": "error", "message": message}).encode()


__all__ = ["DashStream"]
