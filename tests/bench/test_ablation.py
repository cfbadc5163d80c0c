"""``haptinet bench ablation`` on a tiny cohort, with the committed models (no training here).

Checks the JSON's shape (every variant, every condition, one value per triad), that the force
ratio, the per-triad slopes, every P value and the Holm adjustment recompute from the stored
per-triad values (bench.stats for the tests themselves, the rest by hand here), that the
committed model files are the variants the names say, and that the table prints the paper's
numbers.
"""

from __future__ import annotations

import argparse
import contextlib
import io
import json
from pathlib import Path
from typing import Any

import pytest

from bench import ablation
from bench.stats import paired
from predictors.registry import load_bundle

GROUPS = 2
LABELS = ["0ms", "30ms", "50ms"]
VARIANTS = [
    "paper",
    "shipped",
    "no_force_input",
    "no_coop_data",
    "no_in_the_loop",
    "no_guard",
    "no_damper_lag",
    "cvmp",
    "shipped_retrained",
]


def parser() -> argparse.ArgumentParser:
    # The common options bench/cli.py adds to every cohort study, then the study's own.
    p = argparse.ArgumentParser()
    p.add_argument("--json", action="store_true")
    p.add_argument("--out", type=Path, default=None)
    p.add_argument("--workers", type=int, default=1)
    p.add_argument("--seed", type=int, default=2026)
    p.add_argument("--groups", type=int, default=10)
    p.add_argument("--seconds", type=float, default=20.0)
    p.add_argument("--no-plot", action="store_true")
    ablation.add_arguments(p)
    return p


@pytest.fixture(scope="module")
def run(tmp_path_factory: pytest.TempPathFactory) -> tuple[dict[str, Any], Path, str]:
    out = tmp_path_factory.mktemp("ablation")
    args = parser().parse_args(
        [
            *("--out", str(out), "--workers", "1", "--groups", str(GROUPS)),
            *("--seconds", "2.5", "--delays-ms", "0,30,50", "--no-intercity"),
        ]
    )
    buf = io.StringIO()
    with contextlib.redirect_stdout(buf):
        assert ablation.run(args) == 0
    result = json.loads((out / "ablation.json").read_text())
    return result, out, buf.getvalue()


def holm_by_hand(ps: list[float]) -> list[float]:
    """Holm (1979) step-down, written out: sort, scale the i-th smallest by (m − i), keep it
    monotone, cap at 1."""
    m = len(ps)
    order = sorted(range(m), key=lambda i: ps[i])
    adjusted = [0.0] * m
    running = 0.0
    for rank, i in enumerate(order):
        running = max(running, min(1.0, (m - rank) * ps[i]))
        adjusted[i] = running
    return adjusted


def test_json_has_every_variant_condition_and_triad(run: tuple[dict[str, Any], Path, str]) -> None:
    result, _, _ = run
    assert list(result["variants"]) == VARIANTS
    assert [c[0] for c in result["conditions"]] == LABELS
    assert result["options"]["groups"] == GROUPS
    assert result["options"]["population_seed"] == ablation.COHORT_SEED
    for v in VARIANTS:
        for label in LABELS:
            row = result["per_triad"][v][label]
            for m in ("position_error_mm", "reversal_overshoot_mm", "force_ratio", "score"):
                assert len(row[m]) == GROUPS
                assert all(x is not None for x in row[m])
            assert result["summary"][v][label]["position_error_mm"]["n"] == GROUPS
    opts = {v: result["variants"][v]["options"] for v in VARIANTS}
    assert opts["paper"] == {"guard": False, "velocity_lag_s": 0.0}
    assert opts["no_guard"] == {"guard": False, "velocity_lag_s": 0.0025}
    assert opts["no_damper_lag"] == {"guard": True, "velocity_lag_s": 0.0}
    assert opts["shipped"] is None and opts["cvmp"] is None
    assert result["variants"]["cvmp"]["predictor"] == "cvmp"
    assert result["variants"]["paper"]["model"] == "predictors/models/ablation/paper.npz"
    # CVMP has no guard to count; a guard-off ILMP never falls back.
    assert result["per_triad"]["cvmp"]["30ms"]["guard_saturated_rate"] == [None] * GROUPS
    assert result["per_triad"]["no_guard"]["50ms"]["fallback_rate"] == [0.0] * GROUPS
    assert "machine" in result and result["paper"]["slope_per_10ms"]["paper"] == 0.009


def test_force_ratio_and_slopes_recompute(run: tuple[dict[str, Any], Path, str]) -> None:
    result, _, _ = run
    for v in VARIANTS:
        by = result["per_triad"][v]
        for label in LABELS:
            for g in range(GROUPS):
                expected = by[label]["resultant_force_n"][g] / by["0ms"]["resultant_force_n"][g]
                assert by[label]["force_ratio"][g] == pytest.approx(expected, rel=1e-12)
        # Least squares through (0, 1): slope = Σ d·(r − 1) / Σ d², d in units of 10 ms.
        for g in range(GROUPS):
            d = [0.0, 3.0, 5.0]
            r = [by[lab]["force_ratio"][g] - 1.0 for lab in LABELS]
            slope = sum(a * b for a, b in zip(d, r, strict=True)) / sum(a * a for a in d)
            assert result["force_ratio_slope_per_triad"][v][g] == pytest.approx(slope, abs=1e-12)


