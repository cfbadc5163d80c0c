"""physio.signals: the synthetic EEG / sEMG measured with scipy, against closed-form values.

Expected values come from the model's stated constants and closed forms written out here
(band RMS² times the share of the band measured, plus the 1/f background's
``background_uv² · ln(b/a) / ln(hi/lo)``), and measurements from ``scipy.signal`` — never from
the code under test. Band powers are read 0.5 Hz inside each band's edges so Welch's window
leakage from the neighbouring (larger) band does not enter.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy import signal  # type: ignore[import-untyped]

from physio.channels import BANDS, EEG_CHANNELS, MUSCLES
from physio.signals import (
    ENGAGEMENT_K,
    EVENT_UV,
    EegModel,
    add_event,
    engagement_gain,
    find_events,
    muscle_activations,
    synth_eeg,
    synth_semg,
)

FS_EEG = 250.0
SECONDS = 240
GUARD_HZ = 0.5
#: Per channel; the θ sub-band (4.5-7.5 Hz) has the fewest Welch bins and the most scatter.
TOL_CHANNEL = 0.10
#: The six channels' mean.
TOL_MEAN = 0.05

MODEL = EegModel()
RMS = {"theta": MODEL.theta_uv, "alpha": MODEL.alpha_uv, "beta": MODEL.beta_uv}


def _band_power(x: np.ndarray, fs: float, a: float, b: float) -> np.ndarray:
    """Per-channel power in [a, b) from scipy's Welch PSD (4 s Hann segments)."""
    f, p = signal.welch(x, fs=fs, nperseg=int(4 * fs), axis=0)
    sel = (f >= a) & (f < b)
    power: np.ndarray = p[sel].sum(axis=0) * (f[1] - f[0])
    return power


def _expected(band: str, gain: float = 1.0) -> float:
    lo, hi = BANDS[band]
    a, b = lo + GUARD_HZ, hi - GUARD_HZ
    bg_lo, bg_hi = MODEL.background_band_hz
    rhythm = RMS[band] ** 2 * (b - a) / (hi - lo) * (gain if band == "beta" else 1.0)
    background = MODEL.background_uv**2 * math.log(b / a) / math.log(bg_hi / bg_lo)
    return rhythm + background


def _measured(x: np.ndarray, band: str) -> np.ndarray:
    lo, hi = BANDS[band]
    return _band_power(x, FS_EEG, lo + GUARD_HZ, hi - GUARD_HZ)


@pytest.fixture(scope="module")
def eeg() -> np.ndarray:
    return synth_eeg(int(FS_EEG * SECONDS), FS_EEG, np.random.default_rng(2024))


def test_eeg_shape_and_units(eeg: np.ndarray) -> None:
    assert eeg.shape == (int(FS_EEG * SECONDS), len(EEG_CHANNELS))
    # Total power: the four components' RMS², which occupy (nearly) disjoint spectra.
    total = MODEL.background_uv**2 + MODEL.theta_uv**2 + MODEL.alpha_uv**2 + MODEL.beta_uv**2
    np.testing.assert_allclose(np.var(eeg, axis=0), total, rtol=0.05)


@pytest.mark.parametrize("band", list(BANDS))
def test_eeg_band_powers_match_model(eeg: np.ndarray, band: str) -> None:
    got = _measured(eeg, band)
    want = _expected(band)
    np.testing.assert_allclose(got, want, rtol=TOL_CHANNEL)
    assert abs(got.mean() / want - 1) < TOL_MEAN


def test_beta_gain_two_doubles_beta_not_alpha(eeg: np.ndarray) -> None:
    n = eeg.shape[0]
    doubled = synth_eeg(n, FS_EEG, np.random.default_rng(2024), beta_gain=2.0)
    beta = _measured(doubled, "beta")
    np.testing.assert_allclose(beta, _expected("beta", gain=2.0), rtol=TOL_CHANNEL)
    assert abs(beta.mean() / _expected("beta", gain=2.0) - 1) < TOL_MEAN
    # The same seed: only the β component changed, so α and θ are the same to leakage.
    np.testing.assert_allclose(_measured(doubled, "alpha"), _measured(eeg, "alpha"), rtol=0.01)
    np.testing.assert_allclose(_measured(doubled, "theta"), _measured(eeg, "theta"), rtol=0.01)
    np.testing.assert_allclose(_measured(doubled, "alpha"), _expected("alpha"), rtol=TOL_CHANNEL)


