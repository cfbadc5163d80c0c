"""The wire protocol: every message round-trips; every kind of bad input raises one error family."""

from __future__ import annotations

import contextlib
import dataclasses
import json
import math
import typing

import orjson
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from game import protocol as p
from game.clock_sync import ClockSync
from game.state import TerminalState

EXAMPLES: list[p.Message] = [
    p.Hello(1, "tok", "agent/1", "sim"),
    p.Welcome(1, "room", "terminal", 2, 3, 1000.5),
    p.State(7, 1001.25, 0.01, -0.2, 0.011, -0.19, 3.5, 16),
    p.Partner(1, 7, 1001.25, 0.01, -0.2, 0.011, -0.19, 3.5, 16, 1001.26),
    p.Ping(3, 12.0),
    p.Pong(3, 12.0, 1000.0, 1000.0001),
    p.Report(0.1, 0.9, 4.2, 3, 30.5, 0.4, 0, True),
    p.Stopped(1002.0),
    p.Hardware("haptinet-linear-v1", "42", "1.2.0", "2026-12-15"),
    p.Start(2, 1003.0, 20.0, "haptic", 3, 1, 10.0, "ilmp", "multisine", 5, -0.01),
    p.End(2, "complete"),
    p.Stop("STOP pressed"),
    p.Event("catch", 2, 50.0, 1, 2, -1),
    p.Error("auth", "unknown or expired token"),
    p.Error("redirect", "this room is hosted by node a", "ws://127.0.0.1:8081/ws/terminal"),
]


def test_an_empty_optional_url_is_left_out_of_the_frame() -> None:
    assert b"url" not in p.encode(p.Error("auth", "no"))


@pytest.mark.parametrize("msg", EXAMPLES, ids=lambda m: m.TYPE)
def test_every_message_round_trips(msg: p.Message) -> None:
    data = p.encode(msg)
    assert orjson.loads(data)["type"] == msg.TYPE
    assert p.decode(data, max_bytes=10_000) == msg


def test_every_message_type_has_an_example() -> None:
    assert {type(m) for m in EXAMPLES} == set(p.MESSAGE_TYPES)


def test_state_fast_path_is_byte_identical() -> None:
    s = TerminalState(0, 9, 1000.01, 0.1, 0.2, 0.3, 0.4, 5.0, 3)
    assert p.encode_state(s) == p.encode(p.State.from_terminal_state(s))
    assert p.State.from_terminal_state(s) == p.State(9, 1000.01, 0.1, 0.2, 0.3, 0.4, 5.0, 3)


@pytest.mark.parametrize(
    ("frame", "code"),
    [
        (b"{not json", "malformed"),
        (b"[1, 2]", "malformed"),
        (b'{"id": 1}', "malformed"),
        (b'{"type": "teleport"}', "unknown_type"),
        (b'{"type": "ping", "id": 1}', "bad_field"),  # missing t0
        (b'{"type": "ping", "id": 1, "t0": 1.0, "x": 2}', "bad_field"),  # extra
        (b'{"type": "ping", "id": "1", "t0": 1.0}', "bad_field"),  # wrong type
        (b'{"type": "ping", "id": 1.0, "t0": 1.0}', "bad_field"),  # float for an int
        (b'{"type": "ping", "id": true, "t0": 1.0}', "bad_field"),  # bool is not a number
        (b'{"type": "ping", "id": 1, "t0": NaN}', "malformed"),  # JSON has no NaN
        (b'{"type": "ping", "id": 1, "t0": Infinity}', "malformed"),
        (b'{"type": "ping", "id": 1, "t0": 1e400}', "malformed"),  # overflows to inf
        (b'{"type": "ping", "id": 1, "t0": 1e300}', "bad_field"),  # finite but absurd
        (b'{"type": "ping", "id": 99999999999999999999, "t0": 1.0}', "bad_field"),
        (b'{"type": "ping", "id": 1, "t0": null}', "bad_field"),
        (
            b'{"type": "report", "loop_p50_ms": 0, "loop_p99_ms": 0, "loop_max_ms": 0, '
            b'"late_ticks": 0, "link_delay_ms": 0, "rtt_ms": 0, "flags": 0, "enabled": 1}',
            "bad_field",
        ),
        (b'{"type": "hello", "protocol": 1, "token": "' + b"a" * 600 + b'"}', "bad_field"),
        (b'{"type": "ping", "id": 1, "t0": 1.0, "pad": "' + b"x" * 5000 + b'"}', "too_big"),
    ],
)
def test_bad_frames_raise_protocol_error_with_a_code(frame: bytes, code: str) -> None:
    with pytest.raises(p.ProtocolError) as info:
        p.decode(frame)
    assert info.value.code == code
    assert info.value.reason  # a sentence for a person


