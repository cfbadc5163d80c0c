"""Inter-participant coherence recovers a known shared component, agrees with MNE, and its
significance limit holds the false-positive rate it promises.

Known coherence: a = c + n1, b = c + n2 with c Gaussian noise band-limited (exactly, in the
Fourier domain) to 0.5-5 Hz and n1, n2 independent white noises. In the band the one-sided
densities are S_c = 2σc²/fs, S_n = 2σn²/fs, so MSC = S_c² / ((S_c + S_n1)(S_c + S_n2)) =
σc⁴ / ((σc² + σ1²)(σc² + σ2²)) — 1 / (1.25 · 1.5) = 0.533 for σc² = 1, σ1² = 0.25,
σ2² = 0.5 — and 0 outside it.
"""

from __future__ import annotations

import mne
import numpy as np
import pytest
from scipy import signal  # type: ignore[import-untyped]

from physio.coherence import (
    band_mean,
    coherence,
    emg_envelope,
    from_envelopes,
    inter_participant,
    significance_limit,
)

ENV_FS = 100.0


def band_limited(n: int, low: float, high: float, k: int, rng: np.random.Generator) -> np.ndarray:
    """White N(0, 1) noise with every Fourier bin outside [low, high] Hz set to zero."""
    spectrum = np.fft.rfft(rng.standard_normal((n, k)), axis=0)
    f = np.fft.rfftfreq(n, 1 / ENV_FS)
    spectrum[(f < low) | (f > high)] = 0
    return np.fft.irfft(spectrum, n, axis=0)


def shared(seconds: float, seed: int, k: int = 8) -> tuple[np.ndarray, np.ndarray]:
    rng = np.random.default_rng(seed)
    n = int(seconds * ENV_FS)
    c = band_limited(n, 0.5, 5.0, k, rng)
    a = c + np.sqrt(0.25) * rng.standard_normal((n, k))
    b = c + np.sqrt(0.5) * rng.standard_normal((n, k))
    return a, b


THEORY = 1.0 / ((1.0 + 0.25) * (1.0 + 0.5))


def test_known_coherence_recovered_in_the_shared_band() -> None:
    a, b = shared(400.0, seed=1)  # 100 segments of 4 s
    f, msc, segments = coherence(a, b, ENV_FS, segment_s=4.0)
    assert segments == 100
    assert f[1] - f[0] == pytest.approx(0.25)
    inside = band_mean(f, msc, (1.0, 3.0))
    # Tolerance: each of the 8 pairs within 0.1 (≈ 3 SD of a 9-bin mean at L = 100), and
    # their average within 0.03 of the theory (≈ 6 %).
    assert np.all(np.abs(inside - THEORY) < 0.1)
    assert abs(float(inside.mean()) - THEORY) < 0.03
    # Outside the shared band only the estimator's bias (~1/L) is left.
    assert np.all(band_mean(f, msc, (10.0, 20.0)) < 0.05)


def test_agrees_with_mne_cross_spectral_density() -> None:
    """MSC = |S_ab|² / (S_aa · S_bb) from MNE's CSD over the same 4 s epochs.

    MNE's Fourier CSD uses a symmetric Hann window and does not remove the mean, scipy's a
    periodic one after removing it; the epochs are demeaned here, and the windows differ by
    one sample in 400. Tolerance: 0.005 absolute on every bin 0.25-12 Hz."""
    a, b = shared(200.0, seed=2, k=1)
    f, msc, segments = coherence(a[:, 0], b[:, 0], ENV_FS, segment_s=4.0)
    seg = 400
    epochs = np.stack(
        [
            a[: segments * seg, 0].reshape(segments, seg),
            b[: segments * seg, 0].reshape(segments, seg),
        ],
        axis=1,
    )
    epochs = epochs - epochs.mean(axis=-1, keepdims=True)
    csd = mne.time_frequency.csd_array_fourier(
        epochs, ENV_FS, fmin=0.2, fmax=12.0, n_fft=seg, verbose=False
    )
    freqs = np.asarray(csd.frequencies)
    s = np.array([csd.get_data(fq) for fq in freqs])
    theirs = np.abs(s[:, 0, 1]) ** 2 / (s[:, 0, 0].real * s[:, 1, 1].real)
    sel = (f >= 0.2) & (f <= 12.0)
    np.testing.assert_allclose(freqs, f[sel])
    np.testing.assert_allclose(msc[sel], theirs, atol=0.005)
    # Not trivially equal: the spectrum has structure (high in the band, low outside).
    assert theirs[(freqs >= 1) & (freqs <= 3)].mean() > 0.4 > theirs[freqs >= 8].mean()


def test_limit_formula_by_hand() -> None:
    # L = 2: 1 - 0.05 ** 1 = 0.95.
    assert significance_limit(2) == pytest.approx(0.95)
    # L = 10: ln 0.05 = -2.995732; / 9 = -0.332859; e^that = 0.716871; 1 - it = 0.283129.
    assert significance_limit(10) == pytest.approx(0.283129, abs=1e-6)
    # L = 21, alpha = 0.01: ln 0.01 / 20 = -0.230259; e^that = 0.794328; limit 0.205672.
    assert significance_limit(21, alpha=0.01) == pytest.approx(0.205672, abs=1e-6)


def test_independent_noises_exceed_the_limit_at_rate_alpha() -> None:
    rng = np.random.default_rng(11)
    n, k = int(100 * ENV_FS), 32  # L = 25 segments, 32 pairs × 199 interior bins = 6368 bins
    x, y = rng.standard_normal((n, k)), rng.standard_normal((n, k))
    f, msc, segments = coherence(x, y, ENV_FS, segment_s=4.0)
    limit = significance_limit(segments, alpha=0.05)
    interior = (f > 0) & (f < ENV_FS / 2)  # DC is removed and Nyquist is real: not Beta(1, L-1)
    rate = float((msc[interior] > limit).mean())
    # Binomial SD at 6368 bins is 0.0027, ~0.004 with Hann's neighbour correlation: ±0.015.
    assert 0.035 < rate < 0.065


