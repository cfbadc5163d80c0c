"""The frontal EEG engagement index (EI), time-resolved over a trial.

The paper's Results ("Haptic interaction enhances physiological engagement and interpersonal
synchrony") define EI as the β/α power ratio (13-30 Hz / 8-13 Hz) at F3 and F4, and Fig. 2B
plots it against time in the trial, "normalized", with its 3-13 s mean in Fig. 2C (F3, F4 and
their bilateral average). This module computes exactly those three things from an EEG array:

- :func:`band_powers` — θ / α / β power per channel: Welch's method computed by MNE
  (:func:`mne.time_frequency.psd_array_welch`: Hamming segments of ``segment_s``, 50 % overlap,
  each segment's mean removed), integrated over each band of :data:`physio.channels.BANDS` as
  the sum of the PSD over the bins with ``low <= f < high`` times the frequency step
  (half-open bands, so a bin on a shared edge such as 13 Hz is counted once, in β).
- :func:`engagement_series` — EI in sliding windows (``window_s`` long, every ``step_s``),
  stamped with each window's centre in seconds after the trial's start.
- :func:`normalise` — one participant's trials divided by that participant's mean raw EI.
- :func:`span_mean` — the mean over the windows centred in a span (3-13 s by default), per
  channel and as the "F3+F4" bilateral average.

Two index formulas are offered. ``"beta/alpha"`` — the paper's definition, and the default —
and ``"beta/(alpha+theta)"``, the classic engagement index of Pope et al. (1995), which is the
one issue 18 names. They disagree; we follow the paper's Results and keep Pope's for
comparison with the older literature.

Normalisation is not stated in the paper. Its normalised values sit around 1 (Solo 0.93-0.94
< 1 < Co-op 1.06 at F3, F4 and F3+F4), which is what dividing each participant's EI by that
participant's own mean over all of their trials and windows gives; :func:`normalise` is that
reading, not a documented procedure.

Bad input — too short for one window, NaN / inf, F3 / F4 asked for but absent, a sampling rate
below twice the β band's top (30 Hz), a flat channel with no power to divide by — raises
:class:`ValueError` with a sentence, so no NaN or inf reaches a report.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, replace
from typing import Any, Literal

import mne
import numpy as np
import numpy.typing as npt

from physio.channels import BANDS, ENGAGEMENT_CHANNELS, TASK_SPAN_S

FloatArray = npt.NDArray[np.float64]
Formula = Literal["beta/alpha", "beta/(alpha+theta)"]

#: The paper's EI (Results: β/α at F3 and F4) first; Pope et al. (1995) second.
FORMULAS: tuple[str, ...] = ("beta/alpha", "beta/(alpha+theta)")

#: The key :func:`span_mean` gives the bilateral average under (Fig. 2B, C "F3+F4").
BILATERAL = "F3+F4"

#: The highest band edge: the sampling rate must be at least twice it (Nyquist).
_TOP_HZ = max(high for _, high in BANDS.values())


@dataclass(frozen=True)
class EngagementSeries:
    """EI per sliding window and channel of one trial.

    ``times_s`` are window centres in seconds after the trial's start; ``ei`` is
    (n_windows, n_channels) in the order of ``channels``. ``normalised`` says whether ``ei``
    has been divided by a mean (:func:`normalise`), and ``normaliser`` holds that mean per
    channel (all ones for a raw series), so ``ei * normaliser`` is always the raw index.
    """

    channels: tuple[str, ...]
    times_s: FloatArray
    ei: FloatArray
    formula: str
    window_s: float
    step_s: float
    normalised: bool = False
    normaliser: tuple[float, ...] = ()

    def channel(self, name: str) -> FloatArray:
        """One channel's EI over the windows."""
        if name not in self.channels:
            raise ValueError(f"channel {name!r} is not in this series ({', '.join(self.channels)})")
        return self.ei[:, self.channels.index(name)]

    def to_json(self) -> dict[str, Any]:
        return {
            "channels": list(self.channels),
            "times_s": [float(t) for t in self.times_s],
            "ei": {ch: [float(v) for v in self.ei[:, k]] for k, ch in enumerate(self.channels)},
            "formula": self.formula,
            "window_s": self.window_s,
            "step_s": self.step_s,
            "normalised": self.normalised,
            "normaliser": {
                ch: float(v) for ch, v in zip(self.channels, self._normaliser(), strict=True)
            },
        }

    def _normaliser(self) -> tuple[float, ...]:
        return self.normaliser if self.normaliser else (1.0,) * len(self.channels)


def _check_fs(fs: float) -> None:
    if not (math.isfinite(fs) and fs >= 2 * _TOP_HZ):
        raise ValueError(
            f"the sampling rate {fs} Hz is below {2 * _TOP_HZ:g} Hz, twice the top of the β band "
            f"({_TOP_HZ:g} Hz), so β power cannot be measured"
        )