def test_an_integer_is_accepted_where_a_float_is_meant() -> None:
    msg = p.decode(b'{"type": "ping", "id": 1, "t0": 5}')
    assert isinstance(msg, p.Ping) and type(msg.t0) is float and msg.t0 == 5.0


def test_encode_refuses_non_finite_numbers() -> None:
    with pytest.raises(ValueError, match="non-finite"):
        p.encode(p.Stopped(math.nan))


finite = st.floats(allow_nan=False, allow_infinity=False, min_value=-1e6, max_value=1e6)


@given(st.integers(0, 2**40), finite, finite, finite, finite, finite, finite, st.integers(0, 63))
def test_state_round_trips_exactly(
    seq: int, t: float, x: float, v: float, bx: float, bv: float, f: float, flags: int
) -> None:
    s = p.State(seq, t, x, v, bx, bv, f, flags)
    assert p.decode(p.encode(s)) == s


@given(st.binary(max_size=300))
def test_random_bytes_never_raise_anything_but_protocol_error(data: bytes) -> None:
    with contextlib.suppress(p.ProtocolError):
        p.decode(data)


def test_required_fields_match_the_dataclasses() -> None:
    hello = {f.name for f in dataclasses.fields(p.Hello) if f.default is dataclasses.MISSING}
    assert hello == {"protocol", "token"}
    assert p.decode(b'{"type":"hello","protocol":1,"token":"t"}') == p.Hello(1, "t")


def test_clock_sync_trusts_the_fastest_round_trip() -> None:
    sync = ClockSync(window=8)
    true_offset = 995.0
    # (client send, one-way out, server hold, one-way back): the 2nd sample is the fast one.
    for t0, out, hold, back in [
        (0.0, 0.004, 0.0001, 0.001),
        (1.0, 0.0002, 0.0001, 0.0002),
        (2.0, 0.001, 0.0001, 0.009),
    ]:
        t1 = t0 + out + true_offset
        t2 = t1 + hold
        t3 = t2 - true_offset + back
        sync.add(t0, t1, t2, t3)
    assert sync.rtt_s == pytest.approx(0.0004)
    assert abs(sync.offset_s - true_offset) <= sync.rtt_s / 2
    sync.add(3.0, 2.0, 2.0, 2.5)  # negative round trip: ignored
    assert sync.rtt_s == pytest.approx(0.0004)


# Structure-aware fuzzing of the decoder (random bytes rarely parse as an object with a known
# type): every message type with its own field names, each field any JSON value — right type,
# wrong type, out of range, huge, missing, or an extra field. A frame is either refused with a
# ProtocolError or decoded into a message that encodes back to the same message.
_json_leaf = st.one_of(
    st.none(),
    st.booleans(),
    st.integers(-(2**64), 2**64),
    st.floats(allow_nan=False, allow_infinity=False),
    st.text(max_size=600),
)
_json_value = st.recursive(
    _json_leaf,
    lambda inner: (
        st.lists(inner, max_size=4) | st.dictionaries(st.text(max_size=8), inner, max_size=4)
    ),
    max_leaves=8,
)


@st.composite
def _frames(draw: st.DrawFn) -> bytes:
    kind = draw(st.sampled_from(p.MESSAGE_TYPES))
    names = [f.name for f in dataclasses.fields(kind)]
    obj: dict[str, object] = {"type": kind.TYPE}
    for name in names:
        if draw(st.integers(0, 9)):  # now and then a field is missing
            obj[name] = draw(_json_value)
    if draw(st.integers(0, 9)) == 0:
        obj[draw(st.text(max_size=10))] = draw(_json_value)
    return json.dumps(obj).encode()  # the stdlib: integers beyond 64 bits too


@settings(max_examples=600, deadline=None)
@given(_frames())
def test_fuzzed_messages_are_refused_with_a_code_or_round_trip(frame: bytes) -> None:
    try:
        msg = p.decode(frame)
    except p.ProtocolError as exc:
        assert exc.code in typing.get_args(p.ErrorCode)
        return
    assert p.decode(p.encode(msg)) == msg
