"""The board protocol's codec: CRC, COBS, every message's layout, the stream decoder.

The codec's cost per state frame is a measurement, not a test:
``.venv/bin/python -m timeit -s "from devices.serial import protocol as p;
s = p.State(1, 2, 3, 4, 1.5, 2.5, 5, 6, 7, 0); f = s.encode(); d = p.Decoder()" "d.feed(f)"``
"""

from __future__ import annotations

import itertools
import re
import struct
from pathlib import Path

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from devices.serial import protocol as p
from devices.serial.framing import cobs_decode_reference, cobs_encode_reference

DOC = Path(__file__).resolve().parents[3] / "docs" / "device-protocol.md"


def _crc_bitwise(data: bytes) -> int:
    # CRC-16/CCITT-FALSE from its definition, bit by bit: an implementation independent of
    # binascii's table.
    crc = 0xFFFF
    for byte in data:
        crc ^= byte << 8
        for _ in range(8):
            crc = ((crc << 1) ^ 0x1021) if crc & 0x8000 else crc << 1
            crc &= 0xFFFF
    return crc


def test_crc_check_value() -> None:
    assert p.crc16(b"123456789") == 0x29B1
    assert _crc_bitwise(b"123456789") == 0x29B1


@given(st.binary(max_size=80))
def test_crc_matches_its_definition(data: bytes) -> None:
    assert p.crc16(data) == _crc_bitwise(data)


# Worked examples of COBS (Cheshire & Baker 1999; the same on Wikipedia's COBS page).
COBS_VECTORS = [
    ("00", "0101"),
    ("0000", "010101"),
    ("001100", "01021101"),
    ("11220033", "0311220233"),
    ("11223344", "0511223344"),
    ("11000000", "0211010101"),
    (bytes(range(1, 255)).hex(), "ff" + bytes(range(1, 255)).hex()),
    (bytes(range(0, 255)).hex(), "01ff" + bytes(range(1, 255)).hex()),
]


@pytest.mark.parametrize(("raw", "enc"), COBS_VECTORS)
def test_cobs_known_vectors(raw: str, enc: str) -> None:
    assert p.cobs_encode(bytes.fromhex(raw)).hex() == enc
    assert cobs_encode_reference(bytes.fromhex(raw)).hex() == enc
    assert p.cobs_decode(bytes.fromhex(enc)).hex() == raw
    assert cobs_decode_reference(bytes.fromhex(enc)).hex() == raw


@given(st.binary(max_size=600))
def test_cobs_round_trip_and_no_zero(data: bytes) -> None:
    enc = p.cobs_encode(data)
    assert 0 not in enc
    assert enc == cobs_encode_reference(data)
    assert p.cobs_decode(enc) == data == cobs_decode_reference(enc)


@pytest.mark.parametrize("bad", ["", "00", "0501", "02110001", "0311"])
def test_cobs_rejects_invalid(bad: str) -> None:
    enc = bytes.fromhex(bad)
    if enc:  # an empty frame decodes to nothing: the decoder treats it as idle line
        with pytest.raises(p.ProtocolError, match="bad_cobs"):
            p.cobs_decode(enc)
        with pytest.raises(p.ProtocolError, match="bad_cobs"):
            cobs_decode_reference(enc)


# -- messages -----------------------------------------------------------------------------------
u8 = st.integers(0, 0xFF)
u16 = st.integers(0, 0xFFFF)
u32 = st.integers(0, 0xFFFFFFFF)
i32 = st.integers(-(2**31), 2**31 - 1)
f32 = st.floats(width=32, allow_nan=False)
ascii16 = st.text(st.characters(min_codepoint=1, max_codepoint=127), max_size=16)

MESSAGES = st.one_of(
    st.builds(p.Hello, u8),
    st.builds(p.ForceCommand, u32, f32),
    st.builds(p.Enable, u8),
    st.builds(p.Disable),
    st.builds(p.Configure, f32, f32, u32, u8),
    st.builds(p.Home, i32),
    st.builds(p.Tare),
    st.builds(p.ClearFaults),
    st.builds(p.Info, u8, u8, u16, ascii16, u32, u32, *[f32] * 7, u16),
    st.builds(p.State, u32, u32, i32, i32, f32, f32, u32, u16, u16, u16),
    st.builds(p.Ack, u8, u8, u16),
)


