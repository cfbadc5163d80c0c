"""``game.movement``: the reference SPARC/LDLJ vectors, hand-computed values, and properties."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from game.movement import (
    MovementMetrics,
    dimensionless_jerk,
    log_dimensionless_jerk,
    movement_metrics,
    movement_segments,
    movement_time_s,
    path_length_ratio,
    peak_count,
    segmented_smoothness,
    sparc,
    speed_peak_indices,
    speed_profile,
    velocity_profile,
)

FS = 100.0


def min_jerk_stroke(distance_m: float, duration_s: float, fs: float = FS) -> np.ndarray:
    """Positions of a minimum-jerk stroke, x = D(10τ³ − 15τ⁴ + 6τ⁵), at both ends included."""
    tau = np.arange(round(duration_s * fs) + 1) / (duration_s * fs)
    return distance_m * (10 * tau**3 - 15 * tau**4 + 6 * tau**5)


def min_jerk_speed(distance_m: float, duration_s: float, fs: float = FS) -> np.ndarray:
    """Its speed, D/T·(30τ² − 60τ³ + 30τ⁴) (the derivative written out)."""
    tau = np.arange(round(duration_s * fs) + 1) / (duration_s * fs)
    return distance_m / duration_s * (30 * tau**2 - 60 * tau**3 + 30 * tau**4)


def back_and_forth(n_strokes: int, distance_m: float = 0.1, stroke_s: float = 1.0) -> np.ndarray:
    """``n_strokes`` minimum-jerk strokes between 0 and ``distance_m``, end to end."""
    stroke = min_jerk_stroke(distance_m, stroke_s)
    parts = [stroke if k % 2 == 0 else distance_m - stroke for k in range(n_strokes)]
    return np.concatenate([parts[0]] + [p[1:] for p in parts[1:]])


# --------------------------------------------------------------------------------------------------
# Reference vectors (siva82kb/SPARC scripts/smoothness.py docstrings)


def test_reference_vectors() -> None:
    t = np.arange(-1, 1, 0.01)
    move = np.exp(-5 * t**2)
    assert f"{sparc(move, fs=100.0):.5f}" == "-1.41403"
    assert f"{dimensionless_jerk(move, fs=100.0):.5f}" == "-335.74684"
    assert f"{log_dimensionless_jerk(move, fs=100.0):.5f}" == "-5.81636"
    assert f"{log_dimensionless_jerk(move, fs=100.0, data_type='speed'):.5f}" == "-5.81636"


def test_ldlj_of_a_minimum_jerk_stroke_is_the_analytic_value() -> None:
    # Hand computation. v(t) = D/T·30(τ² − 2τ³ + τ⁴), v_peak = v(τ=½) = 1.875 D/T.
    # d²v/dt² = D/T³·60(1 − 6τ + 6τ²); ∫₀¹ (1 − 6τ + 6τ²)² dτ = 1 − 6 + 16 − 18 + 7.2 = 0.2,
    # so ∫₀ᵀ (d²v/dt²)² dt = 3600·0.2·D²/T⁵ = 720 D²/T⁵.
    # DJ = T³/v_peak² · 720 D²/T⁵ = 720/1.875² = 204.8, LDLJ = −ln 204.8 = −5.3220.
    # The reference takes the duration as n·dt = T + dt (101 samples): 3·ln(1.01) ≈ 0.03 of bias.
    expected = -math.log(204.8)
    assert expected == pytest.approx(-5.3220, abs=1e-4)
    assert log_dimensionless_jerk(min_jerk_speed(0.1, 1.0), FS) == pytest.approx(expected, abs=0.03)
    # Longer strokes, more samples: the bias halves with the sampling step relative to T.
    assert log_dimensionless_jerk(min_jerk_speed(0.1, 2.0), FS) == pytest.approx(
        expected, abs=0.015
    )
    # Dimensionless: neither the distance nor the duration changes it (beyond that bias).
    assert log_dimensionless_jerk(min_jerk_speed(0.3, 2.0), FS) == pytest.approx(
        log_dimensionless_jerk(min_jerk_speed(0.1, 2.0), FS), abs=1e-9
    )


def test_dimensionless_jerk_of_other_data_types_by_hand() -> None:
    # 'jerk': ten samples of 1 at fs = 100: T = 0.1 s, scale = T⁻¹/1² = 10, Σj²·dt = 0.1 → DJ = −1.
    assert dimensionless_jerk(np.ones(10), 100.0, "jerk") == pytest.approx(-1.0)
    assert log_dimensionless_jerk(np.ones(10), 100.0, "jerk") == pytest.approx(0.0, abs=1e-12)
    # 'accl': a = 0, 1, 2, 3 at fs = 1: jerk = 1, 1, 1; T = 4, scale = 4/3² → DJ = −4/9·3 = −4/3.
    assert dimensionless_jerk([0.0, 1.0, 2.0, 3.0], 1.0, "accl") == pytest.approx(-4.0 / 3.0)
    with pytest.raises(ValueError):
        dimensionless_jerk(np.ones(10), 100.0, "position")  # type: ignore[arg-type]


def test_profiles_without_a_movement_raise_instead_of_nan() -> None:
    with pytest.raises(ValueError):
        sparc(np.zeros(100), FS)
    with pytest.raises(ValueError):
        log_dimensionless_jerk(np.zeros(100), FS)
    with pytest.raises(ValueError):
        log_dimensionless_jerk(np.full(100, 0.2), FS)  # constant speed: no jerk, ln 0


def bell(duration_s: float, start_s: float, n: int) -> np.ndarray:
    """A minimum-jerk speed bell of unit distance, starting at ``start_s``, over ``n`` samples."""
    tau = np.clip((np.arange(n) / FS - start_s) / duration_s, 0.0, 1.0)
    return 30 * tau**2 * (1 - tau) ** 2 / duration_s


@pytest.mark.parametrize("duration_s", [0.5, 1.0, 2.0])
@pytest.mark.parametrize("amp", [0.25, 0.6, 1.0, 1.5])
@pytest.mark.parametrize("offset", [0.6, 1.0, 1.5])
def test_a_sub_movement_lowers_both_smoothness_scores(
    duration_s: float, amp: float, offset: float
) -> None:
    # One rest-to-rest bell, against the same bell with a second one (a sub-movement of relative
    # size ``amp``) starting ``offset`` durations later: from 0.6 on the speed dips between them.
    # (Strongly overlapping bells sum to one longer bell, which is no less smooth.)
    n_single = round(duration_s * FS) + 1
    n_both = round((1 + offset) * duration_s * FS) + 1
    smooth = bell(duration_s, 0.0, n_single)
    with_sub = bell(duration_s, 0.0, n_both) + amp * bell(duration_s, offset * duration_s, n_both)
    assert len(speed_peak_indices(with_sub, 0.01 * with_sub.max())) == 2
    assert sparc(with_sub, FS) < sparc(smooth, FS)
    assert log_dimensionless_jerk(with_sub, FS) < log_dimensionless_jerk(smooth, FS)


# --------------------------------------------------------------------------------------------------
# Speed, peaks, movement time, path length


def test_speed_profile_of_a_sine() -> None:
    # x = A sin(2π f t): |v| = 2π f A |cos(2π f t)|. At 1 Hz the central difference loses
    # 1 − sin(ω dt)/(ω dt) ≈ 0.07 % and the 10 Hz Gaussian 1 − exp(−2π²σ²f²) ≈ 0.35 %.
    t = np.arange(0.0, 4.0, 0.01)
    a, f = 0.1, 1.0
    x = a * np.sin(2 * np.pi * f * t)
    exact = 2 * np.pi * f * a * np.abs(np.cos(2 * np.pi * f * t))
    inner = slice(10, -10)
    for cutoff in (None, 10.0):
        s = speed_profile(x, FS, cutoff_hz=cutoff)
        assert np.max(np.abs(s[inner] - exact[inner])) < 0.005 * 2 * np.pi * f * a
    # The velocity is filtered before it is rectified: the speed still reaches 0 at each turn.
    turns = np.arange(25, 400, 50)  # t = 0.25 + k/2 s
    assert np.all(speed_profile(x, FS)[turns] < 1e-3)


def test_speed_profile_of_a_constant_velocity_is_that_speed_to_the_ends() -> None:
    x = 0.05 - 0.1 * np.arange(200) / FS
    assert speed_profile(x, FS) == pytest.approx(np.full(200, 0.1))


def test_peak_count_finds_the_known_bumps() -> None:
    # Seven well-separated bumps in 10 s (heights 5–20 cm/s), plus a 2 mm/s, 8 Hz ripple.
    t = np.arange(0.0, 10.0, 0.01)
    centres = [0.8, 2.0, 3.1, 4.5, 6.0, 7.4, 9.0]
    heights = [0.05, 0.2, 0.1, 0.15, 0.08, 0.12, 0.2]
    s = sum(h * np.exp(-0.5 * ((t - c) / 0.15) ** 2) for h, c in zip(heights, centres, strict=True))
    s = s + 0.002 * (1 + np.sin(2 * np.pi * 8 * t))
    assert peak_count(s, FS) == pytest.approx(7 / 10.0)
    found = speed_peak_indices(s) / FS
    assert found == pytest.approx(centres, abs=0.03)  # the ripple shifts a crest by ≤ 2 samples
    # With no prominence threshold, the ripple's crests between the bumps count too (on a bump's
    # steep flank a crest is no local maximum).
    assert peak_count(s, FS, min_prominence_m_s=0.0) > 3 * 7 / 10.0


def test_prominence_is_measured_from_the_higher_base() -> None:
    # Peak 0.6 between bases 0.5 (left, towards the higher 1.0) and 0.0: prominence 0.6 − 0.5 = 0.1.
    # Peak 1.0: nothing higher on either side, bases 0.0 and 0.0: prominence 1.0.
    s = [0.0, 1.0, 0.5, 0.6, 0.0]
    assert list(speed_peak_indices(s, 0.05)) == [1, 3]
    assert list(speed_peak_indices(s, 0.2)) == [1]
    assert list(speed_peak_indices(s, 1.0)) == [1]
    assert list(speed_peak_indices(s, 1.01)) == []


def test_a_flat_topped_peak_counts_once_at_its_middle() -> None:
    s = [0.0, 0.1, 0.3, 0.3, 0.3, 0.1, 0.0, 0.2, 0.0]
    assert list(speed_peak_indices(s, 0.05)) == [3, 7]
    assert peak_count(s, 1.0, 0.05) == pytest.approx(2 / 9)


def test_movement_time_counts_the_on_spans() -> None:
    # On during [1, 3) s and [5, 6) s at 0.2 m/s, 5 mm/s (below 1 cm/s) elsewhere: 2 + 1 = 3 s.
    t = np.arange(0.0, 8.0, 0.01)
    s = np.full_like(t, 0.005)
    s[(t >= 1.0 - 1e-9) & (t < 3.0 - 1e-9)] = 0.2
    s[(t >= 5.0 - 1e-9) & (t < 6.0 - 1e-9)] = 0.2
    assert movement_time_s(s, FS) == pytest.approx(3.0)
    assert movement_time_s(s, FS, threshold_m_s=0.001) == pytest.approx(8.0)
    assert movement_time_s(s, FS, threshold_m_s=0.5) == 0.0


def test_path_length_ratio() -> None:
    target = np.concatenate([np.linspace(0.0, 0.1, 101), np.full(100, 0.1)])
    assert path_length_ratio(target, target) == pytest.approx(1.0)
    # The hand follows, then during the hold goes back 2 cm and returns: path 0.1 + 2·0.02.
    hand = target.copy()
    hand[101:151] = np.linspace(0.1, 0.08, 50)
    hand[151:] = np.linspace(0.08, 0.1, 50)
    assert path_length_ratio(hand, target) == pytest.approx((0.1 + 0.02 + 0.02) / 0.1)
    assert path_length_ratio(hand, np.zeros_like(hand)) is None


# --------------------------------------------------------------------------------------------------
# Continuous trials


def test_a_trial_is_cut_into_its_strokes_between_reversals() -> None:
    # Six 1-s strokes: the hand turns at 1, 2, 3, 4, 5 s; the first stroke starts with the trial
    # and the last ends with it, so the complete movements are strokes 2–5.
    x = back_and_forth(6)
    velocity = velocity_profile(x, FS, cutoff_hz=None)  # unfiltered: the analytic LDLJ applies
    speed = np.abs(velocity)
    segments = movement_segments(x, velocity, FS)
    assert len(segments) == 4
    for (a, b), k in zip(segments, range(1, 5), strict=True):
        assert a == pytest.approx(100 * k, abs=1)
        assert b == pytest.approx(100 * (k + 1), abs=1)
    sparc_med, ldlj_med = segmented_smoothness(speed, segments, FS)
    # The analytic value above, to the discretisation of 100 samples a stroke (the differences at
    # the reversal samples); 2-s strokes halve that error.
    assert ldlj_med == pytest.approx(-math.log(204.8), abs=0.06)
    assert sparc_med is not None and -2.0 < sparc_med < 0.0
    x2 = back_and_forth(6, stroke_s=2.0)
    velocity2 = velocity_profile(x2, FS, cutoff_hz=None)
    speed2 = np.abs(velocity2)
    segments2 = movement_segments(x2, velocity2, FS)
    assert [(round(a / 200), round(b / 200)) for a, b in segments2] == [
        (1, 2),
        (2, 3),
        (3, 4),
        (4, 5),
    ]
    assert segmented_smoothness(speed2, segments2, FS)[1] == pytest.approx(
        -math.log(204.8), abs=0.03
    )


def test_movements_of_a_sine_and_the_trim_of_a_turn_between_samples() -> None:
    # x = A sin(πt − φ) with its extremes 0.3 samples after t = 0.5 + k s: each extreme *sample*
    # (50, 150, …) comes before the true turn, so its central-difference velocity still points the
    # old way, and that sample is trimmed from the start of the next movement.
    t = np.arange(0.0, 10.0, 0.01)
    x = 0.1 * np.sin(np.pi * (t - 0.003))
    velocity = velocity_profile(x, FS)
    segments = movement_segments(x, velocity, FS)
    assert segments == [(51 + 100 * k, 150 + 100 * k) for k in range(9)]
    # Half a sine of speed, v = v_p sin(πτ): d²v/dt² = −(π/T)² v_p sin(πτ), whose square integrates
    # to (π/T)⁴ v_p² T/2, so DJ = T³/v_p² · π⁴ v_p²/(2T³) = π⁴/2 and LDLJ = −ln(π⁴/2) = −3.8858.
    expected = -math.log(math.pi**4 / 2)
    m = movement_metrics(t, x, x)
    assert m.n_movements == 9
    assert m.ldlj == pytest.approx(expected, abs=0.005)
    # Untrimmed, the wrong-way first sample puts a V into |v| and costs far more than that.
    untrimmed = [(a - 1, b) for a, b in segments]
    ldlj_untrimmed = segmented_smoothness(np.abs(velocity), untrimmed, FS)[1]
    assert ldlj_untrimmed is not None and ldlj_untrimmed < expected - 0.3
    # Peaks: one per half period, but not at t = 0 and t = 10 s (an end sample is never a peak).
    assert m.peaks_per_s == pytest.approx(9 / 10.0)


def test_trial_metrics_of_smooth_strokes() -> None:
    x = back_and_forth(6)[:600]  # 6.00 s
    t = np.arange(x.size) / FS
    m = movement_metrics(t, x, x)
    assert m.duration_s == pytest.approx(6.0)
    assert m.n_movements == 4
    assert m.path_length_ratio == pytest.approx(1.0)
    assert m.peaks_per_s == pytest.approx(6 / 6.0)  # one speed peak per stroke
    assert m.peak_speed_m_s == pytest.approx(1.875 * 0.1 / 1.0, rel=0.01)  # 1.875 D/T
    # The 10 Hz low-pass only takes jerk away (at the reversals, where the acceleration turns
    # sharply): a little above the analytic value, by less than the sub-movement effects below.
    assert m.ldlj is not None
    assert -math.log(204.8) < m.ldlj < -math.log(204.8) + 0.15
    # Slower than 1 cm/s only near the reversals: v < 0.01 where 30τ²(1 − τ)² < 0.1, τ < 0.063.
    assert m.movement_time_s == pytest.approx(6.0 * (1 - 2 * 0.063), abs=0.05)


def test_hesitations_within_strokes_lower_the_trial_scores() -> None:
    # The same strokes, each made of two sub-movements (half the way, a stop, the other half).
    half = min_jerk_stroke(0.05, 0.5)
    stroke = np.concatenate([half, 0.05 + half[1:]])
    parts = [stroke if k % 2 == 0 else 0.1 - stroke for k in range(6)]
    hesitant = np.concatenate([parts[0]] + [p[1:] for p in parts[1:]])[:600]
    smooth = back_and_forth(6)[:600]
    t = np.arange(600) / FS
    m_smooth = movement_metrics(t, smooth, smooth)
    m_hes = movement_metrics(t, hesitant, smooth)
    assert m_hes.n_movements == m_smooth.n_movements == 4  # a stop is not a reversal
    assert m_hes.sparc is not None and m_smooth.sparc is not None
    assert m_hes.ldlj is not None and m_smooth.ldlj is not None
    assert m_hes.sparc < m_smooth.sparc
    assert m_hes.ldlj < m_smooth.ldlj
    assert m_hes.peaks_per_s == pytest.approx(12 / 6.0)  # two peaks per stroke
    assert m_hes.path_length_ratio == pytest.approx(1.0, abs=1e-4)  # same path, only paused


def test_too_short_or_motionless_trials_give_none_not_nan() -> None:
    t = np.arange(50) / FS  # 0.5 s
    x = 0.1 * np.sin(2 * np.pi * t)
    short = movement_metrics(t, x, x)
    assert short.n_movements == 0
    assert all(
        v is None for k, v in short.to_json().items() if k not in ("duration_s", "n_movements")
    )

    t = np.arange(2000) / FS
    target = 0.1 * np.sin(2 * np.pi * 0.25 * t)
    still = movement_metrics(t, np.full_like(t, 0.02), target)
    assert still.sparc is None and still.ldlj is None and still.n_movements == 0
    assert still.movement_time_s == 0.0 and still.peaks_per_s == 0.0
    assert still.path_length_ratio == 0.0
    both_still = movement_metrics(t, np.zeros_like(t), np.zeros_like(t))
    assert both_still.path_length_ratio is None
    for m in (short, still, both_still):
        json.dumps(m.to_json(), allow_nan=False)  # raises on NaN or inf


def test_to_json_has_every_field() -> None:
    x = back_and_forth(6)[:600]
    m = movement_metrics(np.arange(600) / FS, x, x)
    d = m.to_json()
    assert set(d) == {f for f in MovementMetrics.__dataclass_fields__}
    assert d["n_movements"] == 4 and d["sparc"] == m.sparc
    json.dumps(d, allow_nan=False)


def test_dropped_frames_are_bridged_and_a_wrong_rate_is_refused() -> None:
    x = back_and_forth(6)[:600]
    t = np.arange(600) / FS
    keep = np.ones(600, dtype=bool)
    keep[[150, 151, 333, 420]] = False  # lost network frames
    full = movement_metrics(t, x, x)
    gappy = movement_metrics(t[keep], x[keep], x[keep])
    assert gappy.duration_s == pytest.approx(full.duration_s)
    assert gappy.n_movements == full.n_movements
    assert gappy.path_length_ratio == pytest.approx(1.0)
    assert gappy.ldlj == pytest.approx(full.ldlj, abs=0.1)
    with pytest.raises(ValueError, match="not fs"):
        movement_metrics(np.arange(600) / 1000.0, x, x, fs=100.0)
    with pytest.raises(ValueError):
        movement_metrics(t, x, x[:-1])


def _peaks_by_the_definition(s: list[float], min_prominence: float) -> list[int]:
    """The docstring's definition of a speed peak, walked sample by sample (an independent
    reference for :func:`speed_peak_indices`, which hands the work to scipy)."""
    peaks = []
    i = 1
    while i < len(s) - 1:
        j = i
        while j + 1 < len(s) and s[j + 1] == s[i]:
            j += 1  # the plateau i..j
        if j < len(s) - 1 and s[i - 1] < s[i] > s[j + 1]:
            h = s[i]
            a = i
            while a > 0 and s[a - 1] <= h:
                a -= 1
            b = j
            while b < len(s) - 1 and s[b + 1] <= h:
                b += 1
            base = max(min(s[a : i + 1]), min(s[j : b + 1]))
            if h - base >= min_prominence:
                peaks.append((i + j) // 2)
        i = j + 1
    return peaks


@settings(max_examples=300, deadline=None)
@given(
    st.lists(st.sampled_from([0.0, 0.1, 0.2, 0.25, 0.3, 0.5, 0.6, 1.0]), min_size=0, max_size=60),
    st.sampled_from([0.0, 0.05, 0.1, 0.2, 0.5]),
)
def test_speed_peaks_follow_the_stated_definition(s: list[float], prom: float) -> None:
    # Few distinct levels, so plateaus, equal neighbours and ties of bases are common.
    assert list(speed_peak_indices(s, prom)) == _peaks_by_the_definition(s, prom)
