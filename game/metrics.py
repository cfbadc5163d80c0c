"""Trial metrics (paper: Results; Table S2–S3), computed from logged arrays.

All inputs are numpy arrays on one time base; all outputs are plain floats in the units their
names say. Definitions used by the benchmarks (and restated in the README):

- *tracking MAE* — mean |x_box − x_target| over the analysed samples, in cm.
- *applied force* of user i — mean |F_h,i| of the handle force sensor, in N.
- *resultant force* — mean |Σ_i F_h,i|, in N.
- *normalised effort* of user i — mean |F_h,i| divided by the fair share R/n of the task
  resistance: 1.0 when n users split the load evenly; above 1 when they also push against
  each other.
- *steady samples* — where the box slides at a steady speed: |v| ≥ ``STEADY_SPEED_M_S`` (the
  friction law saturates, tanh(v/v_ε) ≈ 1) and |a| ≤ ``STEADY_ACCEL_M_S2`` (50-ms mean). There
  the force the task requires is the target resistance R to within M·a_max, and it averages to R.
  Without the acceleration bound the rectified inertial forces (|R + M·a| > R + M·a whenever
  M·|a| > R, common at 4 N) and the hands' lead over the box bias the measure by several %.
- *force error vs target* — |mean steady |Σ F_h| − R| / R, in %.
- *force error vs solo* — |F̄_n − F̄_1| / F̄_1, in %, for the same people and resistance.
- *remote-copy position error* — mean |x̂_p,ji − x_p,jj| over ordered pairs, in mm.
- *reversal overshoot* — at each turning point of the true remote proxy, how far the copy went
  beyond the true motion's running extreme in the old direction within ``OVERSHOOT_WINDOW_S``;
  mean over turns, in mm.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

FloatArray = NDArray[np.float64]

#: Box speed above which the task resistance is fully developed (≈ 10 v_ε).
STEADY_SPEED_M_S = 0.05
#: Largest box acceleration of a "steady" sample, and the window it is averaged over.
STEADY_ACCEL_M_S2 = 0.5
STEADY_ACCEL_WINDOW_S = 0.05
#: A turning point counts once the motion has come back this far from its extreme.
REVERSAL_MIN_EXCURSION_M = 0.005
OVERSHOOT_WINDOW_S = 0.3


def tracking_mae_cm(box_x: FloatArray, target_x: FloatArray) -> float:
    return float(np.mean(np.abs(box_x - target_x)) * 100.0)


def applied_force_n(handle_force: FloatArray) -> list[float]:
    """Per-user mean |F_h|; ``handle_force`` has shape (samples, users)."""
    return [float(v) for v in np.mean(np.abs(handle_force), axis=0)]


def resultant_force_n(handle_force: FloatArray) -> float:
    return float(np.mean(np.abs(np.sum(handle_force, axis=1))))


def normalised_effort(applied: list[float], resistance_n: float) -> list[float]:
    share = resistance_n / len(applied)
    return [a / share for a in applied]


def steady_mask(
    box_v: FloatArray,
    dt_s: float,
    speed_m_s: float = STEADY_SPEED_M_S,
    accel_m_s2: float = STEADY_ACCEL_M_S2,
    window_s: float = STEADY_ACCEL_WINDOW_S,
) -> NDArray[np.bool_]:
    """Samples of steady sliding: fast enough for full friction, and not accelerating."""
    # The window no longer than the signal: np.convolve's "same" is max(len) long, so a trial
    # stopped in its first samples would get a mask longer than its samples.
    n = max(1, min(round(window_s / dt_s), len(box_v)))
    accel = np.gradient(box_v, dt_s) if len(box_v) > 1 else np.zeros_like(box_v)
    accel = np.convolve(accel, np.ones(n) / n, mode="same")
    mask: NDArray[np.bool_] = (np.abs(box_v) >= speed_m_s) & (np.abs(accel) <= accel_m_s2)
    return mask


def force_error_pct(measured_n: float, reference_n: float) -> float:
    if reference_n == 0.0:
        raise ValueError("force error needs a non-zero reference")
    return abs(measured_n - reference_n) / abs(reference_n) * 100.0


def copy_error_mm(copy_x: FloatArray, true_x: FloatArray) -> float:
    ok = np.isfinite(copy_x)
    if not ok.any():
        return float("nan")
    return float(np.mean(np.abs(copy_x[ok] - true_x[ok])) * 1000.0)


def turning_points(x: FloatArray, min_excursion_m: float = REVERSAL_MIN_EXCURSION_M) -> list[int]:
    """Indices of the extremes of ``x`` where the motion reverses (a zig-zag filter).

    An extreme is confirmed once the signal has come back ``min_excursion_m`` from it, so encoder
    steps and small tremor are not counted as reversals. The start of the signal is not a turn.
    """
    points: list[int] = []
    if len(x) < 2:
        return points
    values = [float(v) for v in x]
    direction = 0  # +1 rising, −1 falling, 0 not yet known
    hi_i = lo_i = 0
    for i in range(1, len(values)):
        xi = values[i]
        if xi > values[hi_i]:
            hi_i = i
        if xi < values[lo_i]:
            lo_i = i
        if direction >= 0 and values[hi_i] - xi >= min_excursion_m:
            if direction == 1:
                points.append(hi_i)
            direction = -1
            lo_i = i
        elif direction <= 0 and xi - values[lo_i] >= min_excursion_m:
            if direction == -1:
                points.append(lo_i)
            direction = 1
            hi_i = i
    return points


def reversal_overshoot_mm(
    copy_x: FloatArray,
    true_x: FloatArray,
    dt_s: float,
    window_s: float = OVERSHOOT_WINDOW_S,
    turns: list[int] | None = None,
) -> float:
    """Mean overshoot of a remote copy beyond the true motion at its turning points.

    After each turn, for ``window_s``, the copy is compared with the farthest point the true
    motion has reached so far in the old direction (its running extreme since the turn): a
    lagging copy (NMP) never passes it, an extrapolating one (CVMP) runs past it — Fig. 3C.
    Using the running extreme rather than the turn value keeps a partner who turns, wobbles back
    and goes on further from counting as an overshoot of a copy that follows them exactly.
    """
    if turns is None:
        turns = turning_points(true_x)
    n = round(window_s / dt_s)
    values: list[float] = []
    previous = 0
    for i in turns:
        if i == 0:
            continue
        # A maximum lies above the motion that led to it since the previous turn.
        direction = 1.0 if true_x[i] >= float(np.mean(true_x[previous : i + 1])) else -1.0
        previous = i
        seg = direction * copy_x[i : i + n]
        reach = np.maximum.accumulate(direction * true_x[i : i + n])
        ok = np.isfinite(seg)
        if not ok.any():
            continue
        values.append(max(0.0, float(np.max(seg[ok] - reach[ok]))))
    if not values:
        return 0.0
    return float(np.mean(values) * 1000.0)


def slope_per_10ms(delays_ms: list[float], ratios: list[float]) -> float:
    """Least-squares slope of force ratio vs delay through (0, 1), per 10 ms (paper Fig. 3F)."""
    d = np.asarray(delays_ms, dtype=float) / 10.0
    r = np.asarray(ratios, dtype=float) - 1.0
    denom = float(np.dot(d, d))
    if denom == 0.0:
        return 0.0
    return float(np.dot(d, r) / denom)