def test_every_p_value_recomputes_from_the_stored_values(
    run: tuple[dict[str, Any], Path, str],
) -> None:
    result, _, _ = run
    rows = result["comparisons"]["vs_shipped"]
    families: dict[tuple[str, str], list[dict[str, Any]]] = {}
    for c in rows:
        families.setdefault((c["measure"], c["condition"]), []).append(c)
    expected_measures = {"position_error_mm", "reversal_overshoot_mm", "force_ratio", "score"}
    assert set(families) == {(m, lab) for m in expected_measures for lab in ("30ms", "50ms")} | {
        ("force_ratio_slope_per_10ms", "0-50ms")
    }
    for (measure, label), family in families.items():
        assert [c["b"] for c in family] == [v for v in VARIANTS if v != "shipped"]
        raw = []
        for c in family:
            assert c["a"] == "shipped" and c["n_a"] == GROUPS
            if measure == "force_ratio_slope_per_10ms":
                a = result["force_ratio_slope_per_triad"]["shipped"]
                b = result["force_ratio_slope_per_triad"][c["b"]]
            else:
                a = result["per_triad"]["shipped"][label][measure]
                b = result["per_triad"][c["b"]][label][measure]
            again = paired(a, b, ("shipped", c["b"]), "wilcoxon")
            assert c["p"] == pytest.approx(again.p, abs=1e-12)
            assert c["statistic"] == pytest.approx(again.statistic, abs=1e-12)
            raw.append(c["p"])
        for c, p in zip(family, holm_by_hand(raw), strict=True):
            assert c["p_adjusted"] == pytest.approx(p, abs=1e-12)
    pvc = result["comparisons"]["paper_vs_cvmp"]
    assert len(pvc) == len(families)
    like = result["comparisons"]["like_for_like"]
    assert len(like) == len(families)
    for c in like:
        assert (c["a"], c["b"]) == ("shipped_retrained", "no_force_input")
        if c["measure"] == "force_ratio_slope_per_10ms":
            a = result["force_ratio_slope_per_triad"]["shipped_retrained"]
            b = result["force_ratio_slope_per_triad"]["no_force_input"]
        else:
            a = result["per_triad"]["shipped_retrained"][c["condition"]][c["measure"]]
            b = result["per_triad"]["no_force_input"][c["condition"]][c["measure"]]
        assert c["p"] == pytest.approx(paired(a, b, ("a", "b"), "wilcoxon").p, abs=1e-12)
    for c in pvc:
        assert (c["a"], c["b"]) == ("cvmp", "paper")
        if c["measure"] == "force_ratio_slope_per_10ms":
            a = result["force_ratio_slope_per_triad"]["cvmp"]
            b = result["force_ratio_slope_per_triad"]["paper"]
        else:
            a = result["per_triad"]["cvmp"][c["condition"]][c["measure"]]
            b = result["per_triad"]["paper"][c["condition"]][c["measure"]]
        assert c["p"] == pytest.approx(paired(a, b, ("cvmp", "paper"), "wilcoxon").p, abs=1e-12)


def test_the_table_prints_the_papers_numbers_and_the_png_is_written(
    run: tuple[dict[str, Any], Path, str],
) -> None:
    _, out, text = run
    assert "paper's ILMP 0.009" in text and "(paper 0.051)" in text
    assert "P = 0.011" in text  # the paper's ILMP > CVMP score claim at 50 ms
    for v in VARIANTS:
        assert v in text
    png = out / "ablation.png"
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert png.stat().st_size > 20_000


def test_committed_models_are_the_variants_their_names_say() -> None:
    models = Path(ablation.__file__).resolve().parent.parent / "predictors/models/ablation"
    inputs = {
        v: load_bundle(models / f"{v}.npz").proxy.features.inputs
        for v in ("paper", "no_force_input", "no_coop_data", "no_in_the_loop", "shipped_retrained")
    }
    assert "handle_force_n" not in inputs["paper"]
    assert "handle_force_n" not in inputs["no_force_input"]
    assert "handle_force_n" in inputs["no_coop_data"]
    assert "handle_force_n" in inputs["no_in_the_loop"]

    def trials(v: str) -> list[tuple[int, int]]:
        ds = load_bundle(models / f"{v}.npz").training["datasets"]
        return [(d["recipe"]["trials"], d["recipe"]["coop_trials"]) for d in ds]

    # Single-user data only (150 trials, no co-op) for paper and no_coop_data; the shipped
    # recipe's datasets for no_force_input; its first round (base) only for no_in_the_loop.
    shipped = load_bundle().training["datasets"]
    assert trials("paper") == trials("no_coop_data") == [(150, 0)]
    assert trials("no_force_input") == [
        (d["recipe"]["trials"], d["recipe"]["coop_trials"]) for d in shipped
    ]
    assert trials("no_in_the_loop") == [(150, 90)]
    assert trials("shipped_retrained") == trials("no_force_input")
    assert "handle_force_n" in inputs["shipped_retrained"]
    assert (models / "README.md").exists()
