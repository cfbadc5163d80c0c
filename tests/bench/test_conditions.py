"""``haptinet bench conditions`` (Fig. 1C-D): short runs, checked against recomputations.

Nothing expected here comes from bench/conditions.py itself: per-triad values are recomputed from
the stored trials, P values from the stored per-triad values with bench.stats (paired) or scipy
(Mann-Whitney), Holm by hand, and the paper's numbers are typed in from its Results.
"""

from __future__ import annotations

import io
import json
from contextlib import redirect_stdout
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from scipy import stats as sps  # type: ignore[import-untyped]

from bench.stats import paired
from haptinet.cli import main

CONDS = ("solo", "visual", "haptic")
MEASURES = ("score", "tracking_mae_cm", "applied_force_norm", "effort_fair_share")
PAIRS = [("solo", "haptic"), ("visual", "haptic"), ("solo", "visual")]


def run(*argv: str) -> tuple[dict[str, Any], str]:
    buf = io.StringIO()
    with redirect_stdout(buf):
        assert main(["bench", "conditions", *argv]) == 0
    text = buf.getvalue()
    return (json.loads(text) if "--json" in argv else {}), text


def holm_by_hand(ps: list[float]) -> list[float]:
    """Holm (1979) step-down, written out: sort, scale by m, m − 1, …, keep the running max."""
    order = sorted(range(len(ps)), key=lambda i: ps[i])
    out = [0.0] * len(ps)
    running = 0.0
    for rank, i in enumerate(order):
        running = max(running, min(1.0, (len(ps) - rank) * ps[i]))
        out[i] = running
    return out


@pytest.fixture(scope="module")
def short(tmp_path_factory: pytest.TempPathFactory) -> tuple[dict[str, Any], Path]:
    out = tmp_path_factory.mktemp("conditions")
    result, _ = run(
        "--json", "--groups", "3", "--trials", "2", "--seconds", "4", "--workers", "1",
        "--out", str(out), "--no-plot",
    )  # fmt: skip
    return result, out


def test_file_options_and_design(short: tuple[dict[str, Any], Path]) -> None:
    result, out = short
    assert json.loads((out / "conditions.json").read_text()) == result
    assert not (out / "conditions.png").exists()
    opts = result["options"]
    assert (opts["groups"], opts["trials"], opts["seconds"]) == (3, 2, 4.0)
    assert (opts["predictor"], opts["resistance_n"], opts["seed"]) == ("cvmp", 10.0, 2026)
    assert result["conditions"] == list(CONDS)
    trials = result["trials"]
    # 3 triads × 2 trials × (3 solo plays + visual + haptic).
    assert len(trials) == 3 * 2 * 5
    for g in range(3):
        for k in range(2):
            sel = [t for t in trials if t["triad"] == g and t["trial"] == k]
            assert sorted(t["condition"] for t in sel) == sorted(
                ["solo"] * 3 + ["visual", "haptic"]
            )
            assert sorted(t["members"] for t in sel if t["condition"] == "solo") == [[0], [1], [2]]
            assert all(t["members"] == [0, 1, 2] for t in sel if t["condition"] != "solo")
            # Same target for every play of a triad's trial.
            assert len({t["trajectory_seed"] for t in sel}) == 1
    # ... and different targets on different trials and triads.
    assert len({t["trajectory_seed"] for t in trials}) == 3 * 2
    assert result["questionnaire"]["reported"] is False


def test_per_triad_values_recomputed_from_trials(short: tuple[dict[str, Any], Path]) -> None:
    result, _ = short
    trials, rows = result["trials"], result["per_triad"]
    assert [r["triad"] for r in rows] == [0, 1, 2]
    for t in trials:
        n = len(t["members"])
        applied = np.array(t["applied_force_n"])
        assert len(applied) == n
        assert np.allclose(t["applied_force_norm"], applied / 10.0)
        assert np.allclose(t["effort_fair_share"], applied / (10.0 / n))
    for r in rows:
        for c in CONDS:
            sel = [t for t in trials if t["triad"] == r["triad"] and t["condition"] == c]
            assert r[c]["trials"] == (6 if c == "solo" else 2)
            assert r[c]["score"] == pytest.approx(sum(t["score"] for t in sel) / len(sel))
            assert r[c]["tracking_mae_cm"] == pytest.approx(
                sum(t["tracking_mae_cm"] for t in sel) / len(sel)
            )
            per_trial = [sum(t["applied_force_norm"]) / len(t["members"]) for t in sel]
            assert r[c]["applied_force_norm"] == pytest.approx(sum(per_trial) / len(sel))


