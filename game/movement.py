"""Clinical movement-quality metrics of one user's handle in one trial (issue 14, item 5).

Computed from the 100 Hz log (handle position x(t) and target x(t), metres), with the same code
for headless and networked trials. Definitions:

- *speed profile* — |dx/dt|: central differences of x (``np.gradient``), the velocity low-passed
  by a zero-phase Gaussian kernel with its −3 dB point at :data:`SPEED_CUTOFF_HZ`, then rectified.
  Why 10 Hz: voluntary arm movement lies below it (it is also the upper limit SPARC analyses, its
  ``fc``), while LDLJ differentiates the speed twice and so amplifies what lies above by (2πf)²:
  encoder steps, network-frame jitter. Why Gaussian: zero phase (no lag, so reversals stay where
  the hand turned) and no overshoot (a Butterworth rings at the sharp cusp of a reversal and
  would add speed peaks that are not there). The *velocity* is filtered, not the speed, so the
  speed still reaches 0 where the hand turns. Measured on the default multi-sine target (seed 1,
  20 s) as the hand: the 3.8 µm encoder steps alone take the median LDLJ from −4.04 to −6.20
  unfiltered, −4.13 filtered; SPARC stays −1.548 either way, and the speed peaks per second (0.70)
  survive even 0.1 mm of white position noise filtered (13.7/s unfiltered). LDLJ stays
  noise-sensitive (20 µm of white noise: −7.4 filtered), so compare it only between recordings of
  one kind of device; SPARC is the robust one (as Balasubramanian et al. 2015 report).
- *SPARC* and *LDLJ* — ported from the reference implementation by Balasubramanian,
  siva82kb/SPARC ``scripts/smoothness.py`` (``sparc``, ``dimensionless_jerk2``,
  ``log_dimensionless_jerk2``), same defaults. Both are defined for *one discrete movement* that
  starts and ends at rest; both are negative, and higher (closer to 0) is smoother.
- *per-trial SPARC/LDLJ* — a trial is 20 s of continuous tracking, not one reach. In 1-DOF a
  movement from rest to rest is the stretch between two reversals of the hand: there the speed is
  0, as the reference assumes at a movement's ends. The trial is cut at the hand's turning points
  (:func:`game.metrics.turning_points`, which confirms a turn once the hand has come back
  :data:`~game.metrics.REVERSAL_MIN_EXCURSION_M` = 5 mm, so encoder steps and tremor do not cut
  it). The hand turns between two samples, so an end sample whose velocity already points the
  next way is trimmed off (left in, it makes a V in |v| that dominates the LDLJ). Hesitations and
  corrections within a stroke stay inside its segment and lower its score.
  Only complete segments count (the stretches before the first and after the last turn are cut
  by the trial window, not by the hand), and only those at least :data:`MIN_MOVEMENT_S` long
  whose peak speed reaches :data:`MOVING_SPEED_M_S`. The trial's value is the median over its
  movements (one odd stroke does not move it).
- *movement time* — time with speed > :data:`MOVING_SPEED_M_S` = 1 cm/s. Absolute, not the
  discrete-reach convention of 5 % of peak speed: in continuous tracking a relative threshold
  would make the figure hang on the trial's single fastest instant, and an absolute one compares
  across trials and users. 1 cm/s is far above the speed noise of the 3.8 µm encoder after the
  10 Hz low-pass (≲ 1 mm/s) and an order below the target's typical speed.
- *speed peaks per second* — local maxima of the speed with a prominence (scipy's definition:
  height above the higher of the two lowest points reached before a higher sample on either side)
  of at least :data:`PEAK_MIN_PROMINENCE_M_S` = 1 cm/s: a sub-movement must add a speed bump the
  size of the movement threshold; ripple from tremor and quantisation is smaller. Every stroke
  has at least one peak (the speed is 0 at each reversal), so smooth tracking of a sine of
  frequency f gives 2f peaks/s; more peaks per second = more sub-movements = less smooth.
- *path-length ratio* — Σ|Δx_hand| / Σ|Δx_target| on the logged positions: 1.0 = no excess
  motion; each extra back-and-forth of amplitude a adds 2a to the numerator.

Nothing here cuts a warm-up: the caller passes the samples it analyses (e.g. those of
:func:`game.trial_metrics.analysed`). A value that cannot be computed is None, never NaN.
"""

