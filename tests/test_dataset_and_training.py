"""`haptinet dataset` → `haptinet train` → a model file the ILMP runs, end to end (small)."""

from __future__ import annotations

import io
import json
from contextlib import redirect_stdout
from pathlib import Path

import numpy as np
import pytest

from devices.headless import TrialConfig, run_trial
from game.latency import LinkProfile
from haptinet.cli import main
from predictors.dataset import DatasetError, load_dataset, read_manifest
from predictors.features import SERIES
from predictors.model_file import load_model


@pytest.fixture(scope="module")
def dataset(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("ds")
    with redirect_stdout(io.StringIO()):
        assert main(["dataset", "--out", str(out), "--trials", "2", "--coop-trials", "1",
                     "--seconds", "3", "--seed", "5", "--workers", "1"]) == 0  # fmt: skip
    return out


def test_dataset_holds_the_documented_columns_and_a_manifest(dataset: Path):
    manifest = read_manifest(dataset)
    assert len(manifest["trials"]) == 3
    assert manifest["content_sha256"]
    solo, _, coop = manifest["trials"]
    assert solo["users"] == 1 and coop["users"] == 3
    assert coop["predictor"] == "cvmp" and solo["condition"] == "solo"
    for entry in manifest["trials"]:
        assert {"population_seed", "trajectory_seed", "people", "resistance_n"} <= set(entry)
    records = load_dataset(dataset)
    for rec in records:
        n = len(rec.t_s)
        assert n == 300  # 3 s of 100-Hz packets
        assert np.allclose(np.diff(rec.t_s), 0.01)
        assert len(rec.target_x_m) > n  # the target is known ahead
        for name in SERIES:
            assert rec.series[name].shape == (n, rec.users)
    # The recorded proxy is what partners received: it follows the target within centimetres.
    assert (
        np.mean(np.abs(records[0].series["proxy_x_m"][100:, 0] - records[0].target_x_m[100:n]))
        < 0.06
    )


def test_a_tampered_trial_file_is_refused(dataset: Path, tmp_path: Path):
    import shutil

    copy = tmp_path / "copy"
    shutil.copytree(dataset, copy)
    f = copy / read_manifest(copy)["trials"][0]["file"]
    data = bytearray(f.read_bytes())
    data[-10] ^= 0xFF
    f.write_bytes(bytes(data))
    with pytest.raises(DatasetError, match="hash"):
        load_dataset(copy)


def test_train_writes_a_model_the_ilmp_runs(dataset: Path, tmp_path: Path):
    model = tmp_path / "tiny.npz"
    buf = io.StringIO()
    with redirect_stdout(buf):
        assert main(["train", "--data", str(dataset), "--out", str(model), "--epochs", "2",
                     "--hidden", "16,16", "--seed", "3"]) == 0  # fmt: skip
    assert "validation RMS error" in buf.getvalue() and "mm/s" in buf.getvalue()
    bundle = load_model(model)
    assert bundle.proxy.features.channel == "proxy" and bundle.box.features.channel == "box"
    assert len(bundle.proxy.features.x_mean) == bundle.proxy.features.n_inputs
    report = bundle.training["reports"]["proxy"]
    assert report["samples_train"] > 0 and report["val_rms_mm_s"] > 0
    json.dumps(bundle.training)
    m = run_trial(
        TrialConfig(users=2, predictor="ilmp", model_path=str(model), seconds=3.0,
                    link=LinkProfile(delay_ms=30.0)),
        keep_log=False,
    ).metrics  # fmt: skip
    assert m["predictor_stats"]["predictions"] > 0
    assert m["max_rendered_force_n"] < 45.0


def test_train_refuses_a_directory_that_is_not_a_dataset(tmp_path: Path):
    with pytest.raises(SystemExit, match="not a HaptiNet dataset"):
        main(["train", "--data", str(tmp_path), "--out", str(tmp_path / "m.npz")])
