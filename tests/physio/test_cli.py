"""``haptinet physio engagement`` and ``coherence`` on XDF files written here with known
content (sines of set amplitudes; EMG with a shared or an independent drive)."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from scipy import signal  # type: ignore[import-untyped]

from haptinet.cli import main
from physio.channels import MUSCLES
from physio.xdf import Stream, markers, write_xdf

T0 = 1000.0
SECONDS = 16.0


def eeg_file(path: Path, beta_amp: float, synthetic: bool = False) -> None:
    fs = 250.0
    t = T0 - 1.0 + np.arange(int((SECONDS + 2) * fs)) / fs
    # α: 10 Hz at amplitude 10 (power 50); β: 20 Hz (power beta_amp² / 2), on F3 and F4.
    x = 10.0 * np.sin(2 * np.pi * 10.0 * t) + beta_amp * np.sin(2 * np.pi * 20.0 * t)
    eeg = Stream("a-eeg", "EEG", ("F3", "F4"), fs, t, np.column_stack([x, x]), synthetic=synthetic)
    write_xdf(
        path,
        [eeg, markers("haptinet-trial", [(T0, "trial_start")])],
        info={"t0": repr(T0), "seconds": repr(SECONDS), "trial": "1"},
    )


def test_engagement_of_two_trials_is_normalised_over_both(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    # Raw β/α: (5²/2)/(10²/2) = 0.25 and (10²/2)/(10²/2) = 1; over both, the mean is 0.625, so
    # the normalised values are 0.4 and 1.6.
    eeg_file(tmp_path / "a.xdf", 5.0)
    eeg_file(tmp_path / "b.xdf", 10.0, synthetic=True)
    assert (
        main(["physio", "engagement", str(tmp_path / "a.xdf"), str(tmp_path / "b.xdf"), "--json"])
        == 0
    )
    out = json.loads(capsys.readouterr().out)
    assert out["synthetic"] is True and out["formula"] == "beta/alpha"
    a, b = (t["mean_3_13"] for t in out["trials"])
    for key in ("F3", "F4", "F3+F4"):
        assert a[key] == pytest.approx(0.4, rel=0.05)
        assert b[key] == pytest.approx(1.6, rel=0.05)
    # The table says the signals are synthetic when a file says so.
    assert main(["physio", "engagement", str(tmp_path / "b.xdf")]) == 0
    assert "SYNTHETIC" in capsys.readouterr().out


def emg_file(path: Path, drive: np.ndarray, seed: int) -> None:
    fs = 1000.0
    n = drive.size
    rng = np.random.default_rng(seed)
    sos = signal.butter(4, [20.0, 450.0], btype="bandpass", fs=fs, output="sos")
    carrier = signal.sosfilt(sos, rng.standard_normal((n, len(MUSCLES))), axis=0)
    t = T0 - 1.5 + np.arange(n) / fs
    emg = Stream("a-emg", "EMG", MUSCLES, fs, t, carrier * drive[:, None])
    write_xdf(path, [emg], info={"t0": repr(T0), "seconds": repr(SECONDS), "trial": "1"})


def slow_drive(rng: np.random.Generator, n: int) -> np.ndarray:
    sos = signal.butter(4, [1.0, 3.0], btype="bandpass", fs=1000.0, output="sos")
    d = signal.sosfiltfilt(sos, rng.standard_normal(n))
    return np.asarray(1.0 + 0.8 * d / np.max(np.abs(d)))


def test_coherence_between_two_terminals_is_high_with_a_shared_drive_only(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    n = int((SECONDS + 3) * 1000)
    rng = np.random.default_rng(4)
    shared = slow_drive(rng, n)
    emg_file(tmp_path / "0.xdf", shared, 1)
    emg_file(tmp_path / "1.xdf", shared, 2)
    emg_file(tmp_path / "2.xdf", slow_drive(rng, n), 3)
    files = [str(tmp_path / f"{k}.xdf") for k in range(3)]
    assert main(["physio", "coherence", *files, "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert sorted(k for k in out if k != "missing") == ["0-1", "0-2", "1-2"]
    # 16 s in 4-s segments: L = 4, the 95 % limit 1 - 0.05^(1/3) = 0.632.
    limit = out["0-1"]["limit"]
    assert limit == pytest.approx(1 - 0.05 ** (1 / 3), abs=1e-6)
    assert all(v > limit for v in out["0-1"]["band_1_3"].values())
    assert np.mean(list(out["0-2"]["band_1_3"].values())) < limit / 1.5
    with pytest.raises(SystemExit, match="at least two"):  # one terminal: nothing to pair
        main(["physio", "coherence", files[0]])


def test_a_file_that_is_not_a_recording_is_a_clear_error(tmp_path: Path) -> None:
    bad = tmp_path / "x.xdf"
    bad.write_bytes(b"not xdf")
    with pytest.raises(SystemExit) as exc:
        main(["physio", "engagement", str(bad)])
    assert str(bad) in str(exc.value)
