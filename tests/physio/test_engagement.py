"""The engagement index recovers what sinusoids of known amplitude put in.

A sine of amplitude A carries power A²/2, so EEG built from sines at θ, α and β frequencies
has β/α = A_β² / A_α² and β/(α+θ) = A_β² / (A_α² + A_θ²) in closed form; white noise of
variance σ² adds 2σ²/fs per hertz of band (one-sided density). The frequencies are off the
1 Hz bin grid (6.3, 10.4, 21.7 Hz) so spectral leakage is exercised, but each lies ≥ 2 Hz
inside its band, where Hamming sidelobes are below -40 dB. Tolerance: 5 % on every window.
"""

from __future__ import annotations

import numpy as np
import pytest
from scipy import signal  # type: ignore[import-untyped]

from physio.channels import BANDS
from physio.engagement import (
    EngagementSeries,
    band_powers,
    engagement_series,
    normalise,
    span_mean,
)

FS = 250.0
RTOL = 0.05
F_THETA, F_ALPHA, F_BETA = 6.3, 10.4, 21.7
# Small against the sines: the sine × noise cross-term of a periodogram fluctuates by about
# 2·sqrt(noise power near the line / line power) per segment, ~1 % here, well inside 5 %.
NOISE_SD = 0.2


def sines(t: np.ndarray, a_theta: float, a_alpha: float, a_beta: float) -> np.ndarray:
    out = (
        a_theta * np.sin(2 * np.pi * F_THETA * t + 0.3)
        + a_alpha * np.sin(2 * np.pi * F_ALPHA * t + 1.1)
        + a_beta * np.sin(2 * np.pi * F_BETA * t + 2.0)
    )
    return np.asarray(out, dtype=np.float64)


def expected(a_theta: float, a_alpha: float, a_beta: float) -> tuple[float, float]:
    """(β/α, β/(α+θ)) from the amplitudes and the noise, worked in closed form."""
    density = 2 * NOISE_SD**2 / FS  # one-sided PSD of white noise, µV²/Hz
    theta = a_theta**2 / 2 + density * 4.0  # 4-8 Hz
    alpha = a_alpha**2 / 2 + density * 5.0  # 8-13 Hz
    beta = a_beta**2 / 2 + density * 17.0  # 13-30 Hz
    return beta / alpha, beta / (alpha + theta)


def eeg(seconds: float, amps: list[tuple[float, float, float]], seed: int = 0) -> np.ndarray:
    rng = np.random.default_rng(seed)
    t = np.arange(round(seconds * FS)) / FS
    cols = [sines(t, *a) + NOISE_SD * rng.standard_normal(t.size) for a in amps]
    return np.column_stack(cols)


F3_AMPS = (8.0, 10.0, 6.0)  # β/α = 0.36, β/(α+θ) ≈ 0.22
F4_AMPS = (4.0, 6.0, 7.0)  # β/α ≈ 1.36, β/(α+θ) ≈ 0.94


@pytest.mark.parametrize("formula, which", [("beta/alpha", 0), ("beta/(alpha+theta)", 1)])
def test_known_index_recovered_per_channel_in_every_window(formula: str, which: int) -> None:
    x = eeg(12.0, [F3_AMPS, F4_AMPS])
    s = engagement_series(x, FS, t0_s=0.0, formula=formula)  # type: ignore[arg-type]
    assert s.channels == ("F3", "F4")
    assert s.ei.shape == (len(s.times_s), 2)
    for ch, amps in (("F3", F3_AMPS), ("F4", F4_AMPS)):
        want = expected(*amps)[which]
        np.testing.assert_allclose(s.channel(ch), want, rtol=RTOL)
    # The two channels differ by far more than the tolerance: columns are not mixed up.
    assert expected(*F4_AMPS)[which] / expected(*F3_AMPS)[which] > 2