from __future__ import annotations

import contextlib
import itertools
import math
from dataclasses import asdict, dataclass
from typing import Final, Literal

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy.signal import find_peaks  # type: ignore[import-untyped]

from game.metrics import REVERSAL_MIN_EXCURSION_M, FloatArray, turning_points

#: −3 dB frequency of the low-pass applied to the velocity before it is rectified (Hz).
SPEED_CUTOFF_HZ: Final = 10.0
#: The hand "moves" above this speed (m/s); also the least peak speed of a counted movement.
MOVING_SPEED_M_S: Final = 0.01
#: Least prominence of a speed peak that counts as a sub-movement (m/s).
PEAK_MIN_PROMINENCE_M_S: Final = 0.01
#: Shortest stretch between two reversals scored as a movement (s).
MIN_MOVEMENT_S: Final = 0.2
#: Shortest trial whose metrics are computed at all (s).
MIN_TRIAL_S: Final = 1.0

#: Velocities this small are rounding noise, not a direction (one encoder count per 10 ms is
#: 4e-4 m/s).
_ZERO_SPEED_M_S: Final = 1e-9

DataType = Literal["speed", "accl", "jerk"]


# --------------------------------------------------------------------------------------------------
# The reference smoothness measures (one discrete movement)


def sparc(
    movement: ArrayLike,
    fs: float,
    padlevel: int = 4,
    fc: float = 10.0,
    amp_th: float = 0.05,
) -> float:
    """Spectral arc length (SPARC) of one movement's speed profile.

    Port of ``sparc`` in siva82kb/SPARC ``scripts/smoothness.py`` (Balasubramanian et al. 2015,
    "On the analysis of movement smoothness", J NeuroEng Rehabil 12:112), same defaults; it returns
    the arc length only, not the spectra. Steps: zero-pad to 2^(⌈log2 n⌉ + padlevel) points;
    magnitude spectrum normalised to its maximum; keep f ≤ fc, then the span from the first to the
    last bin with magnitude ≥ amp_th; arc length of that curve with frequency normalised to the
    span, negated.

    Raises ValueError where the reference would return NaN: an empty or all-zero profile, or a
    spectrum with a single bin above ``amp_th``.
    """
    v = np.asarray(movement, dtype=np.float64)
    if v.size == 0 or not np.any(v):
        raise ValueError("SPARC needs a non-empty, non-zero speed profile")
    nfft = int(2 ** (math.ceil(math.log2(v.size)) + padlevel))
    f = np.arange(nfft) * (fs / nfft)  # reference: np.arange(0, fs, fs/nfft), the same bins
    mag = np.abs(np.fft.fft(v, nfft))
    mag = mag / mag.max()
    # Low-pass selection: bins up to fc (keeps high-frequency noise out of the threshold step).
    band = f <= fc
    f_sel, m_sel = f[band], mag[band]
    # Adaptive cut-off: from the first to the last bin at or above the amplitude threshold.
    above = np.nonzero(m_sel >= amp_th)[0]
    if above.size == 0 or above[-1] == above[0]:
        raise ValueError("SPARC needs at least two spectral bins above amp_th within fc")
    f_sel = f_sel[above[0] : above[-1] + 1]
    m_sel = m_sel[above[0] : above[-1] + 1]
    df = np.diff(f_sel) / (f_sel[-1] - f_sel[0])
    return float(-np.sum(np.sqrt(df**2 + np.diff(m_sel) ** 2)))


