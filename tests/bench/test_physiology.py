"""``haptinet bench physiology`` on a small cohort: the result says SYNTHETIC everywhere it is
read, follows from the seed alone, and its figures are the analyses' (recomputed here)."""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np
import pytest

from bench import physiology


def args(out: Path, **kw: object) -> argparse.Namespace:
    base = dict(
        seed=7,
        groups=2,
        trials=1,
        seconds=14.0,
        resistance=10.0,
        workers=1,
        json=False,
        out=out,
        no_plot=True,
    )
    base.update(kw)
    return argparse.Namespace(**base)


def test_bench_physiology_is_synthetic_deterministic_and_recomputable(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    assert physiology.run(args(tmp_path / "a")) == 0
    table = capsys.readouterr().out
    assert "SYNTHETIC" in table
    a = json.loads((tmp_path / "a" / "physiology.json").read_text())
    assert a["synthetic"] is True and "SYNTHETIC" in a["signals"]
    assert physiology.run(args(tmp_path / "b")) == 0
    b = json.loads((tmp_path / "b" / "physiology.json").read_text())
    assert a["comparison"] == b["comparison"]  # virtual time, seeded: the same figures
    # The table's per-muscle means are the per-dyad 1-3 Hz means averaged over the dyads.
    rows = a["coherence_per_trial"]
    for muscle in ("BB", "LD"):
        for cond in ("solo", "coop"):
            values = [r["band_1_3"][muscle] for r in rows if r["condition"] == cond]
            assert len(values) == 2
            got = a["comparison"]["coherence"][muscle][cond]["mean"]
            assert got == pytest.approx(float(np.mean(values)))
    # The paired tests ran on one value per participant (EI) and per dyad (coherence).
    assert a["comparison"]["ei"]["F3"]["wilcoxon"]["n_a"] == 4
    assert a["comparison"]["coherence"]["BB"]["wilcoxon"]["n_a"] == 2
    # A different cohort seed gives different figures.
    assert physiology.run(args(tmp_path / "c", seed=8)) == 0
    c = json.loads((tmp_path / "c" / "physiology.json").read_text())
    assert c["comparison"] != a["comparison"]
