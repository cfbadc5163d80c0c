"""SYNTHETIC EEG and sEMG for tests, demos and the physiology benchmark.

These signals are a **model, not physiology**. They exist so that the capture, the container
and the analyses can be exercised end to end without a person wearing electrodes, and so that
a benchmark can check that an analysis recovers an effect that was *put in* by construction.
Nothing measured from a simulated session is evidence about people. Every stream made from
them is to be written with ``synthetic=True`` (:class:`physio.xdf.Stream`).

Every constant below was chosen a priori, with its reason written beside it, from textbook
orders of magnitude; none is, or may be, adjusted so that a simulated session reproduces the
paper's numbers (normalised engagement index 0.93-0.94 Solo vs 1.06 Co-op at F3 / F4; +16 %
inter-participant sEMG coherence). If a benchmark on these signals lands near those numbers
it is because of the simulated behaviour that drives them, not because the model was tuned.

The pieces:

- :func:`synth_eeg` — 1/f background plus band-limited θ, α, β noise of known power; the β
  power can be scaled sample by sample (``beta_gain``), which is how engagement enters.
- :func:`engagement_gain` — the simulated person's state → β power gain: β rises with the
  moving RMS of the person's own hand force, and with nothing else.
- :func:`muscle_activations` — a 1-DOF push / pull handle's force → eight muscles' activation.
- :func:`synth_semg` — activation envelopes → 20-450 Hz surface EMG, with baseline noise and a
  cardiac artifact on the pectoralis.
- :func:`add_event` / :func:`find_events` — a rectangular alignment pulse on every channel, and
  its recovery from a recording, to check two amplifiers' streams share one clock.

Pure functions of arrays and a seeded :class:`numpy.random.Generator`: the same seed gives the
same arrays. One call is one realisation, shaped over its own ``n`` samples: its frequency
resolution is ``fs / n`` and consecutive calls are independent (not continuous at the join,
the cardiac train restarting). To stream, generate a long span (tens of seconds) in one call
and hand it out in slices, rather than calling per short block: a 0.5 s call has 2 Hz bins,
two θ bins and no background below 2 Hz.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from physio.channels import BANDS, EEG_CHANNELS, MUSCLES

# --------------------------------------------------------------------------------------------
# EEG


@dataclass(frozen=True)
class EegModel:
    """Amplitudes (µV RMS) of the synthetic EEG's components, the same on every channel.

    Chosen from textbook resting / low-demand scalp EEG magnitudes (tens of µV peak to peak
    overall), not fitted to any recording:

    - ``background_uv`` 8 µV: the aperiodic 1/f ("pink") background over
      ``background_band_hz``; spread over 1-45 Hz it contributes a few µV² to each band, so the
      rhythms stand out of it as they do in a real spectrum.
    - ``theta_uv`` 6 µV: frontal-midline θ during a task is a moderate rhythm, below α.
    - ``alpha_uv`` 10 µV: α is the largest rhythm of the awake adult EEG (20-60 µV peak to
      peak posteriorly, smaller frontally with eyes open); 10 µV RMS is a frontal, eyes-open
      value.
    - ``beta_uv`` 4 µV: β is the low-voltage fast activity (under ~20 µV peak to peak).
    - ``background_band_hz`` (1, 45) Hz: the usual EEG band-pass; fixed so the background's
      share of each band does not depend on the sampling rate.
    - ``shared_fraction`` 0.3: the share of each component's *power* common to all channels,
      for volume conduction (neighbouring scalp electrodes see correlated sources). The rest is
      independent per channel. Mixing keeps each channel's power at the stated RMS.
    """

    background_uv: float = 8.0
    theta_uv: float = 6.0
    alpha_uv: float = 10.0
    beta_uv: float = 4.0
    background_band_hz: tuple[float, float] = (1.0, 45.0)
    shared_fraction: float = 0.3


def synth_eeg(
    n: int,
    fs: float,
    rng: np.random.Generator,
    *,
    beta_gain: np.ndarray | float = 1.0,
    channels: Sequence[str] = EEG_CHANNELS,
    model: EegModel = EegModel(),  # frozen: a shared default is safe
) -> np.ndarray:
    """``(n, len(channels))`` synthetic EEG in µV at ``fs`` Hz.

    Each channel is the sum of four zero-mean Gaussian components made by shaping white noise
    in the frequency domain (so each has exactly the stated power in its band and none
    outside it): a 1/f background over ``model.background_band_hz`` and flat-spectrum noise in
    θ, α and β (:data:`physio.channels.BANDS`, ``[low, high)``), each rescaled to exactly its
    RMS over the ``n`` samples. The β component is then multiplied by ``sqrt(beta_gain)``
    sample by sample, so β *power* scales by ``beta_gain`` (a scalar, ``(n,)`` for every
    channel or ``(n, n_channels)``; finite, >= 0).

    The expected power in ``[a, b)`` inside a band is therefore the band's RMS² times the
    fraction of the band covered, times the gain for β, plus the background's
    ``background_uv² · ln(b/a) / ln(hi/lo)``. ``fs`` must exceed twice the highest frequency
    (90 Hz for the default model).
    """
    if n < 0:
        raise ValueError(f"n = {n} < 0")
    n_ch = len(channels)
    if n_ch == 0:
        raise ValueError("no channels")
    lo, hi = model.background_band_hz
    top = max(hi, *(b for _, b in BANDS.values()))
    if not (math.isfinite(fs) and fs > 2.0 * top):
        raise ValueError(f"fs = {fs} Hz must exceed {2.0 * top} Hz (twice the highest band edge)")
    if not 0.0 <= model.shared_fraction <= 1.0:
        raise ValueError(f"shared_fraction {model.shared_fraction} is not in [0, 1]")
    gain = np.asarray(beta_gain, dtype=np.float64)
    if gain.ndim == 1:
        gain = gain[:, None]
    try:
        gain = np.broadcast_to(gain, (n, n_ch))
    except ValueError:
        raise ValueError(
            f"beta_gain of shape {np.shape(beta_gain)} fits neither () nor ({n},) nor ({n}, {n_ch})"
        ) from None
    if not np.all(np.isfinite(gain)) or np.any(gain < 0):
        raise ValueError("beta_gain must be finite and >= 0")
    if n == 0:
        return np.zeros((0, n_ch))

    freqs = np.fft.rfftfreq(n, d=1.0 / fs)
    with np.errstate(divide="ignore"):
        pink = np.where((freqs >= lo) & (freqs < hi), 1.0 / np.sqrt(np.maximum(freqs, 1e-12)), 0.0)
    out: np.ndarray = _mixed(pink, n, n_ch, rng, model.shared_fraction) * model.background_uv
    rms = {"theta": model.theta_uv, "alpha": model.alpha_uv, "beta": model.beta_uv}
    for band, (a, b) in BANDS.items():
        flat = ((freqs >= a) & (freqs < b)).astype(np.float64)
        part = _mixed(flat, n, n_ch, rng, model.shared_fraction) * rms[band]
        if band == "beta":
            part = part * np.sqrt(gain)
        out += part
    return out


def _shaped(shape: np.ndarray, n: int, count: int, rng: np.random.Generator) -> np.ndarray:
    """``(n, count)`` Gaussian noise with amplitude spectrum ``shape``, each column RMS 1."""
    coef = rng.standard_normal((count, shape.size)) + 1j * rng.standard_normal((count, shape.size))
    x = np.fft.irfft(coef * shape, n=n, axis=1).T
    return _unit_rms(x)


def _unit_rms(x: np.ndarray) -> np.ndarray:
    r = np.sqrt(np.mean(x**2, axis=0))
    unit: np.ndarray = np.divide(x, r, out=np.zeros_like(x), where=r > 0)
    return unit


def _mixed(
    shape: np.ndarray, n: int, n_ch: int, rng: np.random.Generator, shared: float
) -> np.ndarray:
    """``(n, n_ch)`` unit-RMS columns: ``shared`` of the power common, the rest per channel."""
    common = _shaped(shape, n, 1, rng)
    own = _shaped(shape, n, n_ch, rng)
    return _unit_rms(math.sqrt(shared) * common + math.sqrt(1.0 - shared) * own)


#: β power gain per unit of normalised effort (:func:`engagement_gain`): 0.5, "β power up by
#: half at an effort equal to the reference". A round, moderate a-priori magnitude — task-vs-
#: rest changes of frontal β are tens of percent — chosen before any simulation was run.
ENGAGEMENT_K = 0.5


def engagement_gain(
    force_n: np.ndarray, fs: float, *, window_s: float = 2.0, reference_n: float
) -> np.ndarray:
    """The simulated person's β power gain, ``(n,)``: ``1 + K · RMS_w(force) / reference_n``.

    ``RMS_w`` is the trailing moving RMS of the person's own hand force over ``window_s``
    (over the samples so far during the first window), ``K`` = :data:`ENGAGEMENT_K`. The model:
    frontal β (the engagement index's numerator) rises with motor and attentional effort, and
    effort is read from the force the person exerts — nothing else enters, in particular not
    the condition (Solo / Co-op) itself. This is a modelling choice, not a finding; note that
    *sensorimotor* β desynchronises during movement, which this frontal model does not
    represent. Gain 1 at zero force, ``1 + K`` at a steady force equal to ``reference_n``.
    """
    f = np.asarray(force_n, dtype=np.float64)
    if f.ndim != 1:
        raise ValueError(f"force_n has shape {f.shape}, not (n,)")
    if not np.all(np.isfinite(f)):
        raise ValueError("force_n is not finite")
    if not (math.isfinite(fs) and fs > 0):
        raise ValueError(f"fs = {fs} is not a positive rate")
    if not (math.isfinite(window_s) and window_s > 0):
        raise ValueError(f"window_s = {window_s} is not positive")
    if not (math.isfinite(reference_n) and reference_n > 0):
        raise ValueError(f"reference_n = {reference_n} is not positive")
    w = max(1, round(window_s * fs))
    csum = np.concatenate(([0.0], np.cumsum(f**2)))
    idx = np.arange(1, f.size + 1)
    start = np.maximum(idx - w, 0)
    mean_sq = (csum[idx] - csum[start]) / (idx - start)
    rms = np.sqrt(np.maximum(mean_sq, 0.0))  # cumsum round-off can dip a hair below 0
    gain: np.ndarray = 1.0 + ENGAGEMENT_K * rms / reference_n
    return gain


# --------------------------------------------------------------------------------------------
# sEMG

#: Activation per unit of normalised push (positive force) and pull (negative force), in
#: :data:`physio.channels.MUSCLES` order (BB, TB, AD, MD, PD, PM, MT, LD). A push on a handle
#: in front of the body is elbow extension with shoulder flexion / horizontal adduction: TB
#: (prime mover, 1.0), AD (0.8) and PM (0.6) as synergists. A pull (rowing) is elbow flexion
#: with shoulder extension and scapular retraction: BB (1.0), PD (0.8), LD (0.7), MT (0.6). MD
#: stabilises the shoulder in both directions with a small share (0.2). Prime mover 1.0,
#: synergists graded down: a-priori round numbers, not fitted.
PUSH_WEIGHTS: tuple[float, ...] = (0.0, 1.0, 0.8, 0.2, 0.0, 0.6, 0.0, 0.0)
PULL_WEIGHTS: tuple[float, ...] = (1.0, 0.0, 0.0, 0.2, 0.8, 0.0, 0.6, 0.7)

#: sEMG carrier band, Hz: the standard surface-EMG band-pass (SENIAM-style 20-450 Hz).
SEMG_BAND_HZ: tuple[float, float] = (20.0, 450.0)

#: The cardiac artifact's pulse: Gaussian of this SD, seconds. A QRS complex lasts ~80-100 ms;
#: σ = 15 ms puts most of the pulse within ±45 ms of the beat.
CARDIAC_PULSE_SD_S = 0.015

#: Beat-to-beat (RR) interval SD as a fraction of the mean interval: resting heart-rate
#: variability (SDNN) is ~50 ms at 60-100 bpm, about 5 % of the interval. Without it two
#: simulated hearts at the same rate would be spuriously coherent.
CARDIAC_JITTER = 0.05

_PM = MUSCLES.index("PM")


def muscle_activations(force_n: np.ndarray, *, max_force_n: float, grip: float) -> np.ndarray:
    """``(n, 8)`` activations in [0, 1], columns in :data:`MUSCLES` order, from handle force.

    ``u = force_n / max_force_n``; pushing (``u > 0``) recruits :data:`PUSH_WEIGHTS` · u,
    pulling :data:`PULL_WEIGHTS` · (-u) (linear: sEMG amplitude grows roughly linearly with
    force in the mid range). TB also carries the constant ``grip`` (the paper notes continuous
    grip-related TB activation while the handle is held). Clipped to [0, 1].
    """
    f = np.asarray(force_n, dtype=np.float64)
    if f.ndim != 1:
        raise ValueError(f"force_n has shape {f.shape}, not (n,)")
    if not np.all(np.isfinite(f)):
        raise ValueError("force_n is not finite")
    if not (math.isfinite(max_force_n) and max_force_n > 0):
        raise ValueError(f"max_force_n = {max_force_n} is not positive")
    if not (math.isfinite(grip) and 0.0 <= grip <= 1.0):
        raise ValueError(f"grip = {grip} is not in [0, 1]")
    u = f / max_force_n
    push = np.maximum(u, 0.0)[:, None]
    pull = np.maximum(-u, 0.0)[:, None]
    act = push * np.asarray(PUSH_WEIGHTS) + pull * np.asarray(PULL_WEIGHTS)
    act[:, MUSCLES.index("TB")] += grip
    clipped: np.ndarray = np.clip(act, 0.0, 1.0)
    return clipped


def synth_semg(
    activation: np.ndarray,
    fs: float,
    rng: np.random.Generator,
    *,
    amplitude_uv: float = 200.0,
    noise_uv: float = 5.0,
    cardiac_hz: float = 1.2,
    cardiac_uv: float = 40.0,
) -> np.ndarray:
    """``(n, 8)`` synthetic surface EMG in µV from ``(n, 8)`` activations in [0, 1].

    Each muscle: Gaussian noise shaped to :data:`SEMG_BAND_HZ` in the frequency domain (unit
    RMS) times its activation times ``amplitude_uv`` (200 µV RMS at full activation: surface
    EMG of a maximal contraction is of the order of a few hundred µV to 1 mV), plus independent
    white baseline noise of ``noise_uv`` RMS (5 µV: electrode and amplifier noise). PM also gets
    an ECG-like artifact: Gaussian pulses (σ = :data:`CARDIAC_PULSE_SD_S`) of peak
    ``cardiac_uv`` at ``cardiac_hz`` (1.2 Hz = 72 bpm, a resting rate), with beat-to-beat
    jitter :data:`CARDIAC_JITTER` and a random first beat. ``fs`` must be >= 1000 Hz so the
    450 Hz band edge lies below Nyquist.
    """
    act = np.asarray(activation, dtype=np.float64)
    if act.ndim != 2 or act.shape[1] != len(MUSCLES):
        raise ValueError(f"activation has shape {act.shape}, not (n, {len(MUSCLES)})")
    if not np.all(np.isfinite(act)) or np.any(act < 0) or np.any(act > 1):
        raise ValueError("activation must be finite and in [0, 1]")
    if not (math.isfinite(fs) and fs >= 1000.0):
        raise ValueError(f"fs = {fs} Hz: sEMG needs fs >= 1000 Hz (band edge 450 Hz)")
    levels = {"amplitude_uv": amplitude_uv, "noise_uv": noise_uv, "cardiac_uv": cardiac_uv}
    for name, value in levels.items():
        if not (math.isfinite(value) and value >= 0):
            raise ValueError(f"{name} = {value} must be finite and >= 0")
    if not (math.isfinite(cardiac_hz) and cardiac_hz > 0):
        raise ValueError(f"cardiac_hz = {cardiac_hz} is not positive")
    n = act.shape[0]
    if n == 0:
        return np.zeros((0, len(MUSCLES)))

    freqs = np.fft.rfftfreq(n, d=1.0 / fs)
    lo, hi = SEMG_BAND_HZ
    band = ((freqs >= lo) & (freqs < hi)).astype(np.float64)
    carrier = _shaped(band, n, len(MUSCLES), rng)
    out: np.ndarray = carrier * act * amplitude_uv
    out += rng.standard_normal(out.shape) * noise_uv
    out[:, _PM] += _cardiac(n, fs, rng, cardiac_hz, cardiac_uv)
    return out


def _cardiac(
    n: int, fs: float, rng: np.random.Generator, rate_hz: float, peak: float
) -> np.ndarray:
    """A train of Gaussian pulses of height ``peak`` at jittered beats of mean rate ``rate_hz``."""
    period = 1.0 / rate_hz
    duration = n / fs
    beats: list[float] = []
    t = float(rng.uniform(0.0, period))
    while t < duration + 4 * CARDIAC_PULSE_SD_S:
        beats.append(t)
        t += period * max(0.2, 1.0 + CARDIAC_JITTER * float(rng.standard_normal()))
    times = np.arange(n) / fs
    out = np.zeros(n)
    half = math.ceil(5 * CARDIAC_PULSE_SD_S * fs)
    for beat in beats:
        centre = round(beat * fs)
        a, b = max(0, centre - half), min(n, centre + half + 1)
        if a < b:
            out[a:b] += peak * np.exp(-0.5 * ((times[a:b] - beat) / CARDIAC_PULSE_SD_S) ** 2)
    return out


# --------------------------------------------------------------------------------------------
# Alignment events

#: An alignment pulse's level, µV: far above any EEG (tens of µV) or sEMG (hundreds of µV)
#: sample, so it is found on every channel at once and nothing else is.
EVENT_UV = 2000.0


def add_event(samples: np.ndarray, index: int, *, width: int = 1) -> np.ndarray:
    """A copy of ``(n, n_ch)`` ``samples`` with ``[index, index + width)`` set to EVENT_UV."""
    x = np.array(samples, dtype=np.float64, copy=True)
    if x.ndim != 2:
        raise ValueError(f"samples have shape {x.shape}, not (n, n_channels)")
    if width < 1:
        raise ValueError(f"width = {width} < 1")
    if not 0 <= index <= x.shape[0] - width:
        raise ValueError(f"a pulse at {index} of width {width} does not fit {x.shape[0]} samples")
    x[index : index + width, :] = EVENT_UV
    return x


def find_events(
    samples: np.ndarray, timestamps: np.ndarray, *, threshold_uv: float = EVENT_UV / 2
) -> list[float]:
    """Timestamps of the rising edges where every channel exceeds ``threshold_uv``, one per
    pulse (a pulse already high at the first sample counts as starting there)."""
    x = np.asarray(samples, dtype=np.float64)
    t = np.asarray(timestamps, dtype=np.float64)
    if x.ndim != 2 or t.shape != (x.shape[0],):
        raise ValueError(f"samples {x.shape} and timestamps {t.shape} do not match")
    high = np.all(x > threshold_uv, axis=1) if x.shape[1] else np.zeros(x.shape[0], dtype=bool)
    before = np.zeros_like(high)
    before[1:] = high[:-1]
    rising = high & ~before
    return [float(v) for v in t[rising]]
