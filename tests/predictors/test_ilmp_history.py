"""The ILMP's 100-Hz history after lost and irregular packets: rebuilt from what arrived, so a
lost packet does not leave the predictor on CVMP for a whole history length (issue: loss and
reordering; perceptual deadband)."""

from __future__ import annotations

import math

import pytest

from game.state import TerminalState
from game.trajectory import make_trajectory
from predictors.base import Channel
from predictors.ilmp import MAX_BRIDGED_GAP_S, ILMPOptions, ILMPredictor, TrajectoryWindow
from predictors.registry import make_predictor

T_NET = 0.01


def _ilmp(channel: Channel = Channel.PROXY) -> ILMPredictor:
    window = TrajectoryWindow(make_trajectory("multisine", 3, 30.0))
    p = make_predictor("ilmp", channel, target=window)
    assert isinstance(p, ILMPredictor)
    return p


def _linear(t: float) -> TerminalState:
    """A partner moving at constant velocity, its force rising linearly: every input series is
    linear in time, so linear interpolation recovers a missing sample (to rounding)."""
    return TerminalState(1, round(t / 0.001), t, 0.01 + 0.05 * t, 0.05, 0.012 + 0.05 * t, 0.05,
                         1.0 + 2.0 * t, 0)  # fmt: skip


def _history(p: ILMPredictor) -> list[float]:
    return list(p._cells[: p._n_hist])


def test_a_lost_packet_is_bridged_the_model_runs_on_the_next_one() -> None:
    whole, lossy = _ilmp(), _ilmp()
    for k in range(1, 40):
        t = 0.5 + k * T_NET
        pkt = _linear(t)
        whole.observe(pkt, t + 0.03)
        if k in (20, 31, 32):
            continue  # lost: one, then two in a row
        before = lossy.predictions
        lossy.observe(pkt, t + 0.03)
        assert lossy.predictions == before + (1 if k >= 10 else 0), k  # never a CVMP stretch
        assert _history(lossy) == pytest.approx(_history(whole), rel=1e-12, abs=1e-15), k
        assert lossy._knots_v == pytest.approx(whole._knots_v, rel=1e-9, abs=1e-12), k
    assert lossy.fallbacks == 0


def test_irregular_packets_on_the_1_ms_grid_keep_the_model_running() -> None:
    # As a deadband sends: only when the change is perceptible, at least every 50 ms.
    p = _ilmp(Channel.BOX)
    t = 0.2
    gaps = [0.001, 0.004, 0.013, 0.027, 0.05, 0.002, 0.009, 0.041, 0.016, 0.033] * 6
    ran = 0
    for i, gap in enumerate(gaps):
        t = round(t + gap, 3)
        before = p.predictions
        p.observe(_linear(t), t + 0.03)
        if t > 0.2 + 0.1 + 0.05:  # a history's span (and one interval) after the first packet
            assert p.predictions == before + 1, (i, t)
            ran += 1
    assert ran > 40
    # The rebuilt history is the motion on the 10-ms grid ending at the newest packet.
    h = p.spec.history
    xs = _history(p)[:h]  # the proxy position series, oldest first
    want = [_linear(t - (h - 1 - c) * T_NET).proxy_x_m for c in range(h)]
    assert xs == pytest.approx(want, rel=1e-12)


def test_a_gap_longer_than_the_bridge_starts_the_history_again() -> None:
    p = _ilmp()
    t = 1.0
    for _ in range(15):
        t += T_NET
        p.observe(_linear(t), t + 0.03)
    assert p._count >= p.spec.history and p._knots_x
    t += MAX_BRIDGED_GAP_S + 0.02  # a silence of 80 ms: the partner's past is not known
    before = p.predictions
    p.observe(_linear(t), t + 0.03)
    assert p.predictions == before and p._count == 1 and p._knots_x == []
    x, _v = p.predict(t + 0.03) or (math.nan, math.nan)
    assert x == pytest.approx(_linear(t).proxy_x_m + 0.05 * 0.03)  # CVMP bridges


def test_a_longer_bridge_interpolates_across_that_silence() -> None:
    # The same 80-ms silence with the bridge at 150 ms (ILMPOptions.bridge_gap_s): the history
    # is rebuilt across it, and for a partner moving in straight lines it is the true one.
    window = TrajectoryWindow(make_trajectory("multisine", 3, 30.0))
    p = make_predictor("ilmp", Channel.PROXY, target=window,
                       ilmp_options=ILMPOptions(bridge_gap_s=0.15))  # fmt: skip
    assert isinstance(p, ILMPredictor)
    t = 1.0
    for _ in range(15):
        t += T_NET
        p.observe(_linear(t), t + 0.03)
    t += MAX_BRIDGED_GAP_S + 0.02
    before = p.predictions
    p.observe(_linear(t), t + 0.03)
    assert p.predictions == before + 1 and p._count == p.spec.history
    h = p.spec.history
    want = [_linear(t - (h - 1 - c) * T_NET).proxy_x_m for c in range(h)]
    assert _history(p)[:h] == pytest.approx(want, rel=1e-12)


def test_an_older_packet_after_a_newer_one_is_dropped_not_applied_backwards() -> None:
    p = _ilmp()
    for k in range(1, 20):
        t = k * T_NET
        p.observe(_linear(t), t + 0.03)
    hist, t0, count = _history(p), p._t0, p._count
    p.observe(_linear(0.185), 0.25)  # older than the newest (0.19): reordered
    assert (_history(p), p._t0, p._count) == (hist, t0, count)
    assert p.plan(_linear(0.185), 0.25) is None