def _as_samples_by_channels(x: npt.ArrayLike) -> FloatArray:
    arr = np.asarray(x, dtype=np.float64)
    if arr.ndim == 1:
        arr = arr[:, np.newaxis]
    if arr.ndim != 2:
        raise ValueError(f"EEG must be (n_samples, n_channels); got an array of shape {arr.shape}")
    if not np.all(np.isfinite(arr)):
        bad = int(np.count_nonzero(~np.isfinite(arr)))
        raise ValueError(f"EEG holds {bad} NaN or infinite samples; clean or cut them first")
    return arr


def _band_powers_batch(windows: FloatArray, fs: float, n_seg: int) -> dict[str, FloatArray]:
    """Band powers of ``windows`` (..., n_times): Welch by MNE, summed over [low, high) × df."""
    psd, freqs = mne.time_frequency.psd_array_welch(
        windows,
        fs,
        fmin=0.0,
        fmax=np.inf,
        n_fft=n_seg,
        n_per_seg=n_seg,
        n_overlap=n_seg // 2,
        window="hamming",
        remove_dc=True,
        average="mean",
        verbose=False,
    )
    df = float(freqs[1] - freqs[0])
    out: dict[str, FloatArray] = {}
    for band, (low, high) in BANDS.items():
        in_band = (freqs >= low) & (freqs < high)
        if not np.any(in_band):
            raise ValueError(
                f"the {band} band ({low:g}-{high:g} Hz) holds no frequency bin at a "
                f"{df:g} Hz resolution; use longer segments"
            )
        out[band] = np.asarray(psd[..., in_band].sum(axis=-1) * df, dtype=np.float64)
    return out


def _segment_samples(segment_s: float, fs: float) -> int:
    n_seg = round(segment_s * fs)
    # θ (4-8 Hz) needs bins narrower than its 4 Hz width: at least 0.5 s segments.
    if not (math.isfinite(segment_s) and segment_s >= 0.5) or n_seg < 2:
        raise ValueError(f"the Welch segment must be at least 0.5 s long; got {segment_s} s")
    return n_seg


def band_powers(x: npt.ArrayLike, fs: float, *, segment_s: float = 1.0) -> dict[str, FloatArray]:
    """θ, α and β power (µV²) per channel of ``x`` (n_samples, n_channels) at ``fs`` Hz.

    Welch's method by MNE over the whole of ``x`` (Hamming segments of ``segment_s``, 50 %
    overlap), integrated over each band of :data:`~physio.channels.BANDS` as
    ``sum(PSD[low <= f < high]) * df``.
    """
    _check_fs(fs)
    arr = _as_samples_by_channels(x)
    n_seg = _segment_samples(segment_s, fs)
    if arr.shape[0] < n_seg:
        raise ValueError(
            f"EEG of {arr.shape[0]} samples is shorter than one {segment_s:g} s Welch segment "
            f"({n_seg} samples at {fs:g} Hz)"
        )
    return _band_powers_batch(np.ascontiguousarray(arr.T), fs, n_seg)


def index(powers: dict[str, FloatArray], formula: Formula = "beta/alpha") -> FloatArray:
    """EI from band powers: β/α (the paper's Results) or β/(α+θ) (Pope et al. 1995)."""
    if formula == "beta/alpha":
        denominator = powers["alpha"]
    elif formula == "beta/(alpha+theta)":
        denominator = powers["alpha"] + powers["theta"]
    else:
        raise ValueError(f"unknown engagement formula {formula!r}; use one of {FORMULAS}")
    if not np.all(denominator > 0):
        raise ValueError(
            "a channel has no power in the index's denominator band (a flat or disconnected "
            "electrode?), so the engagement index is undefined"
        )
    return np.asarray(powers["beta"] / denominator, dtype=np.float64)


def _picks(channels: Sequence[str], picks: Sequence[str] | None) -> list[int]:
    if picks is None:
        return list(range(len(channels)))
    missing = [ch for ch in picks if ch not in channels]
    if missing:
        raise ValueError(
            f"the EEG has no {' or '.join(missing)} channel (it has "
            f"{', '.join(channels) or 'none'}); the engagement index is read at {', '.join(picks)}"
        )
    return [list(channels).index(ch) for ch in picks]


