"""Inter-participant sEMG coherence: how much two partners' homologous muscles move together.

Fig. 2D of the paper ("Haptic interaction enhances physiological engagement and interpersonal
synchrony") plots the coherence between the two partners' sEMG, muscle by muscle, up to a few
hertz — the band of the tracked trajectory — and Fig. 2E compares its 1-3 Hz mean between Solo
and Co-op in eight upper-limb muscles. The signals that can be coherent across two people at
1-3 Hz are not the raw EMG (two independent motor-unit trains, 20-450 Hz, never phase-locked)
but its amplitude: how hard each muscle pulls as the hands follow the same trajectory. So the
EMG is first turned into an envelope (:func:`emg_envelope`: 20 Hz high-pass against motion
artefact, full-wave rectification, 10 Hz low-pass, resampling to 100 Hz) — rectification is
the standard preprocessing for low-frequency and inter-participant EMG coherence, since it
demodulates the carrier and leaves the common drive — and the envelopes' magnitude-squared
coherence (MSC) is estimated by Welch's method on non-overlapping Hann segments
(:func:`coherence`). Non-overlapping segments are independent, which is what the confidence
limit of :func:`significance_limit` (Halliday et al. 1995, MSC above ``1 - alpha**(1/(L-1))``
for L segments is significant at ``alpha``) assumes.

:func:`inter_participant` does the whole chain for two (n_samples, n_muscles) recordings that
are already on one clock; :func:`from_envelopes` starts from envelopes (the report aligns the
two partners' envelopes by their timestamps first).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from fractions import Fraction
from typing import Any

import numpy as np
import numpy.typing as npt
from scipy import signal  # type: ignore[import-untyped]

from physio.channels import COHERENCE_BAND_HZ, MUSCLES

FloatArray = npt.NDArray[np.float64]

#: The envelope's pipeline (see the module docstring): high-pass, low-pass (Hz), order.
HIGH_PASS_HZ = 20.0
LOW_PASS_HZ = 10.0
FILTER_ORDER = 4

#: The spectrum :func:`inter_participant` keeps: up to the envelope's low-pass edge (Fig. 2D).
SPECTRUM_TOP_HZ = LOW_PASS_HZ


def _as_columns(x: npt.ArrayLike, what: str) -> FloatArray:
    arr = np.asarray(x, dtype=np.float64)
    if arr.ndim == 1:
        arr = arr[:, np.newaxis]
    if arr.ndim != 2:
        raise ValueError(f"{what} must be (n_samples, n_channels); got shape {arr.shape}")
    if not np.all(np.isfinite(arr)):
        bad = int(np.count_nonzero(~np.isfinite(arr)))
        raise ValueError(f"{what} holds {bad} NaN or infinite samples; clean or cut them first")
    return arr


def emg_envelope(x: npt.ArrayLike, fs: float, *, out_fs: float = 100.0) -> FloatArray:
    """The amplitude envelope of raw sEMG ``x`` ((n_samples,) or (n_samples, n_channels)).

    4th-order Butterworth high-pass at 20 Hz, zero-phase (against motion artefact and the
    cable's low-frequency drift); full-wave rectification; 4th-order Butterworth low-pass at
    10 Hz, zero-phase; polyphase resampling to ``out_fs``. Output sample i is at time
    ``i / out_fs`` after input sample 0. A 1-D input gives a 1-D envelope.
    """
    one_d = np.ndim(x) == 1
    arr = _as_columns(x, "EMG")
    if not (math.isfinite(fs) and fs > 2 * HIGH_PASS_HZ):
        raise ValueError(
            f"an EMG sampling rate of {fs} Hz cannot carry its {HIGH_PASS_HZ:g} Hz high-pass; "
            "sEMG is sampled at hundreds of hertz or more"
        )
    if not (math.isfinite(out_fs) and 2 * LOW_PASS_HZ < out_fs <= fs):
        raise ValueError(
            f"the envelope rate must exceed {2 * LOW_PASS_HZ:g} Hz (twice its low-pass) and not "
            f"exceed the EMG's {fs:g} Hz; got {out_fs}"
        )
    if arr.shape[0] < fs:
        raise ValueError(
            f"EMG of {arr.shape[0]} samples is shorter than one second at {fs:g} Hz; the "
            "zero-phase filters need more"
        )
    high = signal.butter(FILTER_ORDER, HIGH_PASS_HZ, btype="highpass", fs=fs, output="sos")
    low = signal.butter(FILTER_ORDER, LOW_PASS_HZ, btype="lowpass", fs=fs, output="sos")
    env = signal.sosfiltfilt(low, np.abs(signal.sosfiltfilt(high, arr, axis=0)), axis=0)
    ratio = Fraction(out_fs / fs).limit_denominator(10_000)
    if ratio != 1:
        env = signal.resample_poly(env, ratio.numerator, ratio.denominator, axis=0)
    out = np.asarray(env, dtype=np.float64)
    return out[:, 0] if one_d else out


def coherence(
    a: npt.ArrayLike, b: npt.ArrayLike, fs: float, *, segment_s: float = 4.0
) -> tuple[FloatArray, FloatArray, int]:
    """Magnitude-squared coherence of each column of ``a`` with the same column of ``b``.

    :func:`scipy.signal.coherence` with Hann segments of ``segment_s`` and no overlap
    (``noverlap=0``), so the L segments are independent; each segment's mean is removed.
    Returns the frequencies (Hz), the MSC (n_freqs, n_columns; 1-D inputs give (n_freqs,))
    and L. A trailing part shorter than a segment is left out.
    """
    one_d = np.ndim(a) == 1 and np.ndim(b) == 1
    xa, xb = _as_columns(a, "the first signal"), _as_columns(b, "the second signal")
    if xa.shape != xb.shape:
        raise ValueError(
            f"the two signals must have the same shape (aligned samples); got {xa.shape} and "
            f"{xb.shape}"
        )
    if not (math.isfinite(fs) and fs > 0):
        raise ValueError(f"the sampling rate must be a positive number of hertz; got {fs}")
    nperseg = round(segment_s * fs) if math.isfinite(segment_s) else 0
    if nperseg < 2:
        raise ValueError(f"a coherence segment must hold at least 2 samples; got {segment_s} s")
    segments = xa.shape[0] // nperseg
    if segments < 2:
        raise ValueError(
            f"{xa.shape[0] / fs:.3g} s of signal holds {segments} segment(s) of {segment_s:g} s; "
            "coherence needs at least 2 (with 1 it is identically 1)"
        )
    with np.errstate(divide="ignore", invalid="ignore"):
        f, msc = signal.coherence(
            xa.T, xb.T, fs=fs, window="hann", nperseg=nperseg, noverlap=0, detrend="constant"
        )
    msc = np.asarray(msc, dtype=np.float64).T
    # A column with no variation (a dead electrode) gives 0/0; say so rather than emit NaN.
    if not np.all(np.isfinite(msc)):
        raise ValueError("a signal has no power at some frequency (a flat channel?)")
    return np.asarray(f, dtype=np.float64), (msc[:, 0] if one_d else msc), segments


def significance_limit(segments: int, alpha: float = 0.05) -> float:
    """The MSC a pair of independent signals exceeds with probability ``alpha``, given L
    independent segments: ``1 - alpha ** (1 / (L - 1))`` (Halliday et al. 1995)."""
    if int(segments) != segments or segments < 2:
        raise ValueError(f"the limit needs at least 2 independent segments; got {segments}")
    if not 0.0 < alpha < 1.0:
        raise ValueError(f"alpha must lie strictly between 0 and 1; got {alpha}")
    return float(1.0 - alpha ** (1.0 / (segments - 1)))


def band_mean(
    f: npt.ArrayLike, msc: npt.ArrayLike, band: tuple[float, float] = COHERENCE_BAND_HZ
) -> FloatArray:
    """Mean MSC over the bins with ``low <= f <= high`` (closed: "1-3 Hz" keeps both ends),
    per column; shape ``msc.shape[1:]`` (a 0-d array for a 1-D ``msc``)."""
    freqs = np.asarray(f, dtype=np.float64)
    values = np.asarray(msc, dtype=np.float64)
    if values.shape[:1] != freqs.shape:
        raise ValueError(
            f"the coherence has {values.shape[:1]} rows but there are {freqs.shape} frequencies"
        )
    low, high = band
    inside = (freqs >= low) & (freqs <= high)
    if not np.any(inside):
        raise ValueError(f"no frequency bin lies in {low:g}-{high:g} Hz; use longer segments")
    return np.asarray(values[inside].mean(axis=0), dtype=np.float64)


@dataclass(frozen=True)
class CoherenceResult:
    """Inter-participant coherence, muscle by muscle (``msc`` is (n_freqs, n_muscles))."""

    muscles: tuple[str, ...]
    f_hz: FloatArray
    msc: FloatArray
    band_hz: tuple[float, float]
    band_mean: dict[str, float]
    limit: float
    alpha: float
    segments: int
    segment_s: float

    def to_json(self) -> dict[str, Any]:
        return {
            "muscles": list(self.muscles),
            "f_hz": [float(v) for v in self.f_hz],
            "msc": {m: [float(v) for v in self.msc[:, k]] for k, m in enumerate(self.muscles)},
            "band_hz": list(self.band_hz),
            "band_mean": dict(self.band_mean),
            "limit": self.limit,
            "alpha": self.alpha,
            "segments": self.segments,
            "segment_s": self.segment_s,
        }


def from_envelopes(
    env_a: npt.ArrayLike,
    env_b: npt.ArrayLike,
    env_fs: float,
    muscles: Sequence[str] = MUSCLES,
    *,
    segment_s: float = 4.0,
    band: tuple[float, float] = COHERENCE_BAND_HZ,
    alpha: float = 0.05,
) -> CoherenceResult:
    """Coherence of two partners' envelopes, already sample-aligned (column k with column k)."""
    xa = _as_columns(env_a, "the first envelope")
    if xa.shape[1] != len(muscles):
        raise ValueError(f"the envelopes have {xa.shape[1]} columns for {len(muscles)} muscles")
    f, msc, segments = coherence(xa, env_b, env_fs, segment_s=segment_s)
    means = band_mean(f, msc, band)
    keep = f <= SPECTRUM_TOP_HZ
    return CoherenceResult(
        muscles=tuple(muscles),
        f_hz=f[keep],
        msc=np.ascontiguousarray(msc[keep]),
        band_hz=(float(band[0]), float(band[1])),
        band_mean={m: float(v) for m, v in zip(muscles, means, strict=True)},
        limit=significance_limit(segments, alpha),
        alpha=float(alpha),
        segments=segments,
        segment_s=float(segment_s),
    )


def inter_participant(
    emg_a: npt.ArrayLike,
    emg_b: npt.ArrayLike,
    fs: float,
    muscles: Sequence[str] = MUSCLES,
    *,
    segment_s: float = 4.0,
) -> CoherenceResult:
    """Coherence of homologous muscles of two partners: raw sEMG (n_samples, n_muscles) at
    ``fs`` on one clock → envelopes (:func:`emg_envelope`) → MSC up to 10 Hz, its 1-3 Hz mean
    per muscle (Fig. 2E), the α = 0.05 limit and L."""
    xa, xb = _as_columns(emg_a, "the first EMG"), _as_columns(emg_b, "the second EMG")
    if xa.shape != xb.shape:
        raise ValueError(
            f"the two EMG recordings must be aligned and the same shape; got {xa.shape} and "
            f"{xb.shape}"
        )
    out_fs = min(100.0, fs)
    return from_envelopes(
        emg_envelope(xa, fs, out_fs=out_fs),
        emg_envelope(xb, fs, out_fs=out_fs),
        out_fs,
        muscles,
        segment_s=segment_s,
    )
