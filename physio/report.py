"""One trial's physiological report: each terminal's engagement index and each pair's sEMG
coherence, as a JSON-ready dict.

This is the per-trial half of the paper's Fig. 2 ("Haptic interaction enhances physiological
engagement and interpersonal synchrony"): panel B's time-resolved EI at F3 / F4 with panel C's
3-13 s means, and panels D / E's inter-participant coherence per muscle with its 1-3 Hz mean.
The group half (Solo vs Co-op across participants) belongs to the benchmarks; they need the raw
levels to normalise a participant over all of that participant's trials, so the report carries
them (``raw_mean_3_13``, ``normaliser``) next to the per-trial normalised series.

Choices this module makes, and why:

- A trial is ``[start_s, start_s + seconds)`` on the server clock, and a stream's samples are
  picked by their timestamps, never by index, since the terminals' streams start at different
  times.
- EEG: the slot's first ``EEG`` stream, F3 and F4, the windows of
  :func:`physio.engagement.engagement_series` counted in samples at the stream's nominal rate
  from the first sample inside the trial (t0 = that sample's time − ``start_s``). The series is
  normalised by the trial's own mean raw EI: a single trial has nothing else to divide by.
  Cross-trial normalisation (:func:`physio.engagement.normalise`) is the caller's, from
  ``raw_mean_3_13`` and ``normaliser``.
- sEMG: each slot's first ``EMG`` stream is turned into an envelope over the trial plus a
  second on each side (:data:`EMG_MARGIN_S`, so the zero-phase filters' edge transients fall
  outside the trial), each envelope sample stamped by interpolating the stream's own timestamps
  (which follows an amplifier whose clock drifts from its nominal rate). Then, for each pair of
  slots, **b's envelope is linearly interpolated onto a's envelope times** inside the span both
  cover within the trial. Interpolation of a 10 Hz-low-passed envelope sampled at 100 Hz is a
  near-unity linear filter below 3 Hz, and coherence is unchanged by a linear filter on one
  signal, so the alignment does not bias the MSC. Homologous muscles are matched by label.
- Anything that cannot be computed (no stream, F3 / F4 absent, a trial too short for two 4 s
  segments, ...) becomes a sentence in ``"missing"`` instead of an exception, and every number
  in the output is finite, so ``json.dumps(report, allow_nan=False)`` always succeeds.
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Mapping, Sequence
from typing import TYPE_CHECKING, Any

import numpy as np
import numpy.typing as npt

from physio.channels import COHERENCE_BAND_HZ, EEG_TYPE, EMG_TYPE, TASK_SPAN_S
from physio.coherence import emg_envelope, from_envelopes
from physio.engagement import (
    EngagementSeries,
    Formula,
    engagement_series,
    normalise,
    span_mean,
)

if TYPE_CHECKING:
    from physio.xdf import Stream

FloatArray = npt.NDArray[np.float64]

#: EMG taken on each side of the trial before filtering, so filter transients stay outside.
EMG_MARGIN_S = 1.0

#: The envelope rate (Hz) the coherence is computed at.
ENVELOPE_FS = 100.0


def _first(streams: Sequence[Stream], kind: str) -> Stream | None:
    return next((s for s in streams if s.type == kind), None)


def _select(stream: Stream, low: float, high: float) -> tuple[FloatArray, FloatArray]:
    """The stream's timestamps and float samples with ``low <= t < high``."""
    ts = np.asarray(stream.timestamps, dtype=np.float64).reshape(-1)
    inside = (ts >= low) & (ts < high)
    samples = np.asarray(stream.samples, dtype=np.float64)
    if samples.ndim == 1:
        samples = samples[:, np.newaxis]
    if samples.shape[0] != ts.shape[0]:
        raise ValueError(f"{samples.shape[0]} samples but {ts.shape[0]} timestamps")
    return ts[inside], samples[inside]


def _rate(stream: Stream, ts: FloatArray) -> float:
    fs = float(stream.nominal_srate)
    if not (math.isfinite(fs) and fs > 0):
        raise ValueError(f"the stream has no regular sampling rate (nominal {fs} Hz)")
    if ts.size == 0:
        raise ValueError("the stream has no sample inside the trial")
    if not np.all(np.isfinite(ts)) or np.any(np.diff(ts) <= 0):
        raise ValueError("the stream's timestamps are not finite and strictly increasing")
    # Windows are counted in samples; a gap would shift every later window's time.
    covered = float(ts[-1] - ts[0]) + 1.0 / fs
    if abs(covered - ts.size / fs) > 0.5:
        raise ValueError(
            f"{ts.size} samples at {fs:g} Hz should cover {ts.size / fs:.3g} s but their "
            f"timestamps span {covered:.3g} s (dropped samples?)"
        )
    return fs


def _finite(values: Any) -> bool:
    if isinstance(values, Mapping):
        return all(_finite(v) for v in values.values())
    if isinstance(values, (list, tuple)):
        return all(_finite(v) for v in values)
    if isinstance(values, float):
        return math.isfinite(values)
    return True


def raw_engagement(
    stream: Stream, start_s: float, seconds: float, formula: Formula = "beta/alpha"
) -> EngagementSeries:
    """The raw EI of an EEG stream over the trial [start_s, start_s + seconds), its samples
    picked by timestamp (ValueError with a sentence when it cannot be computed)."""
    ts, x = _select(stream, start_s, start_s + seconds)
    fs = _rate(stream, ts)
    return engagement_series(
        x, fs, t0_s=float(ts[0] - start_s), channels=stream.channels, formula=formula
    )


