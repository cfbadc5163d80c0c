"""The terminal socket's connection after the upgrade: frames handled in the read's own callback.

aiohttp answers the upgrade request of ``/ws/terminal`` (headers, the 101); before it does,
:meth:`TerminalWire.take_over` makes this object the transport's protocol, so every byte the
terminal sends from then on is parsed here (:mod:`server.ws_frames`) and each text message goes
straight to the handler's callback — no queue and no task wake-up per frame, which is what a
state every 10 ms from every terminal costs through aiohttp's reader (bench/README.md, loadtest).
A compliant client sends nothing before it has the 101 (RFC 6455 §4.1), so no frame is left
behind in aiohttp's parser.

aiohttp's own request handler stays in the loop for what it owns: flow control (the transport's
pause/resume go to it, so ``WebSocketResponse.send_frame``'s drain still works) and its clean-up
when the connection ends (``connection_lost`` is passed on). The server writes its frames as
before (:mod:`server.transport`); only the close handshake is done here (:meth:`close`), since
aiohttp's ``close`` would wait for a reply that its reader never sees.
"""

from __future__ import annotations

import asyncio
from collections import deque
from collections.abc import Callable
from typing import Any, cast

from server import ws_frames as wf

#: A close we sent is answered within this, or the connection is dropped.
CLOSE_TIMEOUT_S = 2.0


class TerminalWire(asyncio.Protocol):
    def __init__(self, http: asyncio.BaseProtocol, transport: asyncio.Transport, max_size: int):
        self._http = http
        self.transport = transport
        self._parser = wf.FrameParser(max_size)
        #: The handler's callbacks once it has read the hello; text before that waits in _early.
        self.on_text: Callable[[bytes], None] | None = None
        self.on_binary: Callable[[], None] | None = None
        self._early: deque[bytes | None] = deque()
        self._waiter: asyncio.Future[None] | None = None
        loop = asyncio.get_running_loop()
        #: Resolved when the connection has ended (either side, or lost).
        self.done: asyncio.Future[None] = loop.create_future()
        self._close_sent = False
        self._close_timer: asyncio.TimerHandle | None = None

    @classmethod
    def take_over(cls, request: Any, max_size: int) -> TerminalWire | None:
        """Become the protocol of ``request``'s transport (None: it has no transport, e.g. the
        client has gone)."""
        transport = request.transport
        if transport is None or transport.is_closing():
            return None
        tr = cast(asyncio.Transport, transport)
        wire = cls(request.protocol, tr, max_size)
        tr.set_protocol(wire)
        return wire

    # -- reading (the hello, before the handler switches to callbacks) ---------------------------

    async def first_text(self, timeout_s: float) -> bytes | None:
        """The first text message (None: the connection ended first). TimeoutError after
        ``timeout_s``."""
        async with asyncio.timeout(timeout_s):
            while not self._early:
                if self.done.done():
                    return None
                self._waiter = asyncio.get_running_loop().create_future()
                await self._waiter
        return self._early.popleft()

    def deliver_early(self) -> None:
        """Hand what arrived after the hello to the callbacks (call after setting them)."""
        while self._early:
            data = self._early.popleft()
            if data is None:
                if self.on_binary is not None:
                    self.on_binary()
            elif self.on_text is not None:
                self.on_text(data)

    # -- asyncio.Protocol ------------------------------------------------------------------------

    def data_received(self, data: bytes) -> None:
        for ev in self._parser.feed(data):
            if type(ev) is wf.Text:
                on_text = self.on_text
                if on_text is not None and not self._early:
                    on_text(ev.data)
                else:
                    self._queue(ev.data)
            elif type(ev) is wf.Ping:
                self._write(wf.server_frame(wf.OP_PONG, ev.data))
            elif type(ev) is wf.Binary:
                if self.on_binary is not None and not self._early:
                    self.on_binary()
                else:
                    self._queue(None)
            elif type(ev) is wf.Close:
                if not self._close_sent:
                    # Echo the client's close (RFC 6455 §5.5.1), then end the connection.
                    self._write(wf.close_frame(ev.code))
                self.transport.close()
            elif type(ev) is wf.Violation:
                self.close(ev.code, ev.reason)

    def eof_received(self) -> bool | None:
        return None  # the transport closes itself

    def connection_lost(self, exc: Exception | None) -> None:
        if self._close_timer is not None:
            self._close_timer.cancel()
        if not self.done.done():
            self.done.set_result(None)
        self._wake()
        self._http.connection_lost(exc)

    def pause_writing(self) -> None:
        self._http.pause_writing()

    def resume_writing(self) -> None:
        self._http.resume_writing()

    # -- closing ---------------------------------------------------------------------------------

    def close(self, code: int, reason: str = "") -> None:
        """Start the close handshake with ``code``; the connection ends when the client answers
        (or after :data:`CLOSE_TIMEOUT_S`)."""
        if self._close_sent or self.transport.is_closing():
            return
        self._close_sent = True
        self._write(wf.close_frame(code, reason))
        loop = asyncio.get_running_loop()
        self._close_timer = loop.call_later(CLOSE_TIMEOUT_S, self.transport.abort)

    def _write(self, frame: bytes) -> None:
        if not self.transport.is_closing():
            self.transport.write(frame)

    def _queue(self, data: bytes | None) -> None:
        self._early.append(data)
        self._wake()

    def _wake(self) -> None:
        w = self._waiter
        if w is not None and not w.done():
            w.set_result(None)
        self._waiter = None