def dimensionless_jerk(movement: ArrayLike, fs: float, data_type: DataType = "speed") -> float:
    """Dimensionless jerk of one movement (negative; closer to 0 is smoother).

    Port of ``dimensionless_jerk2`` in siva82kb/SPARC ``scripts/smoothness.py``:
    DJ = −(T^p / v_peak²) · Σ jerk² · dt, with T = n·dt (the reference's duration), v_peak the
    largest |sample| of the input, and jerk the 2nd difference of a speed profile (p = 3), the 1st
    difference of an acceleration profile (p = 1) or the profile itself (p = −1).
    """
    scale_power = {"speed": 3, "accl": 1, "jerk": -1}
    if data_type not in scale_power:
        raise ValueError("data_type must be 'speed', 'accl' or 'jerk'")
    m = np.asarray(movement, dtype=np.float64)
    min_len = {"speed": 3, "accl": 2, "jerk": 1}[data_type]
    if m.size < min_len or not np.any(m):
        raise ValueError(f"dimensionless jerk needs ≥ {min_len} samples, not all zero")
    dt = 1.0 / fs
    peak = float(np.max(np.abs(m)))
    duration = m.size * dt
    scale = duration ** scale_power[data_type] / peak**2
    if data_type == "speed":
        jerk = np.diff(m, 2) / dt**2
    elif data_type == "accl":
        jerk = np.diff(m, 1) / dt
    else:
        jerk = m
    return float(-scale * np.sum(jerk**2) * dt)


def log_dimensionless_jerk(movement: ArrayLike, fs: float, data_type: DataType = "speed") -> float:
    """Log dimensionless jerk, LDLJ = −ln|DJ| (port of ``log_dimensionless_jerk2``, same file).

    The reference's sign convention: DJ < 0 and LDLJ = −ln|DJ|, so both are negative for real
    movements and higher is smoother (−5.81636 for v = exp(−5t²), t ∈ [−1, 1) at 100 Hz).
    Raises ValueError on a profile with no jerk at all (|DJ| = 0, where the log is infinite).
    """
    dj = dimensionless_jerk(movement, fs, data_type)
    if dj == 0.0:
        raise ValueError("a profile without jerk has no finite LDLJ")
    return -math.log(abs(dj))


# --------------------------------------------------------------------------------------------------
# Speed and its derived measures


def _gaussian_lowpass(v: FloatArray, fs: float, cutoff_hz: float) -> FloatArray:
    """Zero-phase Gaussian smoothing whose gain is 1/√2 at ``cutoff_hz``.

    A Gaussian of standard deviation σ has gain exp(−2π²σ²f²); setting it to 1/√2 at f_c gives
    σ = √(ln 2) / (2π f_c). The kernel spans ±4σ; the ends are padded with the edge value.
    """
    sigma = math.sqrt(math.log(2.0)) / (2.0 * math.pi * cutoff_hz) * fs  # in samples
    half = max(1, math.ceil(4.0 * sigma))
    k = np.arange(-half, half + 1, dtype=np.float64)
    kernel = np.exp(-0.5 * (k / sigma) ** 2)
    kernel /= kernel.sum()
    padded = np.pad(v, half, mode="edge")
    return np.convolve(padded, kernel, mode="valid")


def velocity_profile(
    x: ArrayLike, fs: float, cutoff_hz: float | None = SPEED_CUTOFF_HZ
) -> FloatArray:
    """dx/dt (m/s) of positions ``x`` (m) sampled at ``fs`` (Hz).

    Central differences (one-sided at the ends); with ``cutoff_hz``, low-passed by a zero-phase
    Gaussian with −3 dB at ``cutoff_hz``; None: no filter.
    """
    xa = np.asarray(x, dtype=np.float64)
    if xa.size < 2:
        raise ValueError("a velocity needs at least two positions")
    v = np.gradient(xa) * fs
    if cutoff_hz is not None:
        v = _gaussian_lowpass(v, fs, cutoff_hz)
    return v


def speed_profile(x: ArrayLike, fs: float, cutoff_hz: float | None = SPEED_CUTOFF_HZ) -> FloatArray:
    """|dx/dt| (m/s): :func:`velocity_profile`, filtered (if at all) *before* it is rectified."""
    return np.abs(velocity_profile(x, fs, cutoff_hz))


def speed_peak_indices(
    speed: ArrayLike, min_prominence_m_s: float = PEAK_MIN_PROMINENCE_M_S
) -> NDArray[np.intp]:
    """Indices of the local maxima of ``speed`` whose prominence is ≥ ``min_prominence_m_s``.

    A flat top counts once (at its middle); the first and last samples are never peaks.
    Prominence as in scipy.signal.peak_prominences: from the peak, go each way until a strictly
    higher sample (or the end); the lowest value on each side is that side's base; the prominence
    is the peak's height above the higher base.
    """
    s = np.asarray(speed, dtype=np.float64)
    if s.size < 3:
        return np.zeros(0, dtype=np.intp)
    # scipy's find_peaks is exactly this definition (its plateaus: the middle sample, rounded
    # down; its prominence: peak_prominences with no window), in C: a 30-s trial of three users
    # at 10 peaks a second took 70 ms in a Python loop, on the server's event loop at every
    # trial's end (design §6.7).
    peaks, _ = find_peaks(s, prominence=min_prominence_m_s)
    return np.asarray(peaks, dtype=np.intp)


