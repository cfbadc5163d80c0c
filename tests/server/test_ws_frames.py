"""The terminal socket's RFC 6455 framing (server.ws_frames), against frames built by hand and by
the websockets library's own client framing."""

from __future__ import annotations

import os

import pytest
from hypothesis import given
from hypothesis import strategies as st
from websockets.frames import Frame, Opcode

from server import ws_frames as wf


def client(opcode: int, payload: bytes, fin: bool = True, key: bytes | None = None) -> bytes:
    """A masked client frame, by hand (RFC 6455 §5.2)."""
    key = os.urandom(4) if key is None else key
    n = len(payload)
    b0 = (0x80 if fin else 0) | opcode
    if n < 126:
        head = bytes((b0, 0x80 | n))
    elif n < 65536:
        head = bytes((b0, 0x80 | 126)) + n.to_bytes(2, "big")
    else:
        head = bytes((b0, 0x80 | 127)) + n.to_bytes(8, "big")
    masked = bytes(b ^ key[i % 4] for i, b in enumerate(payload))
    return head + key + masked


def websockets_client_frame(opcode: Opcode, payload: bytes, fin: bool = True) -> bytes:
    """The same, serialised by the websockets library (what the device agents send)."""
    return Frame(opcode, payload, fin=fin).serialize(mask=True, extensions=[])


@given(st.binary(max_size=70_000), st.binary(min_size=4, max_size=4))
def test_unmask_is_xor_with_the_repeated_key(payload: bytes, key: bytes) -> None:
    assert wf.unmask(key, payload) == bytes(b ^ key[i % 4] for i, b in enumerate(payload))


@given(st.lists(st.binary(max_size=300), min_size=1, max_size=8), st.integers(1, 64))
def test_text_messages_arrive_whole_however_the_bytes_are_cut(
    messages: list[bytes], chunk: int
) -> None:
    stream = b"".join(websockets_client_frame(Opcode.TEXT, m) for m in messages)
    parser = wf.FrameParser(max_size=65536)
    out: list[wf.Event] = []
    for i in range(0, len(stream), chunk):
        out += parser.feed(stream[i : i + chunk])
    assert out == [wf.Text(m) for m in messages]


def test_lengths_on_each_side_of_the_header_forms() -> None:
    for n in (0, 125, 126, 127, 65535, 65536, 70_000):
        payload = os.urandom(n)
        assert wf.FrameParser(100_000).feed(client(wf.OP_TEXT, payload)) == [wf.Text(payload)]


def test_fragments_with_a_ping_between_make_one_message() -> None:
    parser = wf.FrameParser(65536)
    stream = (
        client(wf.OP_TEXT, b'{"type":', fin=False)
        + client(wf.OP_PING, b"hi")
        + client(wf.OP_CONT, b'"ping"', fin=False)
        + client(wf.OP_PONG, b"")
        + client(wf.OP_CONT, b"}")
    )
    assert parser.feed(stream) == [wf.Ping(b"hi"), wf.Text(b'{"type":"ping"}')]
    # After it, a new message starts cleanly.
    assert parser.feed(client(wf.OP_BINARY, b"\x00")) == [wf.Binary(b"\x00")]


def test_close_frames_carry_their_code() -> None:
    parser = wf.FrameParser(65536)
    assert parser.feed(client(wf.OP_CLOSE, (1000).to_bytes(2, "big") + b"bye")) == [
        wf.Close(1000, b"bye")
    ]
    assert wf.FrameParser(10).feed(client(wf.OP_CLOSE, b"")) == [wf.Close(wf.NO_STATUS, b"")]


@pytest.mark.parametrize(
    ("stream", "code"),
    [
        (client(wf.OP_TEXT, b"x")[:1] + bytes((1,)) + b"x", 1002),  # unmasked
        (bytes((0x80 | 0x40 | wf.OP_TEXT,)) + client(wf.OP_TEXT, b"x")[1:], 1002),  # RSV1
        (client(0x3, b"x"), 1002),  # reserved data opcode
        (client(0xB, b"x"), 1002),  # reserved control opcode
        (client(wf.OP_PING, b"x", fin=False), 1002),  # fragmented control frame
        (client(wf.OP_PING, b"x" * 126), 1002),  # control frame > 125 bytes
        (client(wf.OP_CONT, b"x"), 1002),  # nothing to continue
        (client(wf.OP_TEXT, b"a", fin=False) + client(wf.OP_TEXT, b"b"), 1002),
        (client(wf.OP_CLOSE, b"\x03"), 1002),  # a one-byte close code
        (client(wf.OP_TEXT, b"x" * 101), 1009),
        (client(wf.OP_TEXT, b"x" * 60, fin=False) + client(wf.OP_CONT, b"x" * 41), 1009),
    ],
    # Named, not by their bytes: the masks are random, and pytest-xdist's workers must collect
    # the same test ids.
    ids=[
        "unmasked",
        "rsv1",
        "reserved-data-opcode",
        "reserved-control-opcode",
        "fragmented-control",
        "long-control",
        "orphan-continuation",
        "unfinished-message",
        "one-byte-close-code",
        "too-long",
        "too-long-in-fragments",
    ],
)
def test_what_the_rfc_forbids_is_a_violation_and_the_end(stream: bytes, code: int) -> None:
    parser = wf.FrameParser(max_size=100)
    good = client(wf.OP_TEXT, b"ok")
    out = parser.feed(good + stream)
    assert out[0] == wf.Text(b"ok")
    assert isinstance(out[-1], wf.Violation) and out[-1].code == code and out[-1].reason
    assert parser.feed(good) == []  # nothing is read after a violation


def test_a_too_long_header_is_refused_before_its_payload_arrives() -> None:
    # 1009 as soon as the length is known: a 2^40-byte claim is not buffered.
    head = bytes((0x81, 0x80 | 127)) + (2**40).to_bytes(8, "big")
    [v] = wf.FrameParser(65536).feed(head)
    assert isinstance(v, wf.Violation) and v.code == 1009


def test_server_frames_parse_back_with_the_websockets_library() -> None:
    from websockets.streams import StreamReader

    for payload in (b"", b"x" * 125, b"y" * 300, b"z" * 70_000):
        reader = StreamReader()
        reader.feed_data(wf.server_frame(wf.OP_TEXT, payload))
        reader.feed_eof()
        gen = Frame.parse(reader.read_exact, mask=False)
        try:
            next(gen)
        except StopIteration as done:
            frame = done.value
        assert frame.opcode is Opcode.TEXT and frame.data == payload and frame.fin
    close = wf.close_frame(1008, "flood")
    assert close == bytes((0x88, 7)) + (1008).to_bytes(2, "big") + b"flood"
    assert wf.close_frame(wf.NO_STATUS) == bytes((0x88, 0))
