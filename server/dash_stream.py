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
from server.dash_events import DashEvent, encode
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
        self.node_id: str | None = None
        #: Whether this server hears every room-list event (a cluster node: its subscription).
        self.live = True

    def count(self) -> int:
        return len(self._sessions)

    def publish(self, event: DashEvent) -> None:
        """Push one event to every dashboard (never blocks: a slow one queues or is closed)."""
        if self._sessions:
            self._send_all(encode(event).encode())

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

    def add(self, ws: web.WebSocketResponse, request: web.Request, session_hash: str) -> Conn:
        c = self.transport.add_conn(ws, request.transport)
        self._sessions[c.key] = session_hash
        welcome = {"type": "welcome", "node_id": self.node_id, "live": self.live}
        self.transport.send(c, json.dumps(welcome).encode())
        return c

    async def remove(self, c: Conn) -> None:
        self._sessions.pop(c.key, None)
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
    ) -> web.WebSocketResponse:
        """Run one dashboard's stream until it closes. The caller has checked the credential
        (server.api: the session cookie, the origin); ``still_valid`` checks it again."""
        ws = web.WebSocketResponse(heartbeat=HEARTBEAT_S, compress=False, max_msg_size=4096)
        await ws.prepare(request)
        c = self.add(ws, request, auth.token_hash(session_token))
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
