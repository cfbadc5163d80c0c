"""NMP and CVMP share one interface and do what the paper says of them."""

from __future__ import annotations

import pytest

from game.state import TerminalState
from predictors import PREDICTORS, Channel, MotionPredictor
from predictors import make_predictor as _make
from predictors.features import box_spec, user_spec
from predictors.model_file import ModelBundle
from tests.predictors.test_ilmp import FlatTarget, normalised, random_model

BUNDLE = ModelBundle(random_model(normalised(user_spec())), random_model(normalised(box_spec())))


def make_predictor(name: str, channel: Channel) -> MotionPredictor:
    """Every predictor, given what the ILMP needs (a target and a model) — the others ignore it."""
    return _make(name, channel, target=FlatTarget(), model=BUNDLE)


def packet(t: float, x: float, v: float, bx: float = 0.0, bv: float = 0.0) -> TerminalState:
    return TerminalState(1, 1, t, x, v, bx, bv, 0.0)


@pytest.mark.parametrize("name", sorted(PREDICTORS))
@pytest.mark.parametrize("channel", list(Channel))
def test_every_predictor_honours_the_interface(name, channel):
    p = make_predictor(name, channel)
    assert isinstance(p, MotionPredictor)
    assert p.name == name and p.channel is channel
    assert p.predict(1.0) is None  # nothing received yet
    p.observe(packet(1.0, 0.1, 0.2, -0.1, -0.2), 1.03)
    state = p.predict(1.03)
    assert state is not None
    x, _v = state
    assert isinstance(x, float)
    # Proxy and box channels read different fields of the same packet.
    assert (x > 0) == (channel is Channel.PROXY)
    p.reset()
    assert p.predict(1.05) is None


def test_nmp_returns_the_latest_state_as_it_is():
    p = make_predictor("nmp", Channel.PROXY)
    p.observe(packet(0.0, 0.10, 0.5), 0.05)
    assert p.predict(0.09) == (0.10, 0.5)


def test_cvmp_extrapolates_with_the_latest_velocity_over_the_packet_age():
    p = make_predictor("cvmp", Channel.PROXY)
    p.observe(packet(2.0, 0.10, 0.5), 2.03)
    x, v = p.predict(2.05)  # type: ignore[misc]
    assert x == pytest.approx(0.10 + 0.5 * 0.05)
    assert v == 0.5


def test_an_older_packet_arriving_late_does_not_move_the_copy_back():
    for name in PREDICTORS:
        p = make_predictor(name, Channel.PROXY)
        p.observe(packet(1.00, 0.2, 0.0), 1.03)
        p.observe(packet(0.99, 0.1, 0.0), 1.04)
        state = p.predict(1.04)
        assert state is not None and state[0] == pytest.approx(0.2)


def test_unknown_predictor_is_refused_with_the_choices():
    with pytest.raises(ValueError, match="cvmp"):
        make_predictor("kalman", Channel.PROXY)


def test_a_silent_partner_is_held_not_extrapolated_forever():
    for name in PREDICTORS:
        p = make_predictor(name, Channel.PROXY)
        for k in range(12):  # a full history, so the ILMP runs its network
            p.observe(packet(k * 0.01, 0.01 * k, 1.0), k * 0.01 + 0.03)
        late, later = p.predict(0.11 + 0.3), p.predict(0.11 + 5.0)
        assert late is not None and later is not None
        assert later[0] == pytest.approx(late[0], abs=1e-9), name
        assert abs(later[0]) < 0.5  # not 5 m down a 0.6-m rail