def peak_count(
    speed: ArrayLike, fs: float, min_prominence_m_s: float = PEAK_MIN_PROMINENCE_M_S
) -> float:
    """Speed peaks (sub-movements) *per second* of the profile: fewer is smoother.

    Peaks as in :func:`speed_peak_indices`; the duration is n/fs.
    """
    s = np.asarray(speed, dtype=np.float64)
    if s.size == 0:
        raise ValueError("an empty speed profile has no duration")
    return float(speed_peak_indices(s, min_prominence_m_s).size * fs / s.size)


def movement_time_s(speed: ArrayLike, fs: float, threshold_m_s: float = MOVING_SPEED_M_S) -> float:
    """Time (s) the speed is above ``threshold_m_s``: each such sample counts 1/fs."""
    s = np.asarray(speed, dtype=np.float64)
    return float(np.count_nonzero(s > threshold_m_s) / fs)


def path_length_ratio(x: ArrayLike, target: ArrayLike) -> float | None:
    """Path length of the hand over that of the target (Σ|Δx|); None if the target never moves."""
    xa = np.asarray(x, dtype=np.float64)
    ta = np.asarray(target, dtype=np.float64)
    if xa.shape != ta.shape:
        raise ValueError("hand and target must have the same samples")
    target_path = float(np.sum(np.abs(np.diff(ta))))
    if target_path <= 0.0:
        return None
    return float(np.sum(np.abs(np.diff(xa)))) / target_path


# --------------------------------------------------------------------------------------------------
# Continuous trials: movements between reversals


def movement_segments(
    x: ArrayLike,
    velocity: ArrayLike,
    fs: float,
    *,
    min_excursion_m: float = REVERSAL_MIN_EXCURSION_M,
    min_duration_s: float = MIN_MOVEMENT_S,
    min_peak_speed_m_s: float = MOVING_SPEED_M_S,
) -> list[tuple[int, int]]:
    """The scored movements of a trial, as inclusive sample ranges (first, last).

    Each runs from one turning point of the hand to the next (:func:`game.metrics.turning_points`
    with ``min_excursion_m``); the stretches before the first turn and after the last are not
    movements (the trial window cut them). The hand turns between two samples, so the extreme
    sample's velocity may already point the other way: end samples whose ``velocity`` opposes the
    movement's direction belong to the neighbouring movement and are trimmed (left in, |v| would
    make a V at the movement's end, whose 2nd difference dominates the LDLJ). Kept: at least
    ``min_duration_s`` long and a peak speed of at least ``min_peak_speed_m_s``.
    """
    xa = np.asarray(x, dtype=np.float64)
    v = np.asarray(velocity, dtype=np.float64)
    if v.shape != xa.shape:
        raise ValueError("positions and velocities must have the same samples")
    turns = turning_points(xa, min_excursion_m)
    out: list[tuple[int, int]] = []
    for a, b in itertools.pairwise(turns):
        direction = 1.0 if xa[b] > xa[a] else -1.0
        while a < b and v[a] * direction < -_ZERO_SPEED_M_S:
            a += 1
        while b > a and v[b] * direction < -_ZERO_SPEED_M_S:
            b -= 1
        peak = float(np.max(np.abs(v[a : b + 1])))
        if (b - a) / fs >= min_duration_s and peak >= min_peak_speed_m_s:
            out.append((a, b))
    return out


def _median_or_none(values: list[float]) -> float | None:
    return float(np.median(values)) if values else None


