"""The server's movement metrics (issue 14 item 5): a recorded trial's 100 Hz rows, replayed
through the trial run into its referee, give each user's SPARC, LDLJ, movement time, speed peaks
and path-length ratio with the other metrics.

The target is a 0.5 Hz sine of amplitude A = 5 cm; slot 0's hand follows it at 1.5 A, its
packets stamped with jittered send times, one lost and two swapped; slot 1's hand rests. The
expected values are worked out by hand below, not by game.movement.
"""

from __future__ import annotations

import math
from typing import cast

import numpy as np
import pytest

from game import protocol as p
from game.conditions import Condition
from game.trajectory import Trajectory
from game.trial_metrics import MOVEMENT_KEYS, resampled_track
from server.config import Phase
from server.records import LogRow, Store
from server.referee import Referee
from server.trial_run import Trial, aggregate_metrics

A = 0.05  # target amplitude (m)
W = math.pi  # 0.5 Hz
SECONDS = 20.0


class _Sine:
    """x(t) = A sin(πt): the few Trajectory methods the referee and its catch field use."""

    def position(self, t_s: float) -> float:
        return A * math.sin(W * t_s)

    def velocity(self, t_s: float) -> float:
        return A * W * math.cos(W * t_s)

    def sequence(self, t0_s: float, dt_s: float, n: int) -> np.ndarray:
        return np.asarray(A * np.sin(W * (t0_s + dt_s * np.arange(n))), dtype=float)


def _hand(slot: int, t: float) -> float:
    if slot == 1:
        return 0.02  # at rest
    if t < 0.8:  # a wild start, inside the warm-up: must not count
        return 0.3 if int(t * 10) % 2 else -0.3
    return 1.5 * A * math.sin(W * t)


def _recorded_rows() -> list[LogRow]:
    """Two slots' state packets at 100 Hz, as the records hold them after a trial."""
    rng = np.random.default_rng(3)
    rows: list[LogRow] = []
    for k in range(int(SECONDS * 100) + 1):
        for slot in (0, 1):
            if slot == 0 and k == 777:
                continue  # lost
            t = k / 100 + (float(rng.uniform(-0.003, 0.003)) if 0 < k < 2000 else 0.0)
            x = _hand(slot, t)
            rows.append(LogRow(slot, k, t, t, t + 0.02, x, 0.0, x, 0.0, 1.0, 0))
    i = next(i for i, r in enumerate(rows) if r.slot == 0 and r.seq == 1500)
    rows[i], rows[i + 2] = rows[i + 2], rows[i]  # arrived out of order
    return rows


@pytest.fixture
def replayed() -> list[dict[str, float | int | None]]:
    store = Store(":memory:")
    store.add_room("r1", "room", {}, None, 1.0)
    rec = store.start_trial("r1", 1, "haptic", 10.0, "cvmp", "0ms", 2, SECONDS, "sine", 1, 1.0, [])
    store.append_log(rec.id, _recorded_rows())
    rows = store.trial_log(rec.id)
    store.close()
    target = cast(Trajectory, _Sine())
    referee = Referee(2, target, SECONDS, 10.0, seed=1)
    phase = Phase("training", Condition.HAPTIC, 1)
    trial = Trial(1, phase, [], 0.0, [referee], [[0, 1]], [0.0, 0.0])
    for r in rows:
        trial.observe(r.slot, p.State(r.seq, r.t_s, r.x_m, r.v_m_s, r.box_x_m, 0.0, 1.0, 0), r.rx_s)
    trial.advance(SECONDS + 1.0)
    _room, users = aggregate_metrics(trial)
    return users


def test_each_user_has_the_movement_metrics_with_the_others(
    replayed: list[dict[str, float | int | None]],
) -> None:
    for u in replayed:
        assert set(MOVEMENT_KEYS) <= set(u)
        assert u["applied_force_n"] == pytest.approx(1.0) and u["score"] is not None


def test_path_length_ratio_movement_time_and_peaks_of_a_sine(
    replayed: list[dict[str, float | int | None]],
) -> None:
    u = replayed[0]
    # Analysed: t = 1.00 … 20.00 s. The target moves 2A per half period (1 s) and the window
    # starts at a zero crossing: 19 half periods, 38 A; sampled on the grid, the peaks at
    # t = 1.5, 2.5, … are samples, so the sampled path is the same. The hand's is 1.5 × that;
    # linear interpolation of its jittered samples shaves at most (ωh)²/8 ≈ 1.2e-4 of a peak.
    assert u["path_length_ratio"] == pytest.approx(1.5, abs=2e-3)
    # |v| = 1.5·A·π·|cos πt| is above 1 cm/s except within asin(0.01/(0.075π))/π s of each
    # turn: a fraction 1 − 2·asin(0.04244)/π = 0.97297 of 19 s (plus the sample at t = 20).
    moving = 19.0 * (1 - 2 * math.asin(0.01 / (1.5 * A * W)) / math.pi)
    assert moving == pytest.approx(18.486, abs=1e-3)
    assert u["movement_time_s"] == pytest.approx(moving, abs=0.06)
    # One speed peak per position zero crossing strictly inside the window (t = 2 … 19): 18 over
    # the 1901 samples' 19.01 s; and one movement between each pair of the 19 turns.
    assert u["peaks_per_s"] == pytest.approx(18 / 19.01, abs=1e-9)
    assert u["n_movements"] == 18
    assert u["peak_speed_m_s"] == pytest.approx(1.5 * A * W, rel=0.01)
    # Half-sine strokes are smooth: SPARC and LDLJ are finite and negative (higher = smoother).
    assert u["sparc"] is not None and -3.0 < u["sparc"] < 0.0
    assert u["ldlj"] is not None and u["ldlj"] < 0.0


def test_a_resting_hand_has_no_movements(replayed: list[dict[str, float | int | None]]) -> None:
    u = replayed[1]
    assert u["path_length_ratio"] == 0.0
    assert u["movement_time_s"] == 0.0 and u["peaks_per_s"] == 0.0
    assert (u["sparc"], u["ldlj"], u["n_movements"]) == (None, None, 0)


def test_resampling_keeps_the_last_of_equal_stamps_and_never_extrapolates() -> None:
    t = np.array([0.034, 0.011, 0.011, -0.02, 0.051])
    x = np.array([3.4, 9.0, 1.1, -2.0, 5.1])
    track = resampled_track(t, x, lambda t0, dt, n: t0 + dt * np.arange(n), end_s=0.04)
    # Grid k/100 within [max(−0.02, 0), min(0.051, 0.04)]: 0.00 … 0.04.
    np.testing.assert_allclose(track.t_s, [0.0, 0.01, 0.02, 0.03, 0.04])
    # x between (−0.02, −2.0) and (0.011, 1.1) at 0 and 0.01; then (0.011, 1.1)–(0.034, 3.4)
    # is 100 per second: 2.0, 3.0; then (0.034, 3.4)–(0.051, 5.1), also 100/s: 4.0.
    np.testing.assert_allclose(
        track.x_m, [-2.0 + 3.1 * 20 / 31, -2.0 + 3.1 * 30 / 31, 2.0, 3.0, 4.0], atol=1e-12
    )
    np.testing.assert_allclose(track.target_m, track.t_s, atol=1e-15)
    assert resampled_track(np.zeros(0), np.zeros(0), lambda *a: np.zeros(0), end_s=1).t_s.size == 0
