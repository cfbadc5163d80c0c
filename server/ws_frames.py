"""The server side of RFC 6455 framing for ``/ws/terminal``, sans-IO: bytes in, events out.

Why the terminal socket has its own framing: a terminal sends a state every 10 ms, and through
aiohttp every frame costs a queue hand-off and a task wake-up before the handler sees it — the
largest part of the server's CPU per relayed packet (bench/README.md, loadtest). Here the
frames of a read are parsed in the read's own callback and handed to the handler in place
(:mod:`server.terminal_wire`). aiohttp still does the HTTP upgrade and serves everything else.

What a client may send and what it gets (RFC 6455 §5):

* text frames, possibly fragmented (continuation frames, control frames between them): one
  :class:`Text` per message;
* binary messages: a :class:`Binary` (the protocol is JSON text; the handler refuses them);
* ping: a :class:`Ping`, which the wire answers with a pong; pong: ignored;
* close: a :class:`Close` with the client's code;
* anything the RFC forbids — an unmasked frame, reserved bits or opcodes, a control frame that
  is fragmented or longer than 125 bytes, a continuation with nothing to continue, a new data
  frame inside a fragmented message — is a :class:`Violation` with close code 1002, and a
  message longer than ``max_size`` one with 1009 (what aiohttp answers too). After a violation
  the parser takes no more bytes.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Final, TypeAlias

OP_CONT: Final = 0x0
OP_TEXT: Final = 0x1
OP_BINARY: Final = 0x2
OP_CLOSE: Final = 0x8
OP_PING: Final = 0x9
OP_PONG: Final = 0xA

PROTOCOL_ERROR: Final = 1002
TOO_BIG: Final = 1009
NO_STATUS: Final = 1005


@dataclass(frozen=True, slots=True)
class Text:
    data: bytes


@dataclass(frozen=True, slots=True)
class Binary:
    data: bytes


@dataclass(frozen=True, slots=True)
class Ping:
    data: bytes


@dataclass(frozen=True, slots=True)
class Close:
    code: int
    reason: bytes


@dataclass(frozen=True, slots=True)
class Violation:
    code: int
    reason: str


Event: TypeAlias = Text | Binary | Ping | Close | Violation


def unmask(key: bytes, payload: bytes | bytearray) -> bytes:
    """XOR ``payload`` with the repeated 4-byte ``key`` (as one big integer: a state frame's
    ~150 bytes in two conversions instead of a Python loop per byte)."""
    n = len(payload)
    if key == b"\0\0\0\0" or n == 0:
        return bytes(payload)
    k = int.from_bytes((key * ((n >> 2) + 1))[:n], "little")
    return (int.from_bytes(payload, "little") ^ k).to_bytes(n, "little")


def server_frame(opcode: int, payload: bytes = b"") -> bytes:
    """One unmasked, final frame from the server (servers never mask)."""
    n = len(payload)
    if n < 126:
        head = bytes((0x80 | opcode, n))
    elif n < 65536:
        head = bytes((0x80 | opcode, 126, n >> 8, n & 0xFF))
    else:
        head = bytes((0x80 | opcode, 127)) + n.to_bytes(8, "big")
    return head + payload


def close_frame(code: int, reason: str = "") -> bytes:
    """A close frame with ``code`` (no code for 1005, which must not be sent)."""
    if code == NO_STATUS:
        return server_frame(OP_CLOSE)
    return server_frame(OP_CLOSE, code.to_bytes(2, "big") + reason.encode()[:123])


class FrameParser:
    """Client frames from a byte stream; :meth:`feed` returns the complete events so far."""

    def __init__(self, max_size: int) -> None:
        self.max_size = max_size
        self._buf = bytearray()
        #: The opcode and parts of a fragmented message in progress (None: none).
        self._frag_op: int | None = None
        self._frag: list[bytes] = []
        self._frag_len = 0
        self.failed = False

    def feed(self, data: bytes) -> list[Event]:
        if self.failed:
            return []
        buf = self._buf
        buf += data
        out: list[Event] = []
        pos = 0
        n = len(buf)
        while n - pos >= 2:
            b0 = buf[pos]
            b1 = buf[pos + 1]
            ln = b1 & 0x7F
            head = 2
            if ln == 126:
                if n - pos < 4:
                    break
                ln = (buf[pos + 2] << 8) | buf[pos + 3]
                head = 4
            elif ln == 127:
                if n - pos < 10:
                    break
                ln = int.from_bytes(buf[pos + 2 : pos + 10], "big")
                head = 10
            fin = b0 & 0x80
            op = b0 & 0x0F
            bad = self._check_header(b0, b1, op, fin, ln)
            if bad is not None:
                return self._fail(out, bad)
            if n - pos < head + 4 + ln:
                break
            key = bytes(buf[pos + head : pos + head + 4])
            start = pos + head + 4
            payload = unmask(key, buf[start : start + ln])
            pos = start + ln
            event = self._frame(op, fin, payload)
            if event is not None:
                out.append(event)
                if isinstance(event, Violation):
                    return self._fail(out[:-1], event)
        if pos:
            del buf[:pos]
        return out

    def _check_header(self, b0: int, b1: int, op: int, fin: int, ln: int) -> Violation | None:
        if b0 & 0x70:
            return Violation(PROTOCOL_ERROR, "reserved bits set without an extension")
        if not b1 & 0x80:
            return Violation(PROTOCOL_ERROR, "a client frame must be masked")
        if op >= 0x8:
            if op not in (OP_CLOSE, OP_PING, OP_PONG):
                return Violation(PROTOCOL_ERROR, f"reserved opcode {op:#x}")
            if not fin or ln > 125:
                return Violation(PROTOCOL_ERROR, "a control frame must be whole and ≤ 125 bytes")
            return None
        if op not in (OP_CONT, OP_TEXT, OP_BINARY):
            return Violation(PROTOCOL_ERROR, f"reserved opcode {op:#x}")
        if op == OP_CONT and self._frag_op is None:
            return Violation(PROTOCOL_ERROR, "a continuation frame with nothing to continue")
        if op != OP_CONT and self._frag_op is not None:
            return Violation(PROTOCOL_ERROR, "a new message inside a fragmented one")
        size = ln + (self._frag_len if op == OP_CONT else 0)
        if size > self.max_size:
            return Violation(TOO_BIG, f"message of more than {self.max_size} bytes")
        return None

    def _frame(self, op: int, fin: int, payload: bytes) -> Event | None:
        if op == OP_PING:
            return Ping(payload)
        if op == OP_PONG:
            return None
        if op == OP_CLOSE:
            if len(payload) == 1:
                return Violation(PROTOCOL_ERROR, "a close frame's code is two bytes")
            code = int.from_bytes(payload[:2], "big") if payload else NO_STATUS
            return Close(code, payload[2:])
        if op == OP_CONT:
            self._frag.append(payload)
            self._frag_len += len(payload)
            if not fin:
                return None
            op = self._frag_op or OP_TEXT
            payload = b"".join(self._frag)
            self._frag_op, self._frag, self._frag_len = None, [], 0
        elif not fin:
            self._frag_op, self._frag, self._frag_len = op, [payload], len(payload)
            return None
        return Text(payload) if op == OP_TEXT else Binary(payload)

    def _fail(self, out: list[Event], violation: Violation) -> list[Event]:
        self.failed = True
        self._buf.clear()
        out.append(violation)
        return out
