"""Framing for the board's serial protocol: CRC-16/CCITT-FALSE and COBS. Pure.

A frame on the wire is ``COBS(type ‖ body ‖ crc16_le(type ‖ body)) ‖ 0x00`` (the layout and why:
``docs/device-protocol.md`` §2). COBS (Cheshire & Baker, IEEE/ACM ToN 7(2), 1999) leaves no zero
byte inside a frame, so 0x00 always ends one and a reader that starts mid-stream, or meets garbage,
loses at most the frame it is in.

>>> cobs_encode(bytes([0x11, 0x22, 0x00, 0x33])).hex()
'0311220233'
>>> hex(crc16(b"123456789"))
'0x29b1'
"""

from __future__ import annotations

import binascii
from collections.abc import Callable

# The `cobs` package is C; it ships no type information.
from cobs.cobs import DecodeError as CobsDecodeError  # type: ignore[import-untyped]
from cobs.cobs import decode as _cobs_decode
from cobs.cobs import encode as _cobs_encode

_encode: Callable[[bytes], bytes] = _cobs_encode
_decode: Callable[[bytes], bytes] = _cobs_decode


def crc16(data: bytes, crc: int = 0xFFFF) -> int:
    """CRC-16/CCITT-FALSE (poly 0x1021, init 0xFFFF, no reflection): ``b"123456789"`` → 0x29B1."""
    # binascii's CRC-CCITT is exactly this polynomial without reflection, in C.
    return binascii.crc_hqx(data, crc)


def cobs_encode(data: bytes) -> bytes:
    """COBS (Cheshire & Baker 1999): ``data`` with no 0x00 left; the delimiter is not added."""
    return _encode(data)


def cobs_decode(enc: bytes) -> bytes:
    """Undo :func:`cobs_encode`; raises :class:`ProtocolError` ``bad_cobs`` on invalid input."""
    try:
        return _decode(enc)
    except CobsDecodeError:
        raise ProtocolError("bad_cobs", "not a valid COBS frame") from None


# The algorithm in plain Python, for a firmware author to read and for the tests to check the
# C implementation against. Not used on the wire: on this project's slow reference VM it costs
# ~6 µs (encode) and ~9 µs (decode) per state frame against ~0.35 and ~0.5 µs for the C one.
def cobs_encode_reference(data: bytes) -> bytes:
    out = bytearray()
    segments = data.split(b"\0")
    last = len(segments) - 1
    for i, seg in enumerate(segments):
        while len(seg) >= 254:
            # A full block (code 0xFF) implies no zero after it.
            out.append(0xFF)
            out += seg[:254]
            seg = seg[254:]
            if not seg and i == last:
                return bytes(out)
        out.append(len(seg) + 1)
        out += seg
    return bytes(out)


def cobs_decode_reference(enc: bytes) -> bytes:
    out = bytearray()
    i = 0
    n = len(enc)
    while i < n:
        code = enc[i]
        j = i + code
        if code == 0 or j > n:
            raise ProtocolError("bad_cobs", "not a valid COBS frame")
        block = enc[i + 1 : j]
        if 0 in block:
            raise ProtocolError("bad_cobs", "a zero byte inside a COBS frame")
        out += block
        if code != 0xFF and j < n:
            out.append(0)
        i = j
    return bytes(out)


class ProtocolError(ValueError):
    """A frame that is not a valid message; ``kind`` is the Decoder's counter it adds to."""

    def __init__(self, kind: str, text: str) -> None:
        super().__init__(f"[{kind}] {text}")
        self.kind = kind


def encode_frame(msg_type: int, body: bytes) -> bytes:
    """The wire frame of one message: COBS of type, body and CRC, then the 0x00 delimiter."""
    payload = bytes((msg_type,)) + body
    payload += crc16(payload).to_bytes(2, "little")
    return cobs_encode(payload) + b"\0"