@given(MESSAGES)
def test_every_message_round_trips(msg: p.Message) -> None:
    frame = msg.encode()
    assert frame.endswith(b"\0") and 0 not in frame[:-1]
    assert len(frame) <= p.MAX_FRAME
    assert p.decode_frame(frame) == msg
    assert p.Decoder().feed(frame) == [msg]


def test_state_layout_is_little_endian_and_fixed() -> None:
    # The byte table of docs/device-protocol.md, written out by hand for one state.
    s = p.State(0x01020304, 1000, -2, 7, 1.5, -2.0, 9, 65535, 0x0401, 0x0010)
    body = bytes.fromhex("04030201e8030000feffffff07000000") + struct.pack("<ff", 1.5, -2.0)
    body += bytes.fromhex("09000000ffff01041000")
    payload = bytes([0x82]) + body
    crc = _crc_bitwise(payload)
    assert p.cobs_decode(s.encode()[:-1]) == payload + bytes([crc & 0xFF, crc >> 8])


def test_doc_message_table_matches_the_codec() -> None:
    # docs/device-protocol.md's summary table: | 0xNN | Name | direction | body bytes | ...
    rows = re.findall(r"^\| `0x([0-9A-F]{2})` \| (\w+) \| [^|]+ \| (\d+) \|", DOC.read_text(), re.M)
    table = {int(code, 16): (name, int(size)) for code, name, size in rows}
    codec = {code: (cls.__name__, size) for code, (cls, size) in p.MESSAGE_TYPES.items()}
    assert table == codec


def test_doc_frame_examples_are_what_the_codec_sends() -> None:
    rows = re.findall(
        r"^\| `(\w+\([^`]*\))` \| `([0-9a-f ]+)` \| `([0-9a-f ]+)` \|", DOC.read_text(), re.M
    )
    assert len(rows) == 3
    for expr, payload, frame in rows:
        msg = eval(expr, vars(p))  # e.g. "Hello(protocol_version=1)", from the doc's table
        assert msg.encode() == bytes.fromhex(frame)
        assert p.cobs_decode(bytes.fromhex(frame)[:-1]) == bytes.fromhex(payload)


def test_decoder_counts_each_kind_of_bad_frame() -> None:
    good = p.Ack(1, 0, 0).encode()
    bad_crc = bytearray(p.cobs_decode(good[:-1]))
    bad_crc[-1] ^= 0x40
    payload = bytes([0x55, 1, 2])
    unknown = payload + p.crc16(payload).to_bytes(2, "little")
    payload = bytes([p.T_FORCE, 1, 2, 3])  # a ForceCommand with a 3-byte body
    short = payload + p.crc16(payload).to_bytes(2, "little")
    stream = (
        good
        + p.cobs_encode(bytes(bad_crc))
        + b"\0"
        + p.cobs_encode(unknown)
        + b"\0"
        + p.cobs_encode(short)
        + b"\0"
        + bytes.fromhex("0511")  # COBS says 4 bytes follow, only one does
        + b"\0\0\0"  # idle delimiters are not frames
        + bytes(range(1, 200))  # garbage longer than any frame, then a delimiter
        + b"\0"
        + good
    )
    d = p.Decoder()
    assert d.feed(stream) == [p.Ack(1, 0, 0)] * 2
    s = d.stats
    assert (s.frames, s.bad_crc, s.unknown_type, s.bad_length, s.bad_cobs) == (2, 1, 1, 2, 1)
    assert s.corrupt == 5


def test_decoder_counts_sequence_gaps_and_restarts_them_on_info() -> None:
    def st_(seq: int) -> bytes:
        return p.State(seq, (seq * 1000) & 0xFFFFFFFF, 0, 0, 0.0, 0.0, 0, 0, 0, 0).encode()

    info = p.Info(1, 0, 0, "x", 1, 1, 0.6, 1.0, 60.0, 2000.0, 200.0, 0.01, 150.0, 1000).encode()
    d = p.Decoder()
    d.feed(b"".join(st_(s) for s in (1, 2, 5, 4, 6)))
    assert (d.stats.state_gaps, d.stats.state_out_of_order) == (2, 1)
    wrap = p.Decoder()
    wrap.feed(b"".join(st_(s) for s in (0xFFFFFFFE, 0xFFFFFFFF, 0, 3)))  # 32-bit wrap, then 2 lost
    assert (wrap.stats.state_gaps, wrap.stats.state_out_of_order) == (2, 0)
    d2 = p.Decoder()
    d2.feed(st_(10) + info + st_(3) + st_(4))  # a new handshake: numbering starts afresh
    assert (d2.stats.state_gaps, d2.stats.state_out_of_order) == (0, 0)