def test_time_varying_gain_shows_in_windowed_beta() -> None:
    n = int(FS_EEG * 120)
    gain = np.where(np.arange(n) < n // 2, 1.0, 3.0)
    x = synth_eeg(n, FS_EEG, np.random.default_rng(5), beta_gain=gain)
    first = _measured(x[: n // 2], "beta").mean()
    second = _measured(x[n // 2 :], "beta").mean()
    want = _expected("beta", gain=3.0) / _expected("beta", gain=1.0)
    assert abs((second / first) / want - 1) < 0.15
    # α does not follow the gain.
    ratio_alpha = _measured(x[n // 2 :], "alpha").mean() / _measured(x[: n // 2], "alpha").mean()
    assert abs(ratio_alpha - 1) < 0.15


def test_eeg_per_channel_gain_and_channels() -> None:
    n = int(FS_EEG * 60)
    gain = np.ones((n, 2))
    gain[:, 1] = 4.0
    x = synth_eeg(n, FS_EEG, np.random.default_rng(6), beta_gain=gain, channels=("F3", "F4"))
    assert x.shape == (n, 2)
    beta = _measured(x, "beta")
    want = _expected("beta", gain=4.0) / _expected("beta", gain=1.0)
    assert abs((beta[1] / beta[0]) / want - 1) < 0.15


def test_eeg_rejections() -> None:
    rng = np.random.default_rng(0)
    with pytest.raises(ValueError, match="fs"):
        synth_eeg(1000, 60.0, rng)
    with pytest.raises(ValueError, match="beta_gain"):
        synth_eeg(1000, FS_EEG, rng, beta_gain=-1.0)
    with pytest.raises(ValueError, match="beta_gain"):
        synth_eeg(1000, FS_EEG, rng, beta_gain=np.ones(999))
    assert synth_eeg(0, FS_EEG, rng).shape == (0, len(EEG_CHANNELS))


def test_engagement_gain() -> None:
    fs = 100.0
    assert np.array_equal(engagement_gain(np.zeros(500), fs, reference_n=20.0), np.ones(500))
    steady = engagement_gain(np.full(500, 20.0), fs, reference_n=20.0)
    np.testing.assert_allclose(steady, 1.0 + ENGAGEMENT_K, rtol=1e-12)
    # Pull counts as effort as much as push (RMS): a steady -20 N gives the same gain.
    np.testing.assert_allclose(
        engagement_gain(np.full(500, -20.0), fs, reference_n=20.0), 1.0 + ENGAGEMENT_K
    )
    # A sine of amplitude A has RMS A/√2 over whole periods (2 s window = 2 periods at 1 Hz).
    t = np.arange(1000) / fs
    sine = engagement_gain(30.0 * np.sin(2 * np.pi * t), fs, window_s=2.0, reference_n=20.0)
    np.testing.assert_allclose(sine[200:], 1.0 + ENGAGEMENT_K * 30.0 / math.sqrt(2) / 20.0)
    # Trailing window: a force that stops leaves the window 2 s later.
    step = np.where(t < 5.0, 20.0, 0.0)
    g = engagement_gain(step, fs, window_s=2.0, reference_n=20.0)
    assert g[499] == pytest.approx(1.0 + ENGAGEMENT_K)
    np.testing.assert_allclose(g[700:], 1.0, atol=1e-9)
    with pytest.raises(ValueError):
        engagement_gain(np.zeros(10), fs, reference_n=0.0)


def test_muscle_activations_push_pull_grip_clip() -> None:
    col = {m: k for k, m in enumerate(MUSCLES)}
    push_cols = [col[m] for m in ("TB", "AD", "PM")]
    pull_cols = [col[m] for m in ("BB", "PD", "LD", "MT")]
    force = np.array([0.0, 25.0, -25.0, 500.0, -500.0])
    act = muscle_activations(force, max_force_n=50.0, grip=0.1)
    assert act.shape == (5, 8)
    assert np.all((act >= 0) & (act <= 1))
    rest, push, pull, big_push, big_pull = act
    # At rest only the grip floor on TB.
    assert rest[col["TB"]] == pytest.approx(0.1)
    assert np.count_nonzero(rest) == 1
    # Push recruits the push set, not the pull set; pull the reverse; MD a little of both.
    assert np.all(push[push_cols] > 0) and np.all(push[pull_cols] == 0)
    assert np.all(pull[pull_cols] > 0) and np.all(pull[push_cols[1:]] == 0)
    assert pull[col["TB"]] == pytest.approx(0.1)  # grip stays while pulling
    assert 0 < push[col["MD"]] < push[col["TB"]]
    assert 0 < pull[col["MD"]] < pull[col["BB"]]
    # Ten times the maximum clips at 1.
    assert big_push[col["TB"]] == 1.0 and big_pull[col["BB"]] == 1.0
    assert np.all(big_push <= 1.0) and np.all(big_pull <= 1.0)
    # Linear below saturation: twice the force, twice the (grip-free) activation.
    half = muscle_activations(np.array([12.5]), max_force_n=50.0, grip=0.0)[0]
    full = muscle_activations(np.array([25.0]), max_force_n=50.0, grip=0.0)[0]
    np.testing.assert_allclose(full, 2 * half)


FS_EMG = 1000.0


@pytest.fixture(scope="module")
def semg() -> tuple[np.ndarray, np.ndarray]:
    n = int(FS_EMG * 30)
    t = np.arange(n) / FS_EMG
    act = muscle_activations(40.0 * np.sin(2 * np.pi * 0.25 * t), max_force_n=50.0, grip=0.1)
    return act, synth_semg(act, FS_EMG, np.random.default_rng(7))


def test_semg_spectrum_above_15_hz(semg: tuple[np.ndarray, np.ndarray]) -> None:
    _, x = semg
    f, p = signal.welch(x, fs=FS_EMG, nperseg=2048, axis=0)
    low_share = p[f < 15.0].sum(axis=0) / p.sum(axis=0)
    others = [k for k, m in enumerate(MUSCLES) if m != "PM"]  # PM carries the cardiac artifact
    assert np.all(low_share[others] < 0.05)


def test_semg_envelope_follows_activation(semg: tuple[np.ndarray, np.ndarray]) -> None:
    act, x = semg
    b, a = signal.butter(2, 2.0, fs=FS_EMG)  # 2 Hz low-pass of the rectified signal
    env = signal.filtfilt(b, a, np.abs(x), axis=0)
    for k, muscle in enumerate(MUSCLES):
        r = np.corrcoef(env[:, k], act[:, k])[0, 1]
        assert r > 0.9, muscle


def test_semg_pm_has_cardiac_line() -> None:
    n = int(FS_EMG * 60)
    quiet = np.zeros((n, 8))
    x = synth_semg(quiet, FS_EMG, np.random.default_rng(8), cardiac_hz=1.2, cardiac_uv=40.0)
    pm = MUSCLES.index("PM")
    # With no activation the other muscles are the 5 µV baseline noise only.
    others = [k for k in range(8) if k != pm]
    np.testing.assert_allclose(np.std(x[:, others], axis=0), 5.0, rtol=0.05)
    # PM: pulses of ~40 µV above that noise, about 72 per minute.
    peaks, _ = signal.find_peaks(x[:, pm], height=25.0, distance=int(0.4 * FS_EMG))
    assert 60 <= len(peaks) <= 84
    f, p = signal.welch(x[:, pm], fs=FS_EMG, nperseg=int(20 * FS_EMG))
    low = (f > 0.5) & (f < 3.0)
    assert f[low][np.argmax(p[low])] == pytest.approx(1.2, abs=0.15)


def test_semg_rejections() -> None:
    rng = np.random.default_rng(0)
    with pytest.raises(ValueError, match="1000"):
        synth_semg(np.zeros((100, 8)), 999.0, rng)
    with pytest.raises(ValueError, match="shape"):
        synth_semg(np.zeros((100, 7)), FS_EMG, rng)
    with pytest.raises(ValueError, match=r"\[0, 1\]"):
        synth_semg(np.full((100, 8), 1.5), FS_EMG, rng)


def test_determinism_by_seed() -> None:
    act = np.full((2000, 8), 0.3)
    a1 = synth_semg(act, FS_EMG, np.random.default_rng(42))
    a2 = synth_semg(act, FS_EMG, np.random.default_rng(42))
    a3 = synth_semg(act, FS_EMG, np.random.default_rng(43))
    assert np.array_equal(a1, a2)
    assert not np.allclose(a1, a3)
    e1 = synth_eeg(2000, FS_EEG, np.random.default_rng(42))
    e2 = synth_eeg(2000, FS_EEG, np.random.default_rng(42))
    e3 = synth_eeg(2000, FS_EEG, np.random.default_rng(43))
    assert np.array_equal(e1, e2)
    assert not np.allclose(e1, e3)


def test_events_round_trip() -> None:
    rng = np.random.default_rng(9)
    n = 5000
    stamps = 100.0 + np.arange(n) / FS_EMG
    x = synth_semg(np.full((n, 8), 1.0), FS_EMG, rng)  # loudest sEMG: nothing reaches 1 mV
    original = x.copy()
    y = add_event(add_event(x, 1200, width=5), 3700)
    assert np.array_equal(x, original)  # a copy: the input is untouched
    assert np.all(y[1200:1205] == EVENT_UV) and np.all(y[3700] == EVENT_UV)
    assert find_events(y, stamps) == [stamps[1200], stamps[3700]]
    assert find_events(x, stamps) == []
    # In an EEG stream at another rate and clock origin the same helpers agree.
    e = synth_eeg(1000, FS_EEG, rng)
    e_stamps = 50.0 + np.arange(1000) / FS_EEG
    assert find_events(add_event(e, 0, width=3), e_stamps) == [50.0]
    # One channel above threshold is not an event: every channel must be.
    partial = x.copy()
    partial[10, 0] = EVENT_UV
    assert find_events(partial, stamps) == []
    with pytest.raises(ValueError):
        add_event(x, n - 2, width=5)
