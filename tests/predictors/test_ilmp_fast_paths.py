"""The ILMP's and CVMP's 1 kHz paths against their plain forms: the same bits.

``ILMPredictor.observe`` and ``predict`` were cut for the 1 kHz loop (a 1-D history shift, the
reference position read from the packet, the residual added inside the rollout, the guard's
helpers written out in ``predict``). :class:`PlainILMP` below is the predictor as it read before
(``_position``, ``_velocity`` and ``_radius`` called, the history shifted row by row); both are
fed the same packets and must agree exactly, through lost packets (the history rebuilt from what
arrived: a bisection over every packet here, a walk over a bounded window there), the guard's
fallback and recovery, and ages beyond the extrapolation limit.
"""

from __future__ import annotations

import bisect
import math
import struct
from dataclasses import replace

import numpy as np
import pytest

from game.state import TerminalState
from game.trajectory import make_trajectory
from predictors import Channel
from predictors.base import channel_state
from predictors.cvmp import ConstantVelocityPredictor, extrapolation_age
from predictors.features import user_spec
from predictors.ilmp import (
    MAX_BRIDGED_GAP_S,
    VELOCITY_LAG_S,
    GuardParams,
    ILMPredictor,
    TrajectoryWindow,
)
from predictors.mlp import NumpyMLP
from predictors.model_file import ChannelModel
from predictors.registry import load_bundle


class PlainILMP(ILMPredictor):
    """The predictor's observe/rollout/predict in their plain form (the reference)."""

    def observe(self, packet: TerminalState, t_received_s: float) -> None:
        if packet.t_sent_s <= self._t0:
            return
        gap = packet.t_sent_s - self._t0
        self._t0 = packet.t_sent_s
        self._x0, self._v0 = channel_state(packet, self.channel)
        self._have = True
        spec = self.spec
        hist = self._hist
        received = self.__dict__.setdefault("received", [])
        received.append((packet.t_sent_s, [packet[i] for i in self._packet_fields]))
        if abs(gap - spec.t_net_s) > 0.5 * self.t_loc_s:
            self._plain_rebuild(received)
        else:
            hist[:, :-1] = hist[:, 1:]
            hist[:, -1] = received[-1][1]
            self._count += 1
        if self._count < spec.history:
            self._knots_x = []
            return
        flat = self._flat
        flat[self._targets_at :] = self.target.window(self._t0, spec)
        ref = float(hist[self._own_row, -1])
        ws, bs, outs = self._ws, self._bs, self._outs
        h = outs[0]
        np.dot(ws[0], flat, out=h)
        h += bs[0]
        h -= ref * self._ref_gain
        for i in range(1, len(ws)):
            if self._relu:
                np.maximum(h, 0.0, out=h)
            else:
                np.tanh(h, out=h)
            np.dot(ws[i], h, out=outs[i])
            h = outs[i]
            h += bs[i]
        v = h.tolist()
        if spec.residual:
            v0 = self._v0
            v = [u + v0 for u in v]
        self._plain_rollout(v)
        self.predictions += 1
        age = t_received_s - self._t0
        d = self._position(age) - (self._x0 + self._v0 * age)
        if abs(d) > self._radius(age):
            self.saturated += 1
        if abs(d) > self.guard.fallback_radii * self._radius(age):
            if self._trust_target == 1.0:
                self.fallbacks += 1
            self._trust_target = 0.0
        else:
            self._trust_target = 1.0
        step = 1.0 / self.guard.fallback_packets
        if self._trust < self._trust_target:
            self._trust = min(self._trust_target, self._trust + step)
        elif self._trust > self._trust_target:
            self._trust = max(self._trust_target, self._trust - step)

    def _plain_rebuild(self, received: list[tuple[float, list[float]]]) -> None:
        """The history on the 10-ms grid ending at the newest packet, each point found by
        bisection among every packet received (the fast path walks a bounded window)."""
        h = self.spec.history
        tol = 0.5 * self.t_loc_s
        times = [t for t, _ in received]
        count = 0
        for back in range(h):
            t_k = self._t0 - back * self.spec.t_net_s
            i = bisect.bisect_left(times, t_k - tol)  # first packet at or after t_k (± tol)
            if i == len(times):
                break
            t_hi, hi = received[i]
            if abs(t_hi - t_k) <= tol:
                values = hi
            elif i > 0:
                t_lo, lo = received[i - 1]
                if t_hi - t_lo > MAX_BRIDGED_GAP_S:
                    break
                u = (t_k - t_lo) / (t_hi - t_lo)
                values = [a + (b - a) * u for a, b in zip(lo, hi, strict=True)]
            else:
                break
            self._hist[:, h - 1 - back] = values
            count += 1
        self._count = count

    def _plain_rollout(self, v_pred: list[float]) -> None:
        g = self.guard
        vmax = g.v_max_m_s
        dv = g.a_max_m_s2 * self.spec.t_net_s
        t_net = self.spec.t_net_s
        prev = self._v0
        x = self._x0
        xs = [x]
        vs = []
        for v in v_pred:
            if v > vmax:
                v = vmax
            elif v < -vmax:
                v = -vmax
            if v > prev + dv:
                v = prev + dv
            elif v < prev - dv:
                v = prev - dv
            x += v * t_net
            xs.append(x)
            vs.append(v)
            prev = v
        self._knots_x = xs
        self._knots_v = vs

    def predict(self, t_s: float) -> tuple[float, float] | None:
        if not self._have:
            return None
        age = extrapolation_age(t_s - self._t0)
        x_cv = self._x0 + self._v0 * age
        if not self._knots_x or self._trust == 0.0:
            return x_cv, self._v0
        x_il = self._position(age)
        v_il = self._velocity(age - VELOCITY_LAG_S)
        r = self._radius(age)
        w = self._trust
        x = x_cv + w * r * math.tanh((x_il - x_cv) / r)
        rv = self.guard.radius0_m / self.spec.t_net_s + self.guard.accel_m_s2 * age
        v = self._v0 + w * rv * math.tanh((v_il - self._v0) / rv)
        return x, v


