"""Wire protocol versions 1 and 2 (docs/protocol.md, "Versions"): version 2 only adds fields; a
version-1 link never carries them, either way, and the 100-Hz fast paths agree with the general
encoder and decoder at both versions."""

from __future__ import annotations

import dataclasses

import orjson
import pytest

from game import protocol as p
from game.state import TerminalState

START = p.Start(
    3, 10.0, 20.0, "haptic", 3, 1, 10.0, "ilmp", "multisine", 4, 0.01, "passivity", True
)
STATE = p.State(7, 12.5, 0.1, -0.2, 0.05, 0.01, 1.5, 16, 0.25)


@pytest.mark.parametrize(
    ("offered", "runs"), [(0, None), (-3, None), (1, 1), (2, 2), (3, 2), (1000, 2)]
)
def test_negotiation_takes_the_newest_version_both_speak(offered: int, runs: int | None) -> None:
    assert p.negotiate(offered) == runs


def test_version_1_frames_have_exactly_the_version_1_fields() -> None:
    for msg in (START, STATE, p.Partner(2, 7, 12.5, 0.1, -0.2, 0.05, 0.01, 1.5, 16, 12.6, 0.25)):
        v1 = orjson.loads(p.encode(msg, 1))
        v2 = orjson.loads(p.encode(msg, 2))
        newer = type(msg).SINCE_V2
        assert newer and not newer & v1.keys()
        assert v2.keys() - v1.keys() == newer
        assert {k: v for k, v in v2.items() if k not in newer} == v1
    assert orjson.loads(p.encode(START, 1)) == {
        "type": "start", "trial": 3, "t0": 10.0, "seconds": 20.0, "condition": "haptic",
        "users": 3, "slot": 1, "resistance_n": 10.0, "predictor": "ilmp",
        "trajectory": "multisine", "trajectory_seed": 4, "x0": 0.01,
    }  # fmt: skip


def test_a_version_1_frame_decodes_with_the_defaults_at_either_version() -> None:
    for version in (1, 2):
        start = p.decode(p.encode(START, 1), version=version)
        assert start == dataclasses.replace(START, channel="gain", deadband=False)
        state = p.decode(p.encode(STATE, 1), version=version)
        assert state == dataclasses.replace(STATE, e=0.0)
    assert p.decode(p.encode(START, 2), version=2) == START
    assert p.decode(p.encode(STATE, 2), version=2) == STATE


@pytest.mark.parametrize("msg", [START, STATE])
def test_a_version_2_field_on_a_version_1_link_is_refused(msg: p.Message) -> None:
    with pytest.raises(p.ProtocolError) as err:
        p.decode(p.encode(msg, 2), version=1)
    assert err.value.code == "bad_field" and "need protocol 2" in err.value.reason


@pytest.mark.parametrize("e", [-0.001, -1, "0.5", True, None])
def test_the_energy_is_a_number_never_below_zero(e: object) -> None:
    frame = orjson.loads(p.encode(STATE, 2))
    frame["e"] = e
    with pytest.raises(p.ProtocolError) as err:
        p.decode(orjson.dumps(frame))
    assert err.value.code == "bad_field"


def test_an_integer_energy_is_taken_as_a_number() -> None:
    frame = orjson.loads(p.encode(STATE, 2))
    frame["e"] = 2
    got = p.decode(orjson.dumps(frame))
    assert isinstance(got, p.State) and got.e == 2.0 and type(got.e) is float


@pytest.mark.parametrize("version", [1, 2])
def test_the_fast_paths_write_what_the_general_encoder_writes(version: int) -> None:
    s = TerminalState(1, 7, 12.5, 0.1, -0.2, 0.05, 0.01, 1.5, 16, 0.25)
    want = p.encode(p.State.from_terminal_state(s), version)
    assert p.encode_state(s, version) == want
    got = p.decode(want, version=version)
    assert isinstance(got, p.State)
    assert got.e == (0.25 if version == 2 else 0.0)
    partner = p.Partner(
        1, got.seq, got.t, got.x, got.v, got.bx, got.bv, got.f, got.flags, 13.0, got.e
    )
    assert p.encode_partner(1, got, 13.0, version) == p.encode(partner, version)