def segmented_smoothness(
    speed: ArrayLike, segments: list[tuple[int, int]], fs: float
) -> tuple[float | None, float | None]:
    """(median SPARC, median LDLJ) over the movements ``segments`` of ``speed``; None if none
    could be scored."""
    s = np.asarray(speed, dtype=np.float64)
    sparcs: list[float] = []
    ldljs: list[float] = []
    for a, b in segments:
        seg = s[a : b + 1]
        # A movement a measure cannot score (see its ValueError) is left out of that median.
        with contextlib.suppress(ValueError):
            sparcs.append(sparc(seg, fs))
        with contextlib.suppress(ValueError):
            ldljs.append(log_dimensionless_jerk(seg, fs, "speed"))
    return _median_or_none(sparcs), _median_or_none(ldljs)


@dataclass(frozen=True)
class MovementMetrics:
    """One user's movement quality in one trial; None where not computable (never NaN)."""

    #: The time analysed (s): n/fs of the uniform series.
    duration_s: float
    peak_speed_m_s: float | None
    movement_time_s: float | None
    #: Speed peaks (sub-movements) per second.
    peaks_per_s: float | None
    path_length_ratio: float | None
    #: Median over the trial's movements (between reversals) of SPARC and of LDLJ.
    sparc: float | None
    ldlj: float | None
    #: How many movements the medians are over.
    n_movements: int

    def to_json(self) -> dict[str, float | int | None]:
        return asdict(self)


def _uniform(
    t_s: FloatArray, x: FloatArray, target: FloatArray, fs: float
) -> tuple[FloatArray, FloatArray]:
    """``x`` and ``target`` on a uniform grid at ``fs``: as logged, or with the gaps of dropped
    frames (a step over 1.5/fs) bridged by linear interpolation."""
    if not (t_s.shape == x.shape == target.shape) or t_s.ndim != 1:
        raise ValueError("t_s, x_m and target_m must be 1-D and of one length")
    if t_s.size < 2:
        return x, target
    steps = np.diff(t_s)
    if np.any(steps <= 0.0):
        raise ValueError("t_s must increase strictly")
    step = float(np.median(steps))
    if abs(step * fs - 1.0) > 0.01:
        raise ValueError(f"t_s is sampled at {1.0 / step:.1f} Hz, not fs = {fs} Hz")
    if float(steps.max()) <= 1.5 / fs:
        return x, target
    grid = t_s[0] + np.arange(math.floor((t_s[-1] - t_s[0]) * fs + 1e-9) + 1) / fs
    return np.interp(grid, t_s, x), np.interp(grid, t_s, target)


def movement_metrics(
    t_s: ArrayLike, x_m: ArrayLike, target_m: ArrayLike, fs: float = 100.0
) -> MovementMetrics:
    """Movement metrics of a hand ``x_m`` tracking ``target_m`` (m) at times ``t_s`` (s, ~1/fs).

    ``t_s`` must step by 1/fs (± 1 %, else ValueError); a dropped frame (a step over 1.5/fs) is
    bridged by linear interpolation onto the uniform grid, as SPARC and the differences need.
    Too short a trial (< :data:`MIN_TRIAL_S`): every metric None. A motionless hand (peak speed
    below :data:`MOVING_SPEED_M_S`): no movements, so SPARC and LDLJ are None, while movement
    time and peaks per second are 0. A motionless target: path-length ratio None.
    """
    x, target = _uniform(
        np.asarray(t_s, dtype=np.float64),
        np.asarray(x_m, dtype=np.float64),
        np.asarray(target_m, dtype=np.float64),
        fs,
    )
    duration = x.size / fs
    if duration < MIN_TRIAL_S or x.size < 3:
        return MovementMetrics(duration, None, None, None, None, None, None, 0)
    velocity = velocity_profile(x, fs)
    speed = np.abs(velocity)
    segments = movement_segments(x, velocity, fs)
    sparc_median, ldlj_median = segmented_smoothness(speed, segments, fs)
    n_scored = len(segments) if sparc_median is not None or ldlj_median is not None else 0
    return MovementMetrics(
        duration_s=duration,
        peak_speed_m_s=float(speed.max()),
        movement_time_s=movement_time_s(speed, fs),
        peaks_per_s=peak_count(speed, fs),
        path_length_ratio=path_length_ratio(x, target),
        sparc=sparc_median,
        ldlj=ldlj_median,
        n_movements=n_scored,
    )