def test_window_times_are_centres_after_trial_start() -> None:
    x = eeg(10.0, [F3_AMPS, F4_AMPS])
    s = engagement_series(x, FS, t0_s=-1.5, window_s=2.0, step_s=0.5)
    # The first window spans samples [0, 2 s): centre 1 s after sample 0, i.e. -0.5 s.
    assert s.times_s[0] == pytest.approx(-0.5)
    np.testing.assert_allclose(np.diff(s.times_s), 0.5)
    # Windows of 2 s every 0.5 s in 10 s: (10 - 2) / 0.5 + 1 = 17.
    assert s.times_s.size == 17
    assert s.times_s[-1] == pytest.approx(-1.5 + 9.0)


def test_a_step_in_the_index_shows_at_the_right_time() -> None:
    step_at = 7.0  # seconds after the trial's start
    t0 = -1.0  # the recording starts 1 s before the trial
    t = np.arange(round(16.0 * FS)) / FS + t0
    rng = np.random.default_rng(3)
    # β amplitude 5 before the step, 12 after; α fixed at 10: β/α 0.25 then 1.44.
    a_beta = np.where(t < step_at, 5.0, 12.0)
    x = (
        10.0 * np.sin(2 * np.pi * F_ALPHA * t)
        + a_beta * np.sin(2 * np.pi * F_BETA * t)
        + NOISE_SD * rng.standard_normal(t.size)
    )
    s = engagement_series(np.column_stack([x, x]), FS, t0_s=t0)
    before, _ = expected(0.0, 10.0, 5.0)
    after, _ = expected(0.0, 10.0, 12.0)
    ei = s.channel("F3")
    whole_before = s.times_s + s.window_s / 2 <= step_at
    whole_after = s.times_s - s.window_s / 2 >= step_at
    assert whole_before.sum() >= 8 and whole_after.sum() >= 8
    np.testing.assert_allclose(ei[whole_before], before, rtol=RTOL)
    np.testing.assert_allclose(ei[whole_after], after, rtol=RTOL)
    # Where the series crosses half-way between the two levels: within one step of the step.
    crossing = s.times_s[np.argmax(ei > (before + after) / 2)]
    assert abs(crossing - step_at) <= s.step_s


def test_band_powers_agree_with_scipy_welch() -> None:
    """Ours goes through MNE; scipy's Welch with the same segments must give the same numbers.

    Tolerance: 1e-6 relative (the two differ only in floating-point order)."""
    rng = np.random.default_rng(7)
    # Coloured noise (1/f-ish, as EEG is) so every band has a different level.
    x = signal.lfilter([1.0], [1.0, -0.9], rng.standard_normal((int(20 * FS), 3)), axis=0)
    ours = band_powers(x, FS, segment_s=1.0)
    f, psd = signal.welch(
        x, fs=FS, window="hamming", nperseg=250, noverlap=125, detrend="constant", axis=0
    )
    df = f[1] - f[0]
    for band, (low, high) in BANDS.items():
        want = psd[(f >= low) & (f < high)].sum(axis=0) * df
        np.testing.assert_allclose(ours[band], want, rtol=1e-6)
    # And the integration is of power: a sine of amplitude 4 at 10.4 Hz gives α ≈ 4²/2 = 8.
    t = np.arange(int(20 * FS)) / FS
    alone = band_powers(4.0 * np.sin(2 * np.pi * F_ALPHA * t), FS)
    assert alone["alpha"][0] == pytest.approx(8.0, rel=0.01)


