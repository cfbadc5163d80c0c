"""``haptinet bench intercity`` on a tiny cohort: the JSON's shape and that its statistics are
what bench.stats gives on the per-triad values it stores, recomputed here from the raw trials."""

from __future__ import annotations

import argparse
import contextlib
import json
from itertools import combinations
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from bench import intercity, stats

GROUPS = 3
TRIALS = 1
SECONDS = 3.0
CONDITIONS = ["Solo", "Co-op 1", "Co-op 2"]


def _args(out: Path, no_plot: bool) -> argparse.Namespace:
    parser = argparse.ArgumentParser()
    # The common options bench/cli.py adds, then the study's own.
    parser.add_argument("--json", action="store_true")
    parser.add_argument("--out", type=Path)
    parser.add_argument("--workers", type=int, default=1)
    parser.add_argument("--seed", type=int, default=2026)
    parser.add_argument("--groups", type=int, default=10)
    parser.add_argument("--seconds", type=float, default=20.0)
    parser.add_argument("--no-plot", action="store_true")
    intercity.add_arguments(parser)
    argv = [
        "--out",
        str(out),
        "--groups",
        str(GROUPS),
        "--trials",
        str(TRIALS),
        "--seconds",
        str(SECONDS),
    ]
    return parser.parse_args(argv + (["--no-plot"] if no_plot else []))


@pytest.fixture(scope="module")
def run(tmp_path_factory: pytest.TempPathFactory) -> tuple[dict[str, Any], str, Path]:
    out = tmp_path_factory.mktemp("intercity")
    capture = out / "stdout.txt"
    with capture.open("w") as fh, contextlib.redirect_stdout(fh):
        assert intercity.run(_args(out, no_plot=False)) == 0
    return json.loads((out / "intercity.json").read_text()), capture.read_text(), out


def test_defaults_are_the_papers_cohort() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("--groups", type=int, default=10)
    intercity.add_arguments(parser)
    args = parser.parse_args([])
    assert args.groups == 16  # 48 participants = 16 triads
    assert args.trials == 3


def test_trials_follow_the_protocol(run: tuple[dict[str, Any], str, Path]) -> None:
    data, _, _ = run
    trials = data["trials"]
    # Per triad: baseline 3 solo members; training and post-test 3 solo + 2 triad trials.
    assert len(trials) == GROUPS * TRIALS * (3 + 2 * (3 + 2))
    for g in range(GROUPS):
        mine = [t for t in trials if t["group"] == g]
        assert {(t["phase"], t["condition"]) for t in mine} == {
            ("baseline", "Solo"),
            *((p, c) for p in ("training", "post-test") for c in CONDITIONS),
        }
        for t in mine:
            if t["condition"] == "Solo":
                assert len(t["members"]) == 1 and t["predictor"] is None
            else:
                assert t["members"] == [0, 1, 2]
                assert t["predictor"] == {"Co-op 1": "cvmp", "Co-op 2": "ilmp"}[t["condition"]]
        # Each session's order is a permutation of the three conditions.
        for phase in ("training", "post-test"):
            assert sorted(data["triads"][g]["order"][phase]) == sorted(CONDITIONS)
    # Every trial has its own noise seed.
    assert len({t["seed"] for t in trials}) == len(trials)
    links = {tuple(x["between"]): x["profile"] for x in data["protocol"]["links"]}
    assert links == {
        ("A", "B"): "intercity-ab",
        ("A", "C"): "intercity-ac",
        ("B", "C"): "intercity-bc",
    }


def _triad_value(trials: list[dict[str, Any]], g: int, phase: str, cond: str, key: str) -> float:
    """Recompute one triad value from the raw trials (written independently of the module)."""
    mine = [t for t in trials if t["group"] == g]
    base = [t for t in mine if t["phase"] == "baseline"]
    ref = (
        sum(
            sum(t["applied_force_n"][0] for t in base if t["members"] == [m])
            / sum(1 for t in base if t["members"] == [m])
            for m in range(3)
        )
        / 3
    )
    sel = [t for t in mine if t["phase"] == phase and t["condition"] == cond]
    if key == "f_h_norm":
        forces = [f for t in sel for f in t["applied_force_n"]]  # equal trials per member
        return sum(forces) / len(forces) / ref
    if key == "f_res_norm":
        return sum(t["resultant_force_n"] for t in sel) / len(sel) / ref
    return sum(t[key] for t in sel) / len(sel)


