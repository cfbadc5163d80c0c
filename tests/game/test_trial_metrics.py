"""``trial_metrics``: one warm-up, one None rule, the definitions of ``game.metrics``."""

from __future__ import annotations

import numpy as np
import pytest

from game.trial_metrics import WARMUP_S, analysed, trial_metrics

DT = 0.01


def series(seconds: float = 4.0, speed: float = 0.1) -> dict[str, np.ndarray]:
    """A box sliding at a constant speed 2 cm behind a target; two users push 3 N and 5 N."""
    t = np.arange(0.0, seconds, DT)
    box_x = -0.1 + speed * t
    return {
        "t_s": t,
        "box_x": box_x,
        "box_v": np.full_like(t, speed),
        "target_x": box_x + 0.02,
        "handle_force": np.column_stack([np.full_like(t, 3.0), np.full_like(t, 5.0)]),
    }


def test_known_series_give_the_definitions_values() -> None:
    s = series()
    # The warm-up samples are wild: if they were analysed every figure below would move.
    s["handle_force"][s["t_s"] < WARMUP_S] = 40.0
    s["target_x"][s["t_s"] < WARMUP_S] += 0.5
    m = trial_metrics(**s, dt_s=DT, resistance_n=8.0)
    assert m is not None
    assert m.analysed_s == pytest.approx(3.0, abs=DT)
    assert m.tracking_mae_cm == pytest.approx(2.0)
    assert m.applied_force_n == pytest.approx([3.0, 5.0])
    assert m.resultant_force_n == pytest.approx(8.0)
    assert m.steady_fraction == 1.0
    assert m.steady_resultant_force_n == pytest.approx(8.0)
    assert m.force_error_vs_target_pct == pytest.approx(0.0, abs=1e-9)
    # Fair share of 8 N between two users is 4 N.
    assert m.normalised_effort == pytest.approx([0.75, 1.25])


def test_what_cannot_be_computed_is_none_never_nan() -> None:
    still = series(speed=0.0)  # never sliding: no steady samples
    m = trial_metrics(**still, dt_s=DT, resistance_n=8.0)
    assert m is not None
    assert m.steady_fraction == 0.0
    assert m.steady_resultant_force_n is None
    assert m.force_error_vs_target_pct is None
    assert m.normalised_effort == pytest.approx([0.75, 1.25])
    free = trial_metrics(**series(), dt_s=DT, resistance_n=0.0)
    assert free is not None
    assert free.normalised_effort is None
    assert free.force_error_vs_target_pct is None
    assert free.steady_resultant_force_n == pytest.approx(8.0)


def test_a_trial_within_the_warm_up_has_no_metrics() -> None:
    assert trial_metrics(**series(seconds=0.9), dt_s=DT, resistance_n=8.0) is None
    assert not analysed(np.array([0.0, 0.5, WARMUP_S - 1e-9])).any()
    assert analysed(np.array([WARMUP_S])).all()


def test_the_steady_window_sees_the_warm_up_only_when_asked() -> None:
    # The box stops dead at the warm-up's end: the 50-ms acceleration window around the first
    # analysed samples sees the stop only if it may look into the warm-up.
    t = np.arange(0.0, 3.0, DT)
    v = np.where(t < WARMUP_S, 0.0, 0.1)
    s = dict(series(seconds=3.0), box_v=v)
    with_context = trial_metrics(**s, dt_s=DT, resistance_n=8.0)
    alone = trial_metrics(**s, dt_s=DT, resistance_n=8.0, steady_sees_warmup=False)
    assert with_context is not None and alone is not None
    assert with_context.steady_fraction < alone.steady_fraction


def test_hand_tracks_give_each_user_movement_metrics_after_the_warm_up() -> None:
    from game.trial_metrics import HandTrack

    s = series(seconds=4.0)  # the box/target grid: 1 kHz-style callers pass their own
    t = np.round(np.arange(0, 401) / 100.0, 10)  # 0.00 … 4.00 s at 100 Hz
    target = 0.1 * np.sin(np.pi * t)  # 0.5 Hz, 10 cm
    # User 0 tracks at double amplitude; before the warm-up it jumps about by 0.5 m.
    hand0 = 2.0 * target
    hand0[t < WARMUP_S] = np.where(np.arange(np.count_nonzero(t < WARMUP_S)) % 2, 0.5, -0.5)
    hand1 = np.full_like(t, 0.03)  # at rest
    tracks = [HandTrack(t, hand0, target), HandTrack(t, hand1, target)]
    m = trial_metrics(**s, dt_s=DT, resistance_n=8.0, hands=tracks)
    assert m is not None and m.movement is not None and len(m.movement) == 2
    # Analysed 1.00 … 4.00 s: 301 samples; Σ|Δ(2x)| = 2 Σ|Δx|, exactly.
    assert m.movement[0].duration_s == pytest.approx(3.01)
    assert m.movement[0].path_length_ratio == pytest.approx(2.0, rel=1e-12)
    assert m.movement[1].path_length_ratio == 0.0 and m.movement[1].sparc is None
    # Without tracks, as before.
    plain = trial_metrics(**s, dt_s=DT, resistance_n=8.0)
    assert plain is not None and plain.movement is None
    assert plain.tracking_mae_cm == m.tracking_mae_cm