def _stream(msgs: list[p.Message]) -> tuple[bytes, list[int]]:
    frames = [m.encode() for m in msgs]
    ends = []
    n = 0
    for f in frames:
        n += len(f)
        ends.append(n)
    return b"".join(frames), ends


def _check_single_byte_error(msgs: list[p.Message], data: bytes, ends: list[int], pos: int) -> None:
    out = p.Decoder().feed(data)
    hit = next(i for i, e in enumerate(ends) if pos < e)
    # What comes out is what was sent, in order, less the frame hit and, when the byte hit was
    # its delimiter, the next one (the two merged): never a message that was not sent.
    lost = {hit, hit + 1} if pos == ends[hit] - 1 else {hit}
    expected = [m for i, m in enumerate(msgs) if i not in lost]
    assert out == expected


@settings(max_examples=150)
@given(st.lists(MESSAGES, min_size=1, max_size=6), st.data())
def test_any_single_byte_error_is_caught_or_resynchronised(
    msgs: list[p.Message], data: st.DataObject
) -> None:
    stream, ends = _stream(msgs)
    pos = data.draw(st.integers(0, len(stream) - 1))
    value = data.draw(st.integers(0, 255).filter(lambda v: v != stream[pos]))
    bad = bytearray(stream)
    bad[pos] = value
    _check_single_byte_error(msgs, bytes(bad), ends, pos)


def test_every_single_byte_error_of_a_state_frame_is_caught() -> None:
    # Exhaustive for the 1 kHz frame (and its neighbours): every position, every wrong value.
    before = p.Ack(2, 0, 0)
    state = p.State(77, 123000, -31000, 250, 1.5, 4.25, 76, 321, 0x43, 0)
    after = p.State(78, 124000, -30999, 251, 1.5, 4.5, 77, 300, 0x43, 0)
    msgs: list[p.Message] = [before, state, after]
    stream, ends = _stream(msgs)
    for pos in range(ends[0], ends[1]):
        for value in range(256):
            if value != stream[pos]:
                bad = bytearray(stream)
                bad[pos] = value
                _check_single_byte_error(msgs, bytes(bad), ends, pos)


@given(
    st.lists(MESSAGES, max_size=8),
    # Garbage between frames, of no valid frame itself.
    st.binary(max_size=40).filter(lambda g: not p.Decoder().feed(g + b"\0")),
    st.lists(st.integers(0, 2000), max_size=12),
)
def test_chunking_never_changes_the_result(
    msgs: list[p.Message], garbage: bytes, cuts: list[int]
) -> None:
    stream = garbage + b"\0" + b"".join(m.encode() for m in msgs) + garbage + b"\0"
    whole = p.Decoder()
    expected = whole.feed(stream)
    chunked = p.Decoder()
    out: list[p.Message] = []
    points = sorted({c % (len(stream) + 1) for c in cuts} | {0, len(stream)})
    for a, b in itertools.pairwise(points):
        out += chunked.feed(stream[a:b])
    assert out == expected
    assert chunked.stats == whole.stats
    assert msgs == expected[len(expected) - len(msgs) :]


def test_texts_for_a_person() -> None:
    assert p.fault_text(0) == "none"
    assert p.fault_text(p.F_OVER_FORCE | p.F_END_STOP) == "over-force, end stop"
    assert "a fault is latched (encoder jump)" in p.Ack(p.T_ENABLE, p.ACK_FAULT, 4).text()
    info = p.Info(1, 0, 0, "HN", 1, (1 << 16) | (2 << 8) | 3, 0, 0, 0, 0, 0, 0, 0, 0)
    assert info.firmware_text() == "1.2.3"
    with pytest.raises(ValueError, match="at most 16"):
        info._replace(device_id="x" * 17).encode()