def test_per_triad_values_come_from_the_trials(run: tuple[dict[str, Any], str, Path]) -> None:
    data, _, _ = run
    for g, triad in enumerate(data["triads"]):
        for phase, conds in data["protocol"]["phases"].items():
            for cond in conds:
                for key in intercity.MEASURES:
                    expected = _triad_value(data["trials"], g, phase, cond, key)
                    assert triad["phases"][phase][cond][key] == pytest.approx(expected, rel=1e-9)
        # The baseline normalises itself: mean baseline |F_h| over the reference is 1.
        assert triad["phases"]["baseline"]["Solo"]["f_h_norm"] == pytest.approx(1.0)


def _col(data: dict[str, Any], phase: str, cond: str, key: str) -> list[float]:
    return [
        _triad_value(data["trials"], g, phase, cond, key) for g in range(data["options"]["groups"])
    ]


def test_statistics_match_a_recomputation(run: tuple[dict[str, Any], str, Path]) -> None:
    data, _, _ = run
    for key in intercity.MEASURES:
        for phase in ("training", "post-test"):
            cols = {c: _col(data, phase, c, key) for c in CONDITIONS}
            entry = data["comparisons"][key][phase]
            for c in CONDITIONS:
                s = data["summaries"][key][phase][c]
                assert s["n"] == GROUPS
                assert s["mean"] == pytest.approx(float(np.mean(cols[c])), rel=1e-9)
                assert s["sd"] == pytest.approx(float(np.std(cols[c], ddof=1)), rel=1e-9, abs=1e-12)
            try:
                anova = stats.rm_anova(cols)
            except ValueError:
                assert "error" in entry["anova"]
            else:
                assert entry["anova"]["p"] == pytest.approx(anova.p, rel=1e-9, abs=1e-15)
                assert entry["anova"]["n_subjects"] == GROUPS
            try:
                raw = [
                    stats.paired(cols[a], cols[b], (a, b), "t")
                    for a, b in combinations(CONDITIONS, 2)
                ]
            except ValueError:
                assert "error" in entry["posthoc"]
                continue
            # Holm by hand over the three raw P values.
            ps = [c.p for c in raw]
            order = sorted(range(3), key=lambda i: ps[i])
            adj = [0.0] * 3
            running = 0.0
            for rank, i in enumerate(order):
                running = max(running, min(1.0, (3 - rank) * ps[i]))
                adj[i] = running
            got = {(c["a"], c["b"]): c for c in entry["posthoc"]}
            assert set(got) == {("Solo", "Co-op 1"), ("Solo", "Co-op 2"), ("Co-op 1", "Co-op 2")}
            for cmp, p_adj in zip(raw, adj, strict=True):
                row = got[(cmp.a, cmp.b)]
                assert row["p"] == pytest.approx(cmp.p, rel=1e-9)
                assert row["p_adjusted"] == pytest.approx(p_adj, rel=1e-9)
                assert row["n_a"] == row["n_b"] == GROUPS


def test_table_prints_the_papers_numbers(run: tuple[dict[str, Any], str, Path]) -> None:
    data, text, _ = run
    assert "16 triads" in text and "48 participants" in text
    assert "(<0.001)" in text and "(ns)" in text
    assert "no opinions" in text
    assert data["paper"]["measures"]["f_res_norm"]["training"]["posthoc"]["Solo vs Co-op 2"] == (
        "ns"
    )
    assert data["paper"]["link_delay_ms"] == {"A-B": 34.5, "A-C": 40.1, "B-C": 43.8}
    assert data["options"]["trials"] == TRIALS and data["options"]["groups"] == GROUPS


def test_png_is_written(run: tuple[dict[str, Any], str, Path]) -> None:
    _, _, out = run
    png = out / "intercity.png"
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert png.stat().st_size > 20_000


def test_too_few_groups_is_refused(tmp_path: Path) -> None:
    args = _args(tmp_path, no_plot=True)
    args.groups = 1  # one triad: no RM-ANOVA over subjects
    with pytest.raises(SystemExit):
        intercity.run(args)
    assert not (tmp_path / "intercity.json").exists()
