"""The transport: frames onto the WebSocket connections, without ever blocking the relay.

A frame is written straight to the socket's transport (framed here, one write per connection per
event-loop iteration) while the socket keeps up and nothing is queued before it; otherwise it goes
through the connection's queue and writer task, which honours aiohttp's flow control. A
connection whose queue overflows is too slow to be useful and is closed.
"""

from __future__ import annotations

import asyncio
import itertools
from dataclasses import dataclass, field
from typing import Protocol, cast

from aiohttp import WSMsgType, web

#: A connection whose unsent frames pile up beyond this is too slow to be useful (and would eat
#: memory): it is closed. A terminal normally has < 5 queued.
MAX_QUEUED_FRAMES = 2000
#: A frame goes straight into the socket's transport while the transport holds less than this
#: unsent (and nothing is queued before it); beyond, frames wait in the connection's queue for its
#: writer task, which honours aiohttp's flow control.
DIRECT_WRITE_MAX_BUFFERED = 65536


class Closer(Protocol):
    """The close handshake of a connection whose reads aiohttp no longer sees."""

    @property
    def done(self) -> asyncio.Future[None]: ...

    def close(self, code: int, reason: str = "") -> None: ...


class WriteTarget(Protocol):
    """What the direct-write path needs of a socket's transport. A protocol, not
    ``asyncio.WriteTransport``: uvloop's transports have these methods without that base."""

    def write(self, data: bytes) -> None: ...

    def is_closing(self) -> bool: ...

    def get_write_buffer_size(self) -> int: ...


def _write_target(transport: object) -> WriteTarget | None:
    if all(
        callable(getattr(transport, name, None))
        for name in ("write", "is_closing", "get_write_buffer_size")
    ):
        return cast(WriteTarget, transport)
    return None


@dataclass
class Conn:
    key: int
    ws: web.WebSocketResponse
    role: str = ""
    room_id: str | None = None
    slot: int = -1
    queue: asyncio.Queue[tuple[bytes, int | None]] = field(default_factory=asyncio.Queue)
    writer: asyncio.Task[None] | None = None
    closing: bool = False
    #: The socket's transport, for the direct-write fast path of :meth:`Transport.send` (None:
    #: always through the queue).
    transport: WriteTarget | None = None
    #: Framed bytes for the transport, written together at the end of this loop iteration.
    pending: list[bytes] = field(default_factory=list)
    #: Who closes the connection when it does its own framing (server.terminal_wire); None:
    #: aiohttp's ``ws.close``.
    closer: Closer | None = None


def _ws_text_header(n: int) -> bytes:
    """RFC 6455 header of one unmasked, final text frame of ``n`` payload bytes (n < 2^16)."""
    if n < 126:
        return bytes((0x81, n))
    return bytes((0x81, 126, n >> 8, n & 0xFF))


class Transport:
    """The live connections by key, and how frames reach them."""

    def __init__(self) -> None:
        self.conns: dict[int, Conn] = {}
        self._keys = itertools.count(1)
        #: Frames written straight to a transport vs through a writer task (for the load test).
        self.direct_frames = 0
        self.queued_frames = 0
        self.direct_writes = 0
        #: Connections with framed bytes in ``pending``; flushed once per loop iteration.
        self._dirty: list[Conn] = []

    def send(self, c: Conn, frame: bytes) -> None:
        if c.closing:
            return
        tr = c.transport
        if (
            tr is not None
            and c.queue.empty()
            and len(frame) < 65536
            and not tr.is_closing()
            and not c.ws.closed
            and tr.get_write_buffer_size() < DIRECT_WRITE_MAX_BUFFERED
        ):
            # Nothing is queued before this frame and the socket keeps up: no queue and no task
            # switch. The frame joins the connection's pending bytes, which go to the transport in
            # one write at the end of this event-loop iteration (:meth:`_flush_pending`), so the
            # frames a connection gets in one iteration cost one system call.
            if not c.pending:
                if not self._dirty:
                    asyncio.get_running_loop().call_soon(self._flush_pending)
                self._dirty.append(c)
            c.pending.append(_ws_text_header(len(frame)))
            c.pending.append(frame)
            self.direct_frames += 1
            return
        if c.pending:
            self._flush_conn(c)  # keep the order: what is pending goes before anything queued
        self.queued_frames += 1
        if c.queue.qsize() > MAX_QUEUED_FRAMES:
            self.close_conn(
                c,
                1008,
                b'{"type":"error","code":"flood","message":'
                b'"client too slow: outbound queue overflow"}',
            )
            return
        c.queue.put_nowait((frame, None))

    def _flush_conn(self, c: Conn) -> None:
        data = b"".join(c.pending)
        c.pending.clear()
        tr = c.transport
        # Never after a close frame (aiohttp answers a client's close by itself): dropped, as the
        # writer task's send would have been.
        if tr is not None and not tr.is_closing() and not c.ws.closed:
            tr.write(data)
            self.direct_writes += 1

    def _flush_pending(self) -> None:
        dirty, self._dirty = self._dirty, []
        for c in dirty:
            if c.pending:
                self._flush_conn(c)

    def close_conn(self, c: Conn, code: int, error_frame: bytes | None) -> None:
        if c.closing:
            return
        if c.pending:
            self._flush_conn(c)
        c.closing = True
        if error_frame is not None:
            c.queue.put_nowait((error_frame, None))
        c.queue.put_nowait((b"", code))

    def add_conn(
        self, ws: web.WebSocketResponse, transport: asyncio.BaseTransport | None = None
    ) -> Conn:
        c = Conn(next(self._keys), ws)
        c.transport = _write_target(transport)
        c.writer = asyncio.get_running_loop().create_task(self._writer(c))
        self.conns[c.key] = c
        return c

    async def remove_conn(self, c: Conn) -> None:
        self.conns.pop(c.key, None)
        if c.pending:
            self._flush_conn(c)
        if c.writer is not None and not c.writer.done():
            if not c.closing:
                c.closing = True
                c.queue.put_nowait((b"", 1000))
            try:
                await asyncio.wait_for(c.writer, 2.0)
            except (TimeoutError, asyncio.CancelledError):
                c.writer.cancel()

    async def close_all(self, code: int, error_frame: bytes, timeout_s: float) -> None:
        """Close every connection with ``error_frame``; wait up to ``timeout_s`` for their
        writers to send it."""
        for c in list(self.conns.values()):
            self.close_conn(c, code, error_frame)
        writers = [c.writer for c in self.conns.values() if c.writer is not None]
        if writers:
            await asyncio.wait(writers, timeout=timeout_s)

    async def _writer(self, c: Conn) -> None:
        ws = c.ws
        q = c.queue
        try:
            while True:
                frame, close_code = await q.get()
                if close_code is not None:
                    if c.closer is not None:
                        c.closer.close(close_code)
                        await c.closer.done
                    else:
                        await ws.close(code=close_code)
                    return
                await ws.send_frame(frame, WSMsgType.TEXT)
        except (ConnectionError, RuntimeError, asyncio.CancelledError):
            return
