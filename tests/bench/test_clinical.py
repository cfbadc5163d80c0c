"""``haptinet bench clinical`` (Fig. 5): design, per-unit values and every P, recomputed here."""

from __future__ import annotations

import io
import json
from contextlib import redirect_stdout
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from scipy import stats  # type: ignore[import-untyped]

from bench import clinical
from devices.people.population import sample_cohort
from devices.people.practice import DEFAULT_LAW
from haptinet.cli import main

GROUPS, BASE, TRAIN = 2, 1, 2
ARGS = (
    "bench", "clinical", "--groups", str(GROUPS), "--baseline-trials", str(BASE),
    "--training-trials", str(TRAIN), "--seconds", "3", "--workers", "1",
)  # fmt: skip


def _run(*argv: str) -> str:
    buf = io.StringIO()
    with redirect_stdout(buf):
        assert main(list(argv)) == 0
    return buf.getvalue()


@pytest.fixture(scope="module")
def result(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Any]:
    out = tmp_path_factory.mktemp("clinical")
    data: dict[str, Any] = json.loads(_run(*ARGS, "--json", "--no-plot", "--out", str(out)))
    assert json.loads((out / "clinical.json").read_text()) == data
    assert not (out / "clinical.png").exists()
    return data


def _phase_means(trials: list[dict[str, Any]]) -> dict[tuple[str, str, str, str], list[float]]:
    """Per-unit phase means from the raw trials, written independently of bench.clinical."""
    out: dict[tuple[str, str, str, str], list[float]] = {}
    n = 3 * GROUPS
    for phase in ("baseline", "training"):
        for measure in ("score", "tracking_mae_cm", "applied_force_n"):
            # Solo group: patients n … 2n − 1.
            solo = []
            for p in range(n, 2 * n):
                ts = [t for t in trials if t["phase"] == phase and t["patients"] == [p]]
                v = [t[measure][0] if measure == "applied_force_n" else t[measure] for t in ts]
                solo.append(float(np.mean(v)))
            out[("solo", phase, measure, "patient")] = solo
            coop_patient = []
            for p in range(n):
                ts = [t for t in trials if t["group"] == "coop" and t["phase"] == phase]
                v = []
                for t in ts:
                    if p in t["patients"]:
                        i = t["patients"].index(p)
                        v.append(t[measure][i] if measure == "applied_force_n" else t[measure])
                coop_patient.append(float(np.mean(v)))
            out[("coop", phase, measure, "patient")] = coop_patient
            triads = [float(np.mean(coop_patient[3 * g : 3 * g + 3])) for g in range(GROUPS)]
            out[("coop", phase, measure, "triad")] = triads
    return out


def test_design_counts_and_phases(result: dict[str, Any]) -> None:
    trials = result["trials"]
    n = 3 * GROUPS
    solo = [t for t in trials if t["group"] == "solo"]
    coop = [t for t in trials if t["group"] == "coop"]
    # Solo: every patient alone in every trial; Co-op: alone at baseline, triads in training.
    assert len(solo) == n * (BASE + TRAIN)
    assert all(len(t["patients"]) == 1 for t in solo)
    assert sorted({t["patients"][0] for t in solo}) == list(range(n, 2 * n))
    coop_base = [t for t in coop if t["phase"] == "baseline"]
    coop_train = [t for t in coop if t["phase"] == "training"]
    assert len(coop_base) == n * BASE and all(len(t["patients"]) == 1 for t in coop_base)
    assert len(coop_train) == GROUPS * TRAIN
    assert {tuple(t["patients"]) for t in coop_train} == {(0, 1, 2), (3, 4, 5)}
    # Between-subjects: nobody in both groups.
    assert not {p for t in solo for p in t["patients"]} & {p for t in coop for p in t["patients"]}
    assert {t["trial"] for t in trials if t["phase"] == "baseline"} == set(range(BASE))
    assert {t["trial"] for t in trials if t["phase"] == "training"} == set(
        range(BASE, BASE + TRAIN)
    )
    s = result["summary"]
    assert s["score"]["solo"]["baseline"]["n"] == n
    assert s["score"]["coop"]["training"]["n"] == GROUPS  # triads, as the paper's dots
    assert s["applied_force_n"]["coop"]["training"]["n"] == n  # patients
    assert s["score"]["coop"]["baseline_patients"]["n"] == n
    assert result["options"]["practice"] is True and result["options"]["groups"] == GROUPS


def test_units_and_summaries_recomputed_from_trials(result: dict[str, Any]) -> None:
    means = _phase_means(result["trials"])
    units = result["units"]
    for (g, ph, m, unit), expect in means.items():
        if g == "coop" and unit == "triad" and ph == "training" and m != "applied_force_n":
            # A triad's score / MAE in training is its own trials' mean; members share it.
            ts = [t for t in result["trials"] if t["group"] == "coop" and t["phase"] == ph]
            expect = [
                float(np.mean([t[m] for t in ts if t["patients"][0] == 3 * k]))
                for k in range(GROUPS)
            ]
        stored = units[g][ph][unit][m]
        got = [stored[k] for k in sorted(stored, key=int)]
        assert got == pytest.approx(expect, abs=1e-9), (g, ph, m, unit)
    s = result["summary"]["tracking_mae_cm"]["solo"]["training"]
    v = means[("solo", "training", "tracking_mae_cm", "patient")]
    assert s["mean"] == pytest.approx(np.mean(v)) and s["sd"] == pytest.approx(np.std(v, ddof=1))


