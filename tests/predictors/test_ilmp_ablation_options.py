"""The ILMP's ablation switches (``ILMPOptions``): guard off, damper velocity lag.

The defaults must be the shipped predictor; guard off must use the network's rollout as it is
(no human limits, no soft clip, never a fallback, never NaN); the lag must move the point at
which the damper's velocity is read. Expected values are hand computations from a network that
predicts a known constant velocity.
"""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest

from devices.headless import TrialConfig, build_rig
from game.state import TerminalState
from predictors import Channel
from predictors.features import user_spec
from predictors.ilmp import ILMPOptions, ILMPredictor
from predictors.mlp import NumpyMLP
from predictors.model_file import ChannelModel
from predictors.registry import load_bundle, make_predictor

T_NET = 0.01


def constant_model(v: float) -> ChannelModel:
    """A network that predicts the velocity ``v`` at every knot (not a residual)."""
    spec = user_spec()
    spec = replace(
        spec,
        residual=False,
        x_mean=(0.0,) * spec.n_inputs,
        x_std=(1.0,) * spec.n_inputs,
        y_mean=(0.0,) * spec.horizon,
        y_std=(1.0,) * spec.horizon,
    )
    mlp = NumpyMLP([np.zeros((spec.horizon, spec.n_inputs))], [np.full(spec.horizon, v)])
    return ChannelModel(spec, mlp)


class FlatTarget:
    def window(self, t0: float, spec: object) -> np.ndarray:
        return np.zeros(spec.n_targets)  # type: ignore[attr-defined]


def feed(pred: ILMPredictor, n: int, v: float) -> None:
    """n packets of a hand at constant velocity v from x = 0, each received 30 ms late."""
    for k in range(n):
        pred.observe(
            TerminalState(1, k, k * T_NET, v * k * T_NET, v, 0.0, 0.0, 0.0), k * 0.01 + 0.03
        )


def test_defaults_are_the_shipped_predictor() -> None:
    opts = ILMPOptions()
    assert opts.guard is True
    assert opts.velocity_lag_s == 0.0025  # the terminal's velocity-estimate lag, 2.5 ms
    shipped = make_predictor("ilmp", Channel.PROXY, target=FlatTarget(), model=load_bundle())
    assert isinstance(shipped, ILMPredictor)
    assert shipped.options == ILMPOptions()


def test_options_are_an_argument_and_a_model_file_cannot_switch_the_guard_off() -> None:
    bundle = load_bundle()
    pred = make_predictor(
        "ilmp",
        Channel.BOX,
        target=FlatTarget(),
        model=bundle,
        ilmp_options=ILMPOptions(guard=False, velocity_lag_s=0.0),
    )
    assert isinstance(pred, ILMPredictor)
    assert pred.options == ILMPOptions(guard=False, velocity_lag_s=0.0)
    # A model file whose guard dict says "off" still gets the guard: only the argument can.
    doctored = replace(bundle, guard={**bundle.guard, "enabled": 0.0, "velocity_lag_s": 0.0})
    pred = make_predictor("ilmp", Channel.BOX, target=FlatTarget(), model=doctored)
    assert isinstance(pred, ILMPredictor) and pred.options == ILMPOptions()


def test_negative_or_nan_lag_is_refused() -> None:
    with pytest.raises(ValueError):
        ILMPOptions(velocity_lag_s=-0.001)
    with pytest.raises(ValueError):
        ILMPOptions(velocity_lag_s=math.nan)
    for gap in (0.0, -0.01, math.inf, 2.0):  # a bridge of nothing, or across a stale partner
        with pytest.raises(ValueError):
            ILMPOptions(bridge_gap_s=gap)