def _engagement(stream: Stream, start_s: float, seconds: float, formula: Formula) -> dict[str, Any]:
    raw = raw_engagement(stream, start_s, seconds, formula)
    (norm,) = normalise([raw])  # the trial's own mean: one trial has nothing else to divide by
    return {
        "stream": stream.name,
        "channels": list(norm.channels),
        "times_s": [float(t) for t in norm.times_s],
        "ei": {ch: [float(v) for v in norm.channel(ch)] for ch in norm.channels},
        "mean_3_13": span_mean(norm, TASK_SPAN_S),
        "formula": formula,
        "normalisation": "trial mean",
        "normaliser": dict(zip(norm.channels, norm.normaliser, strict=True)),
        "raw_mean_3_13": span_mean(raw, TASK_SPAN_S),
    }


def _envelope(stream: Stream, start_s: float, seconds: float) -> tuple[FloatArray, FloatArray]:
    """(times, envelope (n, n_channels)) of the stream around the trial."""
    ts, x = _select(stream, start_s - EMG_MARGIN_S, start_s + seconds + EMG_MARGIN_S)
    fs = _rate(stream, ts)
    out_fs = min(ENVELOPE_FS, fs)
    env = emg_envelope(x, fs, out_fs=out_fs)
    if env.ndim == 1:
        env = env[:, np.newaxis]
    # Envelope sample i sits at input sample i·fs/out_fs; read its time off the timestamps.
    times = np.interp(np.arange(env.shape[0]) * (fs / out_fs), np.arange(ts.size), ts)
    return np.asarray(times, dtype=np.float64), env


def _pair(
    a: tuple[Stream, FloatArray, FloatArray],
    b: tuple[Stream, FloatArray, FloatArray],
    start_s: float,
    seconds: float,
) -> dict[str, Any]:
    (sa, ta, ea), (sb, tb, eb) = a, b
    muscles = [m for m in sa.channels if m in sb.channels]
    if not muscles:
        raise ValueError(
            f"no muscle label is common to {', '.join(sa.channels)} and {', '.join(sb.channels)}"
        )
    low = max(start_s, float(ta[0]), float(tb[0]))
    high = min(start_s + seconds, float(ta[-1]), float(tb[-1]))
    on_a = (ta >= low) & (ta <= high) & (ta < start_s + seconds)
    grid = ta[on_a]
    cols_a = [sa.channels.index(m) for m in muscles]
    cols_b = [sb.channels.index(m) for m in muscles]
    env_a = ea[on_a][:, cols_a]
    env_b = np.column_stack([np.interp(grid, tb, eb[:, k]) for k in cols_b])
    result = from_envelopes(env_a, env_b, min(ENVELOPE_FS, float(sa.nominal_srate)), muscles)
    return {
        "muscles": list(result.muscles),
        "f_hz": [float(v) for v in result.f_hz],
        "msc": {m: [float(v) for v in result.msc[:, k]] for k, m in enumerate(result.muscles)},
        "band_1_3": dict(result.band_mean),
        "band_hz": list(COHERENCE_BAND_HZ),
        "limit": result.limit,
        "alpha": result.alpha,
        "segments": result.segments,
        "span_s": [float(grid[0] - start_s), float(grid[-1] - start_s)] if grid.size else [],
    }


def trial_report(
    recordings: Mapping[int, Sequence[Stream]],
    *,
    start_s: float,
    seconds: float,
    formula: Formula = "beta/alpha",
) -> dict[str, Any]:
    """The report of the trial ``[start_s, start_s + seconds)`` (server clock) from each
    terminal slot's streams: ``{"synthetic", "engagement": {slot: ...}, "coherence":
    {"a-b": ...}, "missing": [...]}`` (see the module docstring for the choices made)."""
    if not (math.isfinite(start_s) and math.isfinite(seconds) and seconds > 0):
        raise ValueError(
            f"a trial needs a finite start and a positive length; got {start_s}, {seconds}"
        )
    slots = sorted(recordings)
    missing: list[str] = []
    engagement: dict[str, Any] = {}
    envelopes: dict[int, tuple[Stream, FloatArray, FloatArray]] = {}
    for slot in slots:
        eeg = _first(recordings[slot], EEG_TYPE)
        if eeg is None:
            missing.append(f"slot {slot}: no EEG stream, so no engagement index")
        else:
            try:
                entry = _engagement(eeg, start_s, seconds, formula)
                if not _finite(entry):
                    raise ValueError("the engagement index came out non-finite")
                engagement[str(slot)] = entry
            except ValueError as exc:
                missing.append(f"slot {slot}: engagement from EEG {eeg.name!r}: {exc}")
        emg = _first(recordings[slot], EMG_TYPE)
        if emg is None:
            missing.append(f"slot {slot}: no EMG stream, so no coherence with it")
        else:
            try:
                envelopes[slot] = (emg, *_envelope(emg, start_s, seconds))
            except ValueError as exc:
                missing.append(f"slot {slot}: envelope of EMG {emg.name!r}: {exc}")
    coherence: dict[str, Any] = {}
    if len(envelopes) < 2:
        missing.append(
            f"coherence needs two slots with usable EMG; {len(envelopes)} had one"
            + (f" (slot {next(iter(envelopes))})" if envelopes else "")
        )
    for a, b in itertools.combinations(sorted(envelopes), 2):
        try:
            entry = _pair(envelopes[a], envelopes[b], start_s, seconds)
            if not _finite(entry):
                raise ValueError("the coherence came out non-finite")
            coherence[f"{a}-{b}"] = entry
        except ValueError as exc:
            missing.append(f"coherence {a}-{b}: {exc}")
    synthetic = any(bool(s.synthetic) for slot in slots for s in recordings[slot])
    return {
        "synthetic": synthetic,
        "trial": {"start_s": float(start_s), "seconds": float(seconds)},
        "engagement": engagement,
        "coherence": coherence,
        "missing": missing,
    }