def bits(pair: tuple[float, float] | None) -> bytes | None:
    return None if pair is None else struct.pack("<2d", *pair)


def packets(seed: int, n: int) -> list[tuple[TerminalState, float]]:
    """A partner following a multi-sine with noise, packets every 10 ms, some lost or late."""
    rng = np.random.default_rng(seed)
    target = make_trajectory("multisine", seed, n * 0.01 + 5.0)
    out = []
    for k in range(n):
        if k % 37 == 20 or rng.random() < 0.03 or 300 <= k < 308:
            continue  # lost: bridged, or (80 ms from k = 300) the history starts again
        t = k * 0.01
        x = target.position(t) + float(rng.normal(0, 0.002))
        v = target.velocity(t) + float(rng.normal(0, 0.02))
        if 150 <= k < 170:
            v += 2.0  # a burst the model cannot believe: the guard falls back, then recovers
        pkt = TerminalState(1, k, t, x, v, x + 0.001, v, float(rng.normal(0, 3)), 0)
        out.append((pkt, t + 0.03 + float(rng.uniform(0, 0.004))))
    return out


def pair(channel: Channel, model: ChannelModel, seed: int, guard: GuardParams | None = None):
    target = make_trajectory("multisine", seed, 60.0)
    fast = ILMPredictor(channel, model, TrajectoryWindow(target), guard)
    plain = PlainILMP(channel, model, TrajectoryWindow(target), guard)
    return fast, plain


def run_both(fast: ILMPredictor, plain: ILMPredictor, seed: int) -> int:
    compared = 0
    stream = packets(seed, 400)
    for i, (pkt, t_rx) in enumerate(stream):
        fast.observe(pkt, t_rx)
        plain.observe(pkt, t_rx)
        assert fast._knots_x == plain._knots_x and fast._knots_v == plain._knots_v
        assert fast._trust == plain._trust
        assert np.array_equal(fast._flat, plain._flat)
        t_next = stream[i + 1][1] if i + 1 < len(stream) else t_rx + 0.3
        # Every tick until the next packet, and a few ages past the 250-ms hold.
        ticks = [t_rx + 0.001 * j for j in range(round((t_next - t_rx) / 0.001) + 1)]
        for t in [*ticks, t_rx + 0.26, t_rx + 1.0, t_rx - 0.05]:
            assert bits(fast.predict(t)) == bits(plain.predict(t)), (i, t)
            compared += 1
    assert (fast.predictions, fast.saturated, fast.fallbacks) == (
        plain.predictions,
        plain.saturated,
        plain.fallbacks,
    )
    return compared


@pytest.mark.parametrize("channel", list(Channel))
def test_the_shipped_model_predicts_the_same_bits_on_both_paths(channel):
    fast, plain = pair(channel, load_bundle().channel(channel.value), seed=3)
    assert run_both(fast, plain, seed=3) > 3000
    assert fast.predictions > 100


def test_a_wild_model_falls_back_and_recovers_the_same_on_both_paths():
    spec = user_spec()
    spec = replace(
        spec,
        x_mean=(0.0,) * spec.n_inputs,
        x_std=(1.0,) * spec.n_inputs,
        y_mean=(0.0,) * spec.horizon,
        y_std=(1.0,) * spec.horizon,
    )
    rng = np.random.default_rng(8)
    mlp = NumpyMLP(
        [rng.normal(0, 0.5, (16, spec.n_inputs)), rng.normal(0, 0.5, (spec.horizon, 16))],
        [rng.normal(0, 0.1, 16), rng.normal(0, 0.5, spec.horizon)],
        activation="relu",
    )
    fast, plain = pair(Channel.PROXY, ChannelModel(spec, mlp), seed=5)
    run_both(fast, plain, seed=5)
    assert fast.fallbacks >= 1  # the comparison did cover the fallback


def test_cvmp_predict_is_the_extrapolation_age_rule():
    p = ConstantVelocityPredictor(Channel.PROXY)
    p.observe(TerminalState(1, 1, 1.0, 0.1, -0.3, 0.0, 0.0, 0.0), 1.03)
    for age in (-0.01, 0.0, 0.001, 0.03, 0.2499, 0.25, 0.2501, 3.0):
        t = 1.0 + age
        expected = (0.1 + -0.3 * extrapolation_age(t - 1.0), -0.3)
        assert bits(p.predict(t)) == bits(expected)
