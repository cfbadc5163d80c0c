"""The trial report on stand-in recordings whose engagement and coherence are known.

Three terminal slots on one server clock, each starting at a slightly different time:

- slots 0 and 1: EEG with F3 = 10 µV α (10.4 Hz) + 5 µV β (21.7 Hz), F4 = 10 µV α + 7 µV β,
  so raw β/α is 0.25 and 0.49 (plus a small noise term worked out below); sEMG of eight
  muscles whose amplitude follows one common 1-3 Hz drive, evaluated at each stream's own
  timestamps, so the pair 0-1 is coherent in 1-3 Hz;
- slot 2: EEG without F3 / F4 (so no index) and sEMG driven independently (so its pairs are
  not coherent).
"""

from __future__ import annotations

import json

import numpy as np
import pytest
from scipy import signal  # type: ignore[import-untyped]

from physio.channels import EEG_CHANNELS, MUSCLES
from physio.report import trial_report
from physio.xdf import Stream

EEG_FS, EMG_FS = 250.0, 1000.0
RECORD_S = 20.0
START_S, SECONDS = 101.0, 16.0
NOISE_SD = 0.2
BANDPASS = signal.butter(4, [20.0, 450.0], btype="bandpass", fs=EMG_FS, output="sos")


def drive(t: np.ndarray, seed: int) -> np.ndarray:
    """A smooth 1-3 Hz random drive defined at any time: 12 sines of random frequency/phase."""
    rng = np.random.default_rng(seed)
    freqs, phases = rng.uniform(1.0, 3.0, 12), rng.uniform(0, 2 * np.pi, 12)
    z = np.sin(2 * np.pi * freqs[None, :] * t[:, None] + phases[None, :]).sum(axis=1)
    return np.asarray(1.0 + 0.3 * z / np.sqrt(6.0))  # 12 unit sines have variance 6


def eeg_stream(t_first: float, seed: int, channels: tuple[str, ...] = EEG_CHANNELS) -> Stream:
    rng = np.random.default_rng(seed)
    t = t_first + np.arange(int(RECORD_S * EEG_FS)) / EEG_FS
    alpha = 10.0 * np.sin(2 * np.pi * 10.4 * t)
    cols = []
    for ch in channels:
        a_beta = {"F3": 5.0, "F4": 7.0}.get(ch, 3.0)
        beta = a_beta * np.sin(2 * np.pi * 21.7 * t + 1.0)
        cols.append(alpha + beta + NOISE_SD * rng.standard_normal(t.size))
    return Stream(
        name=f"EEG-{seed}",
        type="EEG",
        channels=channels,
        nominal_srate=EEG_FS,
        timestamps=t,
        samples=np.column_stack(cols),
        synthetic=True,
    )


def emg_stream(t_first: float, seed: int, drive_seed: int) -> Stream:
    rng = np.random.default_rng(seed)
    t = t_first + np.arange(int(RECORD_S * EMG_FS)) / EMG_FS
    carrier = signal.sosfilt(BANDPASS, rng.standard_normal((t.size, len(MUSCLES))), axis=0)
    return Stream(
        name=f"EMG-{seed}",
        type="EMG",
        channels=MUSCLES,
        nominal_srate=EMG_FS,
        timestamps=t,
        samples=carrier * drive(t, drive_seed)[:, None],
        synthetic=False,
    )


def marker_stream(t_first: float) -> Stream:
    labels = np.empty((2, 1), dtype=object)
    labels[0, 0], labels[1, 0] = "trial_start", "trial_end"
    return Stream(
        name="Trials",
        type="Markers",
        channels=("label",),
        nominal_srate=0.0,
        timestamps=np.array([START_S, START_S + SECONDS]),
        samples=labels,
        unit="",
    )


def ratio(a_beta: float, a_alpha: float = 10.0) -> float:
    """Raw β/α in closed form: A²/2 per sine plus white noise's 2σ²/fs per hertz of band."""
    density = 2 * NOISE_SD**2 / EEG_FS
    return (a_beta**2 / 2 + density * 17.0) / (a_alpha**2 / 2 + density * 5.0)


@pytest.fixture(scope="module")
def recordings() -> dict[int, list[Stream]]:
    return {
        0: [marker_stream(100.0), eeg_stream(100.0, 1), emg_stream(100.0, 11, drive_seed=99)],
        1: [eeg_stream(100.013, 2), emg_stream(100.0037, 12, drive_seed=99)],
        2: [eeg_stream(99.5, 3, channels=("Cz", "Pz")), emg_stream(99.8, 13, drive_seed=7)],
    }