def engagement_series(
    x: npt.ArrayLike,
    fs: float,
    *,
    t0_s: float,
    window_s: float = 2.0,
    step_s: float = 0.5,
    formula: Formula = "beta/alpha",
    channels: Sequence[str] = ENGAGEMENT_CHANNELS,
    picks: Sequence[str] | None = ENGAGEMENT_CHANNELS,
    segment_s: float = 1.0,
) -> EngagementSeries:
    """Raw EI of ``x`` (n_samples, n_channels, µV) in sliding windows.

    ``t0_s`` is the time of sample 0 relative to the trial's start; ``channels`` labels the
    columns of ``x`` and ``picks`` chooses the ones to compute (F3 and F4 by default, the
    paper's; ``None`` for all). Window k spans samples ``[k*step, k*step + window)`` and is
    stamped with the centre of that span, ``t0_s + (k*step + window/2) / fs``. Inside each
    window the band powers are Welch estimates (:func:`band_powers`) over ``segment_s``
    segments, so a 2 s window averages three half-overlapping 1 s segments at 1 Hz resolution.
    """
    _check_fs(fs)
    arr = _as_samples_by_channels(x)
    if len(channels) != arr.shape[1]:
        raise ValueError(
            f"the EEG has {arr.shape[1]} columns but {len(channels)} channel labels were given"
        )
    if not math.isfinite(t0_s):
        raise ValueError(f"t0_s must be a finite time in seconds; got {t0_s}")
    cols = _picks(channels, picks)
    n_win = round(window_s * fs) if math.isfinite(window_s) else 0
    n_step = round(step_s * fs) if math.isfinite(step_s) and step_s > 0 else 0
    if n_step < 1:
        raise ValueError(f"the window step must be at least one sample; got {step_s} s")
    n_seg = _segment_samples(segment_s, fs)
    if n_win < n_seg:
        raise ValueError(
            f"the window ({window_s} s) must be at least one Welch segment ({segment_s:g} s) long"
        )
    n = arr.shape[0]
    if n < n_win:
        raise ValueError(
            f"EEG of {n} samples ({n / fs:.3g} s) is shorter than one {window_s:g} s window"
        )
    starts = np.arange(0, n - n_win + 1, n_step)
    data = np.ascontiguousarray(arr[:, cols].T)  # (n_channels, n_samples)
    # (n_channels, n_windows, n_win) without copying; MNE takes any leading shape.
    windows = np.lib.stride_tricks.sliding_window_view(data, n_win, axis=-1)[:, starts, :]
    ei = index(_band_powers_batch(windows, fs, n_seg), formula).T  # (n_windows, n_channels)
    times = t0_s + (starts + n_win / 2) / fs
    return EngagementSeries(
        channels=tuple(channels[k] for k in cols),
        times_s=np.asarray(times, dtype=np.float64),
        ei=np.ascontiguousarray(ei),
        formula=formula,
        window_s=float(window_s),
        step_s=float(step_s),
    )


def normalise(series: Sequence[EngagementSeries]) -> list[EngagementSeries]:
    """One participant's trials divided by that participant's mean raw EI, per channel.

    The mean is over every window of every trial given (so a longer trial weighs more), which
    puts the participant's overall level at 1 and leaves the conditions' differences as
    ratios. This is our reading of the paper's "normalized EI" (see the module docstring);
    pass one trial alone and it is divided by its own mean.
    """
    if not series:
        raise ValueError("normalise needs at least one engagement series")
    first = series[0]
    for s in series:
        if s.normalised:
            raise ValueError("a series is already normalised; pass the raw series")
        if s.channels != first.channels or s.formula != first.formula:
            raise ValueError(
                "the series to normalise together must share channels and formula; got "
                f"{first.channels} / {first.formula} and {s.channels} / {s.formula}"
            )
    mean = np.concatenate([s.ei for s in series], axis=0).mean(axis=0)
    if mean.size == 0 or not np.all(np.isfinite(mean) & (mean > 0)):
        raise ValueError("the participant's mean EI is not a positive number; nothing to divide")
    return [
        replace(s, ei=s.ei / mean, normalised=True, normaliser=tuple(float(m) for m in mean))
        for s in series
    ]


def span_mean(
    series: EngagementSeries, span: tuple[float, float] = TASK_SPAN_S
) -> dict[str, float]:
    """Mean EI per channel over the windows whose centre lies in ``span`` (closed, seconds
    after the trial's start), plus ``"F3+F4"`` — the mean of F3's and F4's — when both exist
    (Fig. 2C's bilateral average)."""
    low, high = span
    inside = (series.times_s >= low) & (series.times_s <= high)
    if not np.any(inside):
        raise ValueError(
            f"no window is centred in {low:g}-{high:g} s (the centres run "
            f"{series.times_s[0]:.3g}-{series.times_s[-1]:.3g} s); the trial is too short"
            if series.times_s.size
            else "the series has no windows"
        )
    means = series.ei[inside].mean(axis=0)
    out = {ch: float(m) for ch, m in zip(series.channels, means, strict=True)}
    if all(ch in out for ch in ENGAGEMENT_CHANNELS):
        out[BILATERAL] = float(np.mean([out[ch] for ch in ENGAGEMENT_CHANNELS]))
    return out
