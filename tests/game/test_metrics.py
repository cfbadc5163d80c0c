"""The metric definitions on hand-built signals."""

from __future__ import annotations

import numpy as np
import pytest

from game import metrics

DT = 0.001
T = np.arange(0.0, 6.0, DT)
TRUE = 0.1 * np.sin(2 * np.pi * 0.5 * T)  # turns at t = 0.5, 1.5, 2.5, …
VEL = 0.1 * 2 * np.pi * 0.5 * np.cos(2 * np.pi * 0.5 * T)


def delayed(signal: np.ndarray, n: int) -> np.ndarray:
    out = np.full_like(signal, np.nan)
    out[n:] = signal[:-n]
    return out


def test_turning_points_are_the_extremes_of_the_motion():
    turns = metrics.turning_points(TRUE)
    assert [round(T[i], 2) for i in turns] == [0.5, 1.5, 2.5, 3.5, 4.5, 5.5]
    noisy = TRUE + np.random.default_rng(1).normal(0.0, 0.0005, T.shape)
    assert len(metrics.turning_points(noisy)) == 6  # noise below the excursion is no turn


def test_a_lagging_copy_never_overshoots_but_a_constant_velocity_copy_does():
    n = 50  # 50 ms
    nmp = delayed(TRUE, n)
    cvmp = delayed(TRUE, n) + delayed(VEL, n) * n * DT
    assert metrics.reversal_overshoot_mm(nmp, TRUE, DT) == pytest.approx(0.0, abs=1e-9)
    over = metrics.reversal_overshoot_mm(cvmp, TRUE, DT)
    # Peak of x(t−τ)+v(t−τ)τ beyond a sine's crest: A(√(1+(ωτ)²) − 1).
    w = 2 * np.pi * 0.5
    expected_mm = 0.1 * (np.sqrt(1 + (w * 0.05) ** 2) - 1) * 1000
    assert over == pytest.approx(expected_mm, rel=0.05)


def test_a_copy_that_follows_a_wobbling_turn_exactly_does_not_overshoot():
    # Turn at 0.10, come back 6 mm, then go on to 0.105: an exact copy must score 0.
    true = np.concatenate(
        [
            np.linspace(0.0, 0.10, 200),
            np.linspace(0.10, 0.094, 50),
            np.linspace(0.094, 0.105, 100),
            np.linspace(0.105, 0.0, 200),
        ]
    )
    assert len(metrics.turning_points(true)) == 3
    assert metrics.reversal_overshoot_mm(true.copy(), true, DT) == 0.0
    # 2 mm beyond at both maxima, never beyond at the minimum between them.
    assert metrics.reversal_overshoot_mm(true + 0.002, true, DT) == pytest.approx(4.0 / 3.0)


def test_copy_error_ignores_samples_before_any_data():
    copy = delayed(TRUE, 30)
    err = metrics.copy_error_mm(copy, TRUE)
    ok = ~np.isnan(copy)
    assert err == pytest.approx(np.mean(np.abs(copy[ok] - TRUE[ok])) * 1000)


def test_force_measures():
    f = np.array([[3.0, -1.0], [5.0, 1.0]])
    assert metrics.applied_force_n(f) == [4.0, 1.0]
    assert metrics.resultant_force_n(f) == pytest.approx(4.0)
    assert metrics.normalised_effort([4.0, 1.0], 10.0) == [0.8, 0.2]
    assert metrics.force_error_pct(10.2, 10.0) == pytest.approx(2.0)
    with pytest.raises(ValueError):
        metrics.force_error_pct(1.0, 0.0)


def test_slope_through_the_zero_delay_point():
    assert metrics.slope_per_10ms([0, 10, 30, 50], [1.0, 1.2, 1.6, 2.0]) == pytest.approx(0.2)
    assert metrics.slope_per_10ms([0, 10, 30, 50], [1.0, 1.0, 1.0, 1.0]) == 0.0


def test_tracking_mae_in_cm():
    assert metrics.tracking_mae_cm(np.array([0.01, -0.01]), np.zeros(2)) == pytest.approx(1.0)


def test_the_steady_mask_of_a_trial_shorter_than_its_window_has_one_entry_per_sample() -> None:
    # A trial stopped in its first ticks (found by `haptinet soak`: a STOP just after a start).
    from game.metrics import STEADY_ACCEL_WINDOW_S, steady_mask

    dt = 0.01
    assert round(STEADY_ACCEL_WINDOW_S / dt) > 3
    for n in (1, 2, 3):
        v = np.full(n, 0.2)
        mask = steady_mask(v, dt)
        assert mask.shape == (n,) and mask.all()  # steady: fast and not accelerating