# --- the envelope --------------------------------------------------------------------------

EMG_FS = 1000.0
SECONDS = 60.0
BANDPASS = signal.butter(4, [20.0, 450.0], btype="bandpass", fs=EMG_FS, output="sos")
T = np.arange(int(SECONDS * EMG_FS)) / EMG_FS


def carrier(k: int, rng: np.random.Generator) -> np.ndarray:
    """EMG-like: white noise band-passed to 20-450 Hz."""
    return np.asarray(signal.sosfilt(BANDPASS, rng.standard_normal((T.size, k)), axis=0))


def random_modulation(rng: np.random.Generator) -> np.ndarray:
    """A 1-3 Hz random drive, 1 ± 0.3 SD (positive throughout in practice)."""
    sos = signal.butter(4, [1.0, 3.0], btype="bandpass", fs=EMG_FS, output="sos")
    z = signal.sosfiltfilt(sos, rng.standard_normal(T.size))
    return np.asarray(1.0 + 0.3 * z / z.std())


def test_envelope_follows_a_2_hz_modulation() -> None:
    rng = np.random.default_rng(5)
    modulation = 1.0 + 0.8 * np.sin(2 * np.pi * 2.0 * T)
    env = emg_envelope(carrier(1, rng)[:, 0] * modulation, EMG_FS, out_fs=100.0)
    assert env.shape == (int(SECONDS * 100),)
    t_env = np.arange(env.size) / 100.0
    r = np.corrcoef(env, 1.0 + 0.8 * np.sin(2 * np.pi * 2.0 * t_env))[0, 1]
    assert r > 0.9


def test_same_modulation_is_coherent_independent_is_not() -> None:
    rng = np.random.default_rng(6)
    muscles = ("BB", "TB")
    sine = (1.0 + 0.8 * np.sin(2 * np.pi * 2.0 * T))[:, None]
    same = inter_participant(carrier(2, rng) * sine, carrier(2, rng) * sine, EMG_FS, muscles)
    assert same.segments == 15 and same.limit == pytest.approx(significance_limit(15))
    at_2hz = same.msc[np.argmin(np.abs(same.f_hz - 2.0))]
    assert np.all(at_2hz > 0.9)  # the line itself
    assert all(v > same.limit for v in same.band_mean.values())  # 3 of 9 bins carry it
    assert same.f_hz.max() <= 10.0

    drive = random_modulation(rng)[:, None]
    broad = inter_participant(carrier(2, rng) * drive, carrier(2, rng) * drive, EMG_FS, muscles)
    assert all(v > 3 * broad.limit for v in broad.band_mean.values())

    apart = inter_participant(
        carrier(2, rng) * random_modulation(rng)[:, None],
        carrier(2, rng) * random_modulation(rng)[:, None],
        EMG_FS,
        muscles,
    )
    assert all(v < apart.limit for v in apart.band_mean.values())
    assert set(apart.to_json()["band_mean"]) == set(muscles)


def test_high_pass_keeps_a_shared_motion_artefact_out() -> None:
    """A large common 2 Hz artefact added to both raw signals (not modulating them) would, once
    rectified, put identical lines at 4 and 8 Hz (|sin| has harmonics of twice its frequency;
    without the high-pass their MSC is > 0.99). The 20 Hz high-pass removes it before
    rectification, so the independently modulated signals stay incoherent there."""
    rng = np.random.default_rng(8)
    artefact = 20.0 * np.sin(2 * np.pi * 2.0 * T)[:, None]  # ≫ the carrier's SD of ~0.6
    a = carrier(2, rng) * random_modulation(rng)[:, None] + artefact
    b = carrier(2, rng) * random_modulation(rng)[:, None] + artefact
    result = inter_participant(a, b, EMG_FS, ("BB", "TB"))
    for line in (2.0, 4.0, 8.0):
        assert np.all(result.msc[np.argmin(np.abs(result.f_hz - line))] < 0.5)


def test_bad_input_raises_value_error_with_a_sentence() -> None:
    rng = np.random.default_rng(9)
    x = rng.standard_normal((1000, 2))
    with pytest.raises(ValueError, match="same shape"):
        coherence(x, x[:900], ENV_FS)
    with pytest.raises(ValueError, match="coherence needs at least 2"):
        coherence(x[:500], x[:500], ENV_FS, segment_s=4.0)
    bad = x.copy()
    bad[3, 0] = np.inf
    with pytest.raises(ValueError, match="NaN or infinite"):
        coherence(bad, x, ENV_FS)
    with pytest.raises(ValueError, match="at least 2 independent segments"):
        significance_limit(1)
    with pytest.raises(ValueError, match="alpha"):
        significance_limit(10, alpha=1.5)
    with pytest.raises(ValueError, match="no frequency bin"):
        band_mean(np.array([0.0, 5.0, 10.0]), np.zeros(3), (1.0, 3.0))
    with pytest.raises(ValueError, match="shorter than one second"):
        emg_envelope(rng.standard_normal(500), EMG_FS)
    with pytest.raises(ValueError, match="high-pass"):
        emg_envelope(rng.standard_normal(500), 30.0)
    with pytest.raises(ValueError, match="flat channel"):
        coherence(np.zeros((1000, 1)), x[:, :1], ENV_FS)
    with pytest.raises(ValueError, match="8 muscles"):
        from_envelopes(x, x, ENV_FS)