def test_guard_off_uses_the_rollout_as_the_network_gives_it() -> None:
    # The hand moves at 0.1 m/s; the network says 3 m/s — twice the guard's v_max (1.5 m/s)
    # and a jump of 2.9 m/s in 10 ms (the guard allows a_max·T_net = 0.3 m/s).
    v_hat, v_hand = 3.0, 0.1
    off = ILMPredictor(
        Channel.PROXY, constant_model(v_hat), FlatTarget(), velocity_lag_s=0.0, guard_enabled=False
    )
    on = ILMPredictor(Channel.PROXY, constant_model(v_hat), FlatTarget())
    feed(off, 10, v_hand)
    feed(on, 10, v_hand)
    t0 = 9 * T_NET
    x0 = v_hand * t0
    for ms in (3, 12, 30, 47):
        age = ms * 0.001
        x, v = off.predict(t0 + age)  # type: ignore[misc]
        # Hand computation: x̂ = x0 + v̂·age (v̂ held over every interval), v = v̂ past the
        # first half interval (the linear ramp from v0 ends at 5 ms).
        assert x == pytest.approx(x0 + v_hat * age, abs=1e-12)
        if ms >= 5:
            assert v == pytest.approx(v_hat, abs=1e-12)
        # With the guard the state stays within r(age) = 0.5 mm + ½·1 m/s²·age² of CVMP.
        x_on, _ = on.predict(t0 + age)  # type: ignore[misc]
        assert abs(x_on - (x0 + v_hand * age)) <= 0.0005 + 0.5 * age * age + 1e-12
    assert off.fallbacks == 0
    assert on.fallbacks == 1


def test_guard_off_never_falls_back_and_stays_finite_over_many_packets() -> None:
    off = ILMPredictor(Channel.PROXY, constant_model(50.0), FlatTarget(), guard_enabled=False)
    feed(off, 80, 0.1)
    t_last = 79 * T_NET
    for ms in range(0, 120, 7):
        x, v = off.predict(t_last + ms * 0.001)  # type: ignore[misc]
        assert math.isfinite(x) and math.isfinite(v)
    assert off.fallbacks == 0
    assert off.predictions == 80 - 9  # a prediction from the 10th packet on
    # The saturation counter still says what the guard would have clipped: every packet.
    assert off.saturated == off.predictions


def test_the_damper_lag_moves_where_the_velocity_is_read() -> None:
    # Between age 0 and 5 ms the velocity ramps linearly from v0 (the last received) to v̂:
    # v(a) = v0 + (v̂ − v0)·a / 5 ms. Read at a − lag.
    v_hat, v0 = 0.5, 0.1
    lag0 = ILMPredictor(
        Channel.PROXY, constant_model(v_hat), FlatTarget(), velocity_lag_s=0.0, guard_enabled=False
    )
    lagged = ILMPredictor(Channel.PROXY, constant_model(v_hat), FlatTarget(), guard_enabled=False)
    feed(lag0, 10, v0)
    feed(lagged, 10, v0)
    t0 = 9 * T_NET
    _, v_a = lag0.predict(t0 + 0.003)  # type: ignore[misc]
    _, v_b = lagged.predict(t0 + 0.003)  # type: ignore[misc]
    assert v_a == pytest.approx(0.1 + 0.4 * 3 / 5, abs=1e-12)  # 0.34 m/s
    assert v_b == pytest.approx(0.1 + 0.4 * 0.5 / 5, abs=1e-12)  # 0.14 m/s, read at 0.5 ms
    # The position does not depend on the lag.
    assert lag0.predict(t0 + 0.003)[0] == lagged.predict(t0 + 0.003)[0]  # type: ignore[index]


def test_trial_config_passes_the_options_to_every_ilmp() -> None:
    opts = ILMPOptions(guard=False, velocity_lag_s=0.001, bridge_gap_s=0.15)
    config = TrialConfig(predictor="ilmp", users=3, seconds=2.0, ilmp_options=opts)
    rig = build_rig(config)
    preds = [p for t in rig.terminals for p in (*t.proxy_predictors, *t.box_predictors)]
    assert len(preds) == 3 * 2 * 2
    assert all(isinstance(p, ILMPredictor) and p.options == opts for p in preds)
    assert config.describe()["ilmp_options"] == {
        "guard": False,
        "velocity_lag_s": 0.001,
        "bridge_gap_s": 0.15,
    }
    plain = build_rig(TrialConfig(predictor="ilmp", users=2, seconds=2.0))
    assert all(
        isinstance(p, ILMPredictor) and p.options == ILMPOptions()
        for t in plain.terminals
        for p in t.proxy_predictors
    )
    assert "ilmp_options" not in TrialConfig(predictor="ilmp").describe()