def test_summaries_and_paired_p_values(short: tuple[dict[str, Any], Path]) -> None:
    result, _ = short
    rows = result["per_triad"]
    for m in MEASURES:
        for c in CONDS:
            vals = [r[c][m] for r in rows]
            s = result["summaries"][m][c]
            assert s["n"] == 3
            assert s["mean"] == pytest.approx(np.mean(vals))
            assert s["sd"] == pytest.approx(np.std(vals, ddof=1))
            assert s["ci95"][0] <= s["mean"] <= s["ci95"][1]
        comps = result["comparisons"][m]
        assert [(x["a"], x["b"]) for x in comps] == PAIRS
        for test in ("wilcoxon", "t"):
            ps: list[float] = []
            for x in comps:
                a = [r[x["a"]][m] for r in rows]
                b = [r[x["b"]][m] for r in rows]
                got = x[test]
                try:
                    want = paired(a, b, (x["a"], x["b"]), test)
                except ValueError:
                    assert "error" in got
                    continue
                assert got["p"] == pytest.approx(want.p)
                assert got["statistic"] == pytest.approx(want.statistic)
                assert got["n_a"] == got["n_b"] == 3
                # change % by hand: b's mean relative to a's.
                assert got["change_pct"] == pytest.approx(
                    100 * (np.mean(b) - np.mean(a)) / abs(np.mean(a))
                )
                ps.append(got["p"])
            adjusted = [x[test]["p_adjusted"] for x in comps if "error" not in x[test]]
            assert adjusted == pytest.approx(holm_by_hand(ps))


def test_conditions_are_what_the_protocol_says(short: tuple[dict[str, Any], Path]) -> None:
    result, _ = short
    for r in result["per_triad"]:
        solo, visual, haptic = (r[c]["applied_force_norm"] for c in CONDS)
        # Visual co-op: every user drags a box of their own against R, as alone.
        assert visual == pytest.approx(solo, rel=0.2)
        # Haptic co-op: three hands share one box, so each carries far less than R.
        assert haptic < 0.6 * solo


def test_paper_numbers_in_json_and_table(tmp_path: Path) -> None:
    _, text = run(
        "--groups", "2", "--trials", "1", "--seconds", "3", "--workers", "1",
        "--out", str(tmp_path),
    )  # fmt: skip
    assert (tmp_path / "conditions.png").stat().st_size > 10_000
    result = json.loads((tmp_path / "conditions.json").read_text())
    paper = result["paper"]["comparisons"]
    assert paper["score"]["haptic_vs_solo"]["change_pct"] == 24.0
    assert paper["score"]["haptic_vs_solo"]["p"] == 0.001
    assert paper["score"]["haptic_vs_visual"]["change_pct"] == 22.0
    assert paper["score"]["haptic_vs_visual"]["p"] == 0.005
    assert paper["tracking_mae_cm"]["haptic_vs_visual"]["p_text"] == "P < 0.001"
    assert paper["score"]["visual_vs_solo"]["significant"] is False
    for needle in ("+24 %", "+22 %", "P = 0.001", "P = 0.005", "P < 0.001", "n = 2 triads",
                   "Wilcoxon", "questionnaire"):  # fmt: skip
        assert needle in text
    assert "between_groups" in result and "skipped" in result["between_groups"]


def test_between_groups_matches_scipy(tmp_path: Path) -> None:
    result, _ = run(
        "--json", "--groups", "6", "--trials", "1", "--seconds", "2", "--workers", "1",
        "--out", str(tmp_path), "--no-plot",
    )  # fmt: skip
    rows, bg = result["per_triad"], result["between_groups"]
    assert bg["triads"] == {"solo": [0, 1], "visual": [2, 3], "haptic": [4, 5]}
    for m in MEASURES:
        vals = bg["values"]
        # G1: the 6 members of triads 0-1 as individual participants; G2, G3: one per triad.
        assert vals["solo"][m] == pytest.approx(
            [mem[m] for r in rows[:2] for mem in r["solo"]["members"]]
        )
        assert vals["visual"][m] == pytest.approx([r["visual"][m] for r in rows[2:4]])
        assert vals["haptic"][m] == pytest.approx([r["haptic"][m] for r in rows[4:]])
        ps = []
        for x, (a, b) in zip(bg["comparisons"][m], PAIRS, strict=True):
            want = sps.mannwhitneyu(vals[b][m], vals[a][m], alternative="two-sided")
            assert x["mannwhitney"]["p"] == pytest.approx(min(1.0, want.pvalue))
            ps.append(x["mannwhitney"]["p"])
        got = [x["mannwhitney"]["p_adjusted"] for x in bg["comparisons"][m]]
        assert got == pytest.approx(holm_by_hand(ps))


def test_refuses_a_single_triad(tmp_path: Path) -> None:
    with pytest.raises(SystemExit, match="at least 2"):
        main(["bench", "conditions", "--groups", "1", "--out", str(tmp_path)])