def test_normalise_divides_by_the_participants_mean_over_all_trials() -> None:
    # Two trials of one participant: "Solo" with β/α = 0.25·k, "Co-op" with 0.49·k (α fixed).
    solo = engagement_series(eeg(10.0, [(0.0, 10.0, 5.0)] * 2, seed=1), FS, t0_s=0.0)
    coop = engagement_series(eeg(10.0, [(0.0, 10.0, 7.0)] * 2, seed=2), FS, t0_s=0.0)
    r_solo, _ = expected(0.0, 10.0, 5.0)
    r_coop, _ = expected(0.0, 10.0, 7.0)
    mean = (r_solo + r_coop) / 2  # the same number of windows in each trial
    n_solo, n_coop = normalise([solo, coop])
    assert n_solo.normalised and n_coop.normalised
    np.testing.assert_allclose(n_solo.ei, r_solo / mean, rtol=RTOL)
    np.testing.assert_allclose(n_coop.ei, r_coop / mean, rtol=RTOL)
    assert r_solo / mean < 1 < r_coop / mean
    # Un-normalising gives back the raw series.
    np.testing.assert_allclose(n_solo.ei * np.array(n_solo.normaliser), solo.ei, rtol=1e-12)


def test_span_mean_over_windows_centred_in_the_span_and_bilateral() -> None:
    times = np.arange(0.0, 16.0, 1.0)  # centres 0, 1, ..., 15 s
    f3 = np.arange(16.0)  # 0, 1, ..., 15
    f4 = 2.0 * np.ones(16)
    s = EngagementSeries(
        channels=("F3", "F4"),
        times_s=times,
        ei=np.column_stack([f3, f4]),
        formula="beta/alpha",
        window_s=2.0,
        step_s=1.0,
    )
    got = span_mean(s)
    # Centres 3..13 inclusive: F3 values 3..13, mean 8.
    assert got["F3"] == pytest.approx(8.0)
    assert got["F4"] == pytest.approx(2.0)
    assert got["F3+F4"] == pytest.approx(5.0)
    assert span_mean(s, (14.5, 20.0))["F3"] == pytest.approx(15.0)
    only_f3 = EngagementSeries(("F3",), times, f3[:, None], "beta/alpha", 2.0, 1.0)
    assert "F3+F4" not in span_mean(only_f3)


def test_picks_f3_f4_out_of_a_montage() -> None:
    x = eeg(6.0, [(0.0, 10.0, 1.0), F3_AMPS, (0.0, 10.0, 2.0), F4_AMPS])
    s = engagement_series(x, FS, t0_s=0.0, channels=("Fz", "F3", "Pz", "F4"))
    assert s.channels == ("F3", "F4")
    np.testing.assert_allclose(s.channel("F4"), expected(*F4_AMPS)[0], rtol=RTOL)


def test_bad_input_raises_value_error_with_a_sentence() -> None:
    good = eeg(6.0, [F3_AMPS, F4_AMPS])
    with pytest.raises(ValueError, match="shorter than one 2 s window"):
        engagement_series(good[: int(1.5 * FS)], FS, t0_s=0.0)
    bad = good.copy()
    bad[10, 1] = np.nan
    with pytest.raises(ValueError, match="NaN or infinite"):
        engagement_series(bad, FS, t0_s=0.0)
    with pytest.raises(ValueError, match="no F4 channel"):
        engagement_series(good, FS, t0_s=0.0, channels=("F3", "Cz"))
    with pytest.raises(ValueError, match="below 60 Hz"):
        engagement_series(good, 50.0, t0_s=0.0)
    with pytest.raises(ValueError, match="unknown engagement formula"):
        engagement_series(good, FS, t0_s=0.0, formula="alpha/beta")  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="2 channel labels"):
        engagement_series(good[:, :1].repeat(3, axis=1), FS, t0_s=0.0)
    with pytest.raises(ValueError, match="flat or disconnected"):
        engagement_series(np.column_stack([good[:, 0], np.zeros(len(good))]), FS, t0_s=0.0)
    with pytest.raises(ValueError, match="at least one"):
        normalise([])
    s = engagement_series(good, FS, t0_s=0.0)
    with pytest.raises(ValueError, match="no window is centred"):
        span_mean(s, (30.0, 40.0))
    with pytest.raises(ValueError, match="already normalised"):
        normalise(normalise([s]))