@pytest.fixture(scope="module")
def report(recordings: dict[int, list[Stream]]) -> dict[str, object]:
    return trial_report(recordings, start_s=START_S, seconds=SECONDS)


def test_report_has_the_expected_shape_and_is_valid_json(report: dict[str, object]) -> None:
    assert {"synthetic", "engagement", "coherence", "missing"} <= set(report)
    assert report["synthetic"] is True  # the EEG stand-ins say so
    text = json.dumps(report, allow_nan=False)
    assert json.loads(text)["coherence"].keys() == {"0-1", "0-2", "1-2"}


def test_engagement_index_is_the_known_ratio(report: dict[str, object]) -> None:
    engagement = report["engagement"]
    assert isinstance(engagement, dict)
    assert set(engagement) == {"0", "1"}
    for slot in ("0", "1"):
        e = engagement[slot]
        assert e["channels"] == ["F3", "F4"]
        assert e["formula"] == "beta/alpha"
        assert e["raw_mean_3_13"]["F3"] == pytest.approx(ratio(5.0), rel=0.05)
        assert e["raw_mean_3_13"]["F4"] == pytest.approx(ratio(7.0), rel=0.05)
        assert e["raw_mean_3_13"]["F3+F4"] == pytest.approx((ratio(5.0) + ratio(7.0)) / 2, rel=0.05)
        # Stationary signals normalised by their own trial mean sit at 1.
        for ch in ("F3", "F4", "F3+F4"):
            assert e["mean_3_13"][ch] == pytest.approx(1.0, rel=0.05)
        # Windows are centred inside the trial: the first at ~1 s (2 s windows), every 0.5 s.
        times = np.array(e["times_s"])
        assert times[0] == pytest.approx(1.0, abs=0.01)
        assert times[-1] <= SECONDS - 1.0 + 0.01
        np.testing.assert_allclose(np.diff(times), 0.5)
        assert len(e["ei"]["F3"]) == times.size


def test_coherence_of_the_common_drive_and_not_of_the_independent_one(
    report: dict[str, object],
) -> None:
    coherence = report["coherence"]
    assert isinstance(coherence, dict)
    pair = coherence["0-1"]
    assert pair["muscles"] == list(MUSCLES)
    # 16 s in 4 s segments: L = 4, limit 1 - 0.05^(1/3) = 1 - 0.3684 = 0.6316.
    assert pair["segments"] == 4
    assert pair["limit"] == pytest.approx(0.6316, abs=1e-4)
    assert max(pair["f_hz"]) <= 10.0
    assert all(len(pair["msc"][m]) == len(pair["f_hz"]) for m in MUSCLES)
    assert all(pair["band_1_3"][m] > pair["limit"] for m in MUSCLES)
    for other in ("0-2", "1-2"):
        assert all(v < coherence[other]["limit"] for v in coherence[other]["band_1_3"].values())


def test_missing_says_what_could_not_be_computed(report: dict[str, object]) -> None:
    missing = report["missing"]
    assert isinstance(missing, list)
    assert any("slot 2" in m and "F3" in m for m in missing)
    # Slots 0 and 1 have everything: nothing of theirs is missing.
    assert not [m for m in missing if m.startswith(("slot 0", "slot 1"))]


def test_a_single_slot_or_a_short_trial_is_reported_missing_not_raised(
    recordings: dict[int, list[Stream]],
) -> None:
    alone = trial_report({0: recordings[0][1:]}, start_s=START_S, seconds=SECONDS)
    assert alone["coherence"] == {}
    assert any("two slots" in m for m in alone["missing"])
    assert alone["synthetic"] is True

    short = trial_report(
        {k: recordings[k] for k in (0, 1)}, start_s=START_S, seconds=3.5
    )  # 3.5 s: no whole 4 s segment, and no window centred after 2.5 s
    assert short["coherence"] == {} and short["engagement"] == {}
    assert any(m.startswith("coherence 0-1") and "segment" in m for m in short["missing"])
    assert any("no window is centred" in m for m in short["missing"])
    json.dumps(short, allow_nan=False)

    no_eeg = trial_report(
        {0: [recordings[0][2]], 1: [recordings[1][1]]}, start_s=START_S, seconds=SECONDS
    )
    assert no_eeg["synthetic"] is False
    assert any("no EEG stream" in m for m in no_eeg["missing"])
    assert "0-1" in no_eeg["coherence"]


def test_bad_trial_window_raises() -> None:
    with pytest.raises(ValueError, match="positive length"):
        trial_report({}, start_s=0.0, seconds=0.0)