def test_every_p_is_scipy_on_the_stored_values(result: dict[str, Any]) -> None:
    units = result["units"]

    def vals(g: str, ph: str, m: str, unit: str) -> list[float]:
        d = units[g][ph][unit][m]
        return [d[k] for k in sorted(d, key=int)]

    kinds = set()
    for c in result["comparisons"]:
        m, kind = c["measure"], c["kind"]
        kinds.add((m, kind))
        if kind.startswith("between"):
            ph = kind.split("_")[1]
            a = vals("solo", ph, m, "patient")
            b = vals("coop", ph, m, c["unit_b"])
            assert c["test"] == "Mann-Whitney U"
            p = stats.mannwhitneyu(b, a, alternative="two-sided").pvalue
        else:
            g = kind.split("_")[1]
            a, b = vals(g, "baseline", m, c["unit_a"]), vals(g, "training", m, c["unit_b"])
            assert c["test"] == "Wilcoxon signed-rank"
            d = np.array(b) - np.array(a)
            d = d[d != 0]
            p = 1.0 if d.size == 0 else stats.wilcoxon(d).pvalue
        assert (c["n_a"], c["n_b"]) == (len(a), len(b))
        assert c["p"] == pytest.approx(min(1.0, p), rel=1e-9), (m, kind)
        assert c["change_pct"] == pytest.approx(100 * (np.mean(b) - np.mean(a)) / np.mean(a))
    # Co-op score / MAE are triads; force is patients (the paper's Fig. 5F dots).
    units_of = {(c["measure"], c["kind"]): c["unit_b"] for c in result["comparisons"]}
    assert units_of[("score", "within_coop")] == "triad"
    assert units_of[("score", "between_training")] == "triad"
    assert units_of[("applied_force_n", "between_training")] == "patient"
    expected = {"between_baseline", "between_training", "within_solo", "within_coop"}
    for m in ("score", "tracking_mae_cm", "applied_force_n"):
        assert {k for mm, k in kinds if mm == m} == expected


def test_derived_numbers(result: dict[str, Any]) -> None:
    s, d = result["summary"], result["derived"]
    sb, st = s["score"]["solo"]["baseline"]["mean"], s["score"]["solo"]["training"]["mean"]
    cb, ct = s["score"]["coop"]["baseline"]["mean"], s["score"]["coop"]["training"]["mean"]
    assert d["score_improvement_pct"]["solo"] == pytest.approx(100 * (st - sb) / sb)
    assert d["score_improvement_pct"]["coop"] == pytest.approx(100 * (ct - cb) / cb)
    if st != sb:
        assert d["score_improvement_ratio"] == pytest.approx((ct - cb) / (st - sb))
    f = s["applied_force_n"]
    assert d["effort_coop_vs_solo_training_pct"] == pytest.approx(
        100 * (f["coop"]["training"]["mean"] / f["solo"]["training"]["mean"] - 1)
    )
    assert result["paper"]["score_improvement_ratio"] == 3.87


def test_people_practice_on_and_off() -> None:
    cohort = sample_cohort(2026, n_groups=2 * GROUPS, size=3, kind="patient")
    flat = [p for triad in cohort for p in triad]
    common = (2026, GROUPS, BASE, TRAIN, 3.0, 4.0, "nmp", "local")
    off = clinical.jobs(*common, False)
    on = clinical.jobs(*common, True)
    for j_off, j_on in zip(off, on, strict=True):
        alone = len(j_off.patients) == 1
        today = tuple(flat[p].with_strategy("assist") if alone else flat[p] for p in j_off.patients)
        # Off: every trial's people are the cohort's people (alone: the plain strategy).
        assert j_off.people == today
        # On: the law after `trial` completed trials, the same whichever group.
        assert j_on.people == tuple(DEFAULT_LAW.after(p, j_on.trial) for p in today)
        assert (j_on.seed, j_on.trajectory_seed) == (j_off.seed, j_off.trajectory_seed)


def test_table_prints_paper_numbers_and_png(tmp_path: Path) -> None:
    text = _run(*ARGS, "--practice", "off", "--out", str(tmp_path))
    for paper in ("55.65", "58.97", "55.43", "68.24", "2.59", "1.92", "5.67", "3.87", "106"):
        assert paper in text, paper
    assert "P = 0.880" in text and "Wilcoxon signed-rank" in text and "Mann-Whitney U" in text
    assert (tmp_path / "clinical.png").stat().st_size > 10_000
    data = json.loads((tmp_path / "clinical.json").read_text())
    assert data["options"]["practice"] is False
