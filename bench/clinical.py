"""``haptinet bench clinical`` — the paper's Fig. 5C–F: patients, Solo group vs Co-op group.

Between-subjects: one cohort of simulated patients (kind ``"patient"``, cohort seed 2026) split
into a Co-op group (``--groups`` triads) and a Solo group (3 × groups other patients). Both play a
baseline phase alone (``--baseline-trials``), then a training phase (``--training-trials``): the
Solo group alone again, the Co-op group in haptic triads — at 0 ms on a local network
(``--link local``, the paper's co-located sessions) or over the three intercity links A–B, A–C,
B–C (``--link intercity``, the remote sessions). The paper mixes local and remote, dyads and
triads; we run one kind per invocation (triads only). Alone, a patient plays the plain
``assist`` strategy (follow / oppose are ways of cooperating; they apply in the triads).

Every trial shows the same target (the game's multi-sine, trajectory seed seed·100), so neither
a phase nor a group difference is a difference of targets; the falling items and the motor noise
are seeded per unit and trial.

People do not learn across trials unless ``--practice on`` (the default): then each patient's
parameters follow :mod:`devices.people.practice` (exponential law of practice, the same law and
the same trial count in both groups — it does not know the condition), so a group difference in
baseline → training change comes from what a triad does to the score, MAE and force, not from
the law.

Measures (per trial, then the phase mean per unit): score (catch %), tracking MAE (cm) of the
box each patient sees move (alone: its own; in a triad: the shared box), and applied force
(mean |F_h| per patient, the paper's "patient effort"). Units as the paper's Fig. 5F dots:
patients for the Solo group and for force; triads for the Co-op score and MAE (a triad's
baseline is its members' mean). Tests: within group baseline vs training, paired Wilcoxon;
between groups per phase, Mann-Whitney U.
"""

from __future__ import annotations

import argparse
from dataclasses import dataclass
from typing import Any

import numpy as np

from bench.common import machine_info, publish

MEASURES = ("score", "tracking_mae_cm", "applied_force_n")
LABELS = {
    "score": "score",
    "tracking_mae_cm": "tracking MAE (cm)",
    "applied_force_n": "applied force |F_h| (N)",
}
GROUPS = ("solo", "coop")
PHASES = ("baseline", "training")
INTERCITY = (("intercity-ab", 0, 1), ("intercity-ac", 0, 2), ("intercity-bc", 1, 2))

#: Paper, Results "Clinical validation" and Discussion (Fig. 5F; Table S18 not in the text).
PAPER: dict[str, Any] = {
    "n_patients": 111,
    "means": {
        "score": {
            "solo": {"baseline": 55.65, "training": 58.97},
            "coop": {"baseline": 55.43, "training": 68.24},
        },
        "tracking_mae_cm": {
            "solo": {"baseline": 2.59, "training": 2.27},
            "coop": {"baseline": 2.80, "training": 1.92},
        },
        "applied_force_n": {
            "solo": {"baseline": 2.70, "training": 2.76},
            "coop": {"baseline": 2.58, "training": 5.67},
        },
    },
    "p": {
        "score": {
            "between_baseline": "0.880",
            "within_solo": "0.001",
            "within_coop": "< 0.001",
        },
        "tracking_mae_cm": {
            "between_baseline": "0.467",
            "within_solo": "< 0.001",
            "within_coop": "< 0.001",
        },
        "applied_force_n": {"between_baseline": "0.134", "between_training": "< 0.001"},
    },
    "score_improvement_pct": {"solo": 6.0, "coop": 23.0},
    "score_improvement_ratio": 3.87,
    "effort_coop_vs_solo_training_pct": 106.0,
}


@dataclass(frozen=True)
class Job:
    """One trial: a Solo-group patient, a Co-op patient's baseline, or a Co-op triad."""

    group: str
    phase: str
    trial: int
    #: Patient ids (indices into the cohort's flat list); one for a solo trial, three for a triad.
    patients: tuple[int, ...]
    people: tuple[Any, ...]
    resistance_n: float
    predictor: str
    link: str
    seconds: float
    seed: int
    trajectory_seed: int


def trial(job: Job) -> dict[str, Any]:
    from devices.headless import TrialConfig, run_trial
    from game.conditions import Condition
    from game.latency import parse_profile

    users = len(job.patients)
    pair_links: tuple[tuple[int, int, Any], ...] = ()
    if users > 1 and job.link == "intercity":
        pair_links = tuple((i, j, parse_profile(name)) for name, i, j in INTERCITY)
    config = TrialConfig(
        condition=Condition.SOLO if users == 1 else Condition.HAPTIC,
        users=users,
        resistance_n=job.resistance_n,
        predictor=job.predictor,
        pair_links=pair_links,
        seconds=job.seconds,
        seed=job.seed,
        trajectory_seed=job.trajectory_seed,
        people=job.people,
    )
    m = run_trial(config).metrics
    return {
        "group": job.group,
        "phase": job.phase,
        "trial": job.trial,
        "patients": list(job.patients),
        "score": m["score"],
        "tracking_mae_cm": m["tracking_mae_cm"],
        "applied_force_n": list(m["applied_force_n"]),
    }


def jobs(
    seed: int,
    groups: int,
    baseline_trials: int,
    training_trials: int,
    seconds: float,
    resistance_n: float,
    predictor: str,
    link: str,
    practice: bool,
) -> list[Job]:
    """Every trial of the study. Patients 0 … 3·groups − 1 are the Co-op group (triad g holds
    3g, 3g + 1, 3g + 2); patients 3·groups … 6·groups − 1 the Solo group."""
    from devices.people.population import sample_cohort
    from devices.people.practice import DEFAULT_LAW, practised

    law = DEFAULT_LAW if practice else None
    cohort = sample_cohort(seed, n_groups=2 * groups, size=3, kind="patient")
    flat = [p for triad in cohort for p in triad]
    n_coop = 3 * groups
    total = baseline_trials + training_trials
    out: list[Job] = []

    def job(group: str, k: int, patients: tuple[int, ...], unit: int) -> Job:
        phase = "baseline" if k < baseline_trials else "training"
        alone = len(patients) == 1
        people = tuple(
            practised(flat[p].with_strategy("assist") if alone else flat[p], k, law)
            for p in patients
        )
        return Job(
            group=group,
            phase=phase,
            trial=k,
            patients=patients,
            people=people,
            resistance_n=resistance_n,
            predictor=predictor,
            link=link,
            seconds=seconds,
            # Noise per unit and trial; triads (unit ≥ 10 000) never share a solo trial's seed.
            seed=seed * 1_000_000 + unit * 100 + k,
            trajectory_seed=seed * 100,
        )

    for k in range(total):
        for p in range(n_coop, 2 * n_coop):
            out.append(job("solo", k, (p,), p))
        if k < baseline_trials:
            for p in range(n_coop):
                out.append(job("coop", k, (p,), p))
        else:
            for g in range(groups):
                out.append(job("coop", k, (3 * g, 3 * g + 1, 3 * g + 2), 10_000 + g))
    return out


def _mean(values: list[float]) -> float:
    return float(np.mean(values))


def per_unit(trials: list[dict[str, Any]], groups: int) -> dict[str, Any]:
    """Phase means per unit: ``{group: {phase: {"patient": {measure: {id: v}}, "triad": …}}}``.

    Patient values: score / MAE of the trials the patient played alone (baseline, Solo
    training) or of its triad; force its own mean |F_h|. Triad values (Co-op): the triad's
    training score / MAE, and for baseline the mean of its members' baseline values.
    """
    out: dict[str, Any] = {}
    for group in GROUPS:
        out[group] = {}
        for phase in PHASES:
            sel = [t for t in trials if t["group"] == group and t["phase"] == phase]
            ids = sorted({p for t in sel for p in t["patients"]})
            patient: dict[str, dict[str, float]] = {m: {} for m in MEASURES}
            for pid in ids:
                mine = [t for t in sel if pid in t["patients"]]
                patient["score"][str(pid)] = _mean([t["score"] for t in mine])
                patient["tracking_mae_cm"][str(pid)] = _mean([t["tracking_mae_cm"] for t in mine])
                patient["applied_force_n"][str(pid)] = _mean(
                    [t["applied_force_n"][t["patients"].index(pid)] for t in mine]
                )
            entry: dict[str, Any] = {"patient": patient}
            if group == "coop":
                triad: dict[str, dict[str, float]] = {m: {} for m in MEASURES}
                for g in range(groups):
                    members = [str(3 * g + i) for i in range(3)]
                    for m in MEASURES:
                        triad[m][str(g)] = _mean([patient[m][pid] for pid in members])
                    if phase == "training":
                        # The triad's own trials (its members' values are these, shared).
                        mine = [t for t in sel if t["patients"][0] == 3 * g]
                        triad["score"][str(g)] = _mean([t["score"] for t in mine])
                        triad["tracking_mae_cm"][str(g)] = _mean(
                            [t["tracking_mae_cm"] for t in mine]
                        )
                entry["triad"] = triad
            out[group][phase] = entry
    return out


def unit_of(group: str, measure: str) -> str:
    """The paper's dots: triads for the Co-op score (and MAE, a shared-box value), else patients."""
    return "triad" if group == "coop" and measure != "applied_force_n" else "patient"


def values(units: dict[str, Any], group: str, phase: str, measure: str) -> list[float]:
    d: dict[str, float] = units[group][phase][unit_of(group, measure)][measure]
    return [d[k] for k in sorted(d, key=int)]


def baseline_patients(units: dict[str, Any], group: str, measure: str) -> list[float]:
    d: dict[str, float] = units[group]["baseline"]["patient"][measure]
    return [d[k] for k in sorted(d, key=int)]


def comparisons(units: dict[str, Any]) -> list[dict[str, Any]]:
    """Every comparison the paper's text makes, on the per-unit values (b relative to a)."""
    from bench.stats import paired, unpaired

    rows: list[dict[str, Any]] = []
    for m in MEASURES:
        # Between groups at baseline: everyone played alone, so patients in both groups.
        a, b = baseline_patients(units, "solo", m), baseline_patients(units, "coop", m)
        c = unpaired(a, b, ("solo baseline", "coop baseline"), "mannwhitney")
        rows.append(
            {
                "measure": m,
                "kind": "between_baseline",
                "unit_a": "patient",
                "unit_b": "patient",
                **c.to_json(),
            }
        )
        a, b = values(units, "solo", "training", m), values(units, "coop", "training", m)
        c = unpaired(a, b, ("solo training", "coop training"), "mannwhitney")
        rows.append(
            {
                "measure": m,
                "kind": "between_training",
                "unit_a": "patient",
                "unit_b": unit_of("coop", m),
                **c.to_json(),
            }
        )
        for g in GROUPS:
            a, b = values(units, g, "baseline", m), values(units, g, "training", m)
            c = paired(a, b, (f"{g} baseline", f"{g} training"), "wilcoxon")
            rows.append(
                {
                    "measure": m,
                    "kind": f"within_{g}",
                    "unit_a": unit_of(g, m),
                    "unit_b": unit_of(g, m),
                    **c.to_json(),
                }
            )
    return rows


def summaries(units: dict[str, Any]) -> dict[str, Any]:
    from bench.stats import summarise

    out: dict[str, Any] = {}
    for m in MEASURES:
        out[m] = {}
        for g in GROUPS:
            out[m][g] = {}
            for ph in PHASES:
                out[m][g][ph] = {
                    "unit": unit_of(g, m),
                    **summarise(values(units, g, ph, m)).to_json(),
                }
            if unit_of(g, m) == "triad":
                out[m][g]["baseline_patients"] = {
                    "unit": "patient",
                    **summarise(baseline_patients(units, g, m)).to_json(),
                }
    return out


def per_trial(trials: list[dict[str, Any]], total: int) -> dict[str, Any]:
    """Fig. 5E: per group and trial index, mean and SD over units (patients; triads in Co-op
    training for score / MAE, patients for force)."""
    out: dict[str, Any] = {}
    for g in GROUPS:
        out[g] = {}
        for m in MEASURES:
            means: list[float] = []
            sds: list[float] = []
            for k in range(total):
                sel = [t for t in trials if t["group"] == g and t["trial"] == k]
                if m == "applied_force_n":
                    vals = [f for t in sel for f in t[m]]
                else:
                    vals = [t[m] for t in sel]
                means.append(round(float(np.mean(vals)), 4))
                sds.append(round(float(np.std(vals, ddof=1)) if len(vals) > 1 else 0.0, 4))
            out[g][m] = {"mean": means, "sd": sds}
    return out


def derived(summary: dict[str, Any]) -> dict[str, Any]:
    """The Discussion's numbers: % score improvement per group, their ratio, effort difference."""
    s = summary["score"]
    gain = {g: s[g]["training"]["mean"] - s[g]["baseline"]["mean"] for g in GROUPS}
    pct = {g: 100.0 * gain[g] / s[g]["baseline"]["mean"] for g in GROUPS}
    f = summary["applied_force_n"]
    effort = 100.0 * (f["coop"]["training"]["mean"] / f["solo"]["training"]["mean"] - 1.0)
    return {
        "score_improvement": gain,
        "score_improvement_pct": pct,
        "score_improvement_ratio": gain["coop"] / gain["solo"] if gain["solo"] != 0 else None,
        "score_improvement_pct_ratio": pct["coop"] / pct["solo"] if pct["solo"] != 0 else None,
        "effort_coop_vs_solo_training_pct": effort,
    }


def plot(result: dict[str, Any], path: Any) -> None:
    import matplotlib

    from bench.stats import stars

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    colours = {"solo": "#777777", "coop": "#d62828"}
    names = {"solo": "Solo", "coop": "Co-op"}
    units = result["units"]
    series = result["per_trial"]
    b_trials = result["options"]["baseline_trials"]
    fig, axes = plt.subplots(2, 3, figsize=(13, 7.5))
    for col, m in enumerate(MEASURES):
        ax = axes[0, col]
        for g in GROUPS:
            mu = np.array(series[g][m]["mean"])
            sig = np.array(series[g][m]["sd"])
            k = np.arange(1, mu.size + 1)
            ax.plot(k, mu, "o-", color=colours[g], ms=3, lw=1.2, label=names[g])
            ax.fill_between(k, mu - sig, mu + sig, color=colours[g], alpha=0.15, lw=0)
        ax.axvline(b_trials + 0.5, color="k", ls="--", lw=0.8)
        ax.set_xlabel("trial (baseline | training)")
        ax.set_ylabel(LABELS[m])
        if col == 0:
            ax.legend(fontsize=8)
        ax = axes[1, col]
        rng = np.random.default_rng(0)
        positions = {
            ("solo", "baseline"): 0,
            ("solo", "training"): 1,
            ("coop", "baseline"): 2.5,
            ("coop", "training"): 3.5,
        }
        top = 0.0
        for (g, ph), x in positions.items():
            v = np.array(values(units, g, ph, m))
            ax.bar(x, v.mean(), 0.7, color=colours[g], alpha=0.35 if ph == "baseline" else 0.7)
            ax.scatter(x + rng.uniform(-0.2, 0.2, v.size), v, s=8, color="k", zorder=3)
            top = max(top, float(v.max()))
        ax.set_xticks(list(positions.values()))
        ax.set_xticklabels(["Solo\nbase", "Solo\ntrain", "Co-op\nbase", "Co-op\ntrain"])
        ax.set_ylabel(LABELS[m])
        brackets = {
            "within_solo": (0, 1),
            "within_coop": (2.5, 3.5),
            "between_baseline": (0, 2.5),
            "between_training": (1, 3.5),
        }
        level = top
        for c in result["comparisons"]:
            if c["measure"] != m:
                continue
            x0, x1 = brackets[c["kind"]]
            level += 0.08 * top
            ax.plot(
                [x0, x0, x1, x1],
                [level - 0.02 * top, level, level, level - 0.02 * top],
                color="k",
                lw=0.8,
            )
            ax.text((x0 + x1) / 2, level, stars(c["p"]), ha="center", va="bottom", fontsize=8)
        ax.set_ylim(0, level + 0.1 * top)
    fig.suptitle(
        f"Patients: Solo vs Co-op (cf. paper Fig. 5E–F); {result['options']['link']} triads, "
        f"practice {'on' if result['options']['practice'] else 'off'}. Dots: patients "
        "(Co-op score / MAE: triads)"
    )
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--baseline-trials", type=int, default=4, help="solo trials per patient")
    parser.add_argument(
        "--training-trials", type=int, default=8, help="training trials per patient / triad"
    )
    parser.add_argument(
        "--practice",
        choices=("on", "off"),
        default="on",
        help="exponential law of practice across trials (devices/people/practice.py)",
    )
    parser.add_argument(
        "--link",
        choices=("local", "intercity"),
        default="local",
        help="Co-op triads at 0 ms (local) or over intercity A-B, A-C, B-C (remote)",
    )
    parser.add_argument("--predictor", choices=("nmp", "cvmp", "ilmp"), default="ilmp")
    parser.add_argument("--resistance", type=float, default=4.0, help="task resistance R (N)")


def run(args: argparse.Namespace) -> int:
    from harness.parallel import run_parallel

    if args.groups < 2 or args.baseline_trials < 1 or args.training_trials < 1:
        raise SystemExit("bench clinical needs --groups ≥ 2 and at least one trial per phase")
    practice = args.practice == "on"
    all_jobs = jobs(
        args.seed,
        args.groups,
        args.baseline_trials,
        args.training_trials,
        args.seconds,
        args.resistance,
        args.predictor,
        args.link,
        practice,
    )
    trials = run_parallel(trial, all_jobs, args.workers, "clinical", quiet=args.json)
    units = per_unit(trials, args.groups)
    summary = summaries(units)
    comps = comparisons(units)
    total = args.baseline_trials + args.training_trials
    options = {
        "seed": args.seed,
        "groups": args.groups,
        "baseline_trials": args.baseline_trials,
        "training_trials": args.training_trials,
        "seconds": args.seconds,
        "practice": practice,
        "link": args.link,
        "predictor": args.predictor,
        "resistance_n": args.resistance,
        "workers": args.workers,
    }
    from devices.people.practice import DEFAULT_LAW

    result: dict[str, Any] = {
        "benchmark": "clinical",
        "command": (
            f"haptinet bench clinical --seed {args.seed} --groups {args.groups} "
            f"--baseline-trials {args.baseline_trials} --training-trials {args.training_trials} "
            f"--seconds {args.seconds:g} --practice {args.practice} --link {args.link} "
            f"--predictor {args.predictor} --resistance {args.resistance:g}"
        ),
        "options": options,
        "design": {
            "solo_group_patients": 3 * args.groups,
            "coop_group_patients": 3 * args.groups,
            "coop_group_triads": args.groups,
            "co_op": "haptic triads, "
            + ("0 ms local network" if args.link == "local" else "intercity A-B, A-C, B-C links"),
            "units": "patients; Co-op score and tracking MAE per triad (baseline: members' mean)",
            "tests": "within group: paired Wilcoxon signed-rank; between groups: Mann-Whitney U",
            "practice_law": {
                "law": "p(N) = p_inf + (p0 - p_inf) exp(-N / tau), p_inf = p0 + phi (healthy - p0)"
                " (Heathcote, Brown & Mewhort 2000)",
                "tau_trials": DEFAULT_LAW.tau_trials,
                "learnable_fraction": DEFAULT_LAW.learnable_fraction,
                "fields": list(DEFAULT_LAW.fields),
                "active": practice,
            },
        },
        "machine": machine_info(),
        "summary": summary,
        "comparisons": comps,
        "derived": derived(summary),
        "per_trial": per_trial(trials, total),
        "units": units,
        "trials": trials,
        "paper": PAPER,
    }

    def table() -> None:
        from bench.stats import format_p

        print(f"{'measure':<18}{'group':<7}{'phase':<10}{'n':>4}{'ours':>16}{'paper':>8}")
        for m in MEASURES:
            for g in GROUPS:
                for ph in PHASES:
                    s = summary[m][g][ph]
                    ours = f"{s['mean']:.2f} ± {s['sd']:.2f}"
                    print(
                        f"{m:<18}{g:<7}{ph:<10}{s['n']:>4}{ours:>16}"
                        f"{PAPER['means'][m][g][ph]:>8.2f}"
                    )
        print()
        print(
            f"{'measure':<18}{'comparison':<18}{'n a/b':>8}  {'test':<22}{'ours':>12}"
            f"{'paper':>12}{'change %':>10}"
        )
        for c in comps:
            paper_p = PAPER["p"].get(c["measure"], {}).get(c["kind"])
            paper_s = (
                f"P {paper_p}"
                if paper_p and paper_p.startswith("<")
                else (f"P = {paper_p}" if paper_p else "—")
            )
            change = f"{c['change_pct']:+.1f}" if c["change_pct"] is not None else "—"
            print(
                f"{c['measure']:<18}{c['kind']:<18}{c['n_a']:>4}/{c['n_b']:<3}  {c['test']:<22}"
                f"{format_p(c['p']):>12}{paper_s:>12}{change:>10}"
            )
        d = result["derived"]
        print()
        pct = d["score_improvement_pct"]
        ratio = d["score_improvement_ratio"]
        print(
            f"score improvement: Solo {pct['solo']:+.1f} % (paper +6 %), Co-op "
            f"{pct['coop']:+.1f} % (paper +23 %); ratio of gains "
            f"{'—' if ratio is None else f'{ratio:.2f}'}× (paper 3.87×)"
        )
        print(
            f"training effort Co-op vs Solo: {d['effort_coop_vs_solo_training_pct']:+.1f} % "
            "(paper +106 %)"
        )

    publish(
        "clinical",
        result,
        args.out,
        args.json,
        None if args.no_plot else lambda path: plot(result, path),
        table,
    )
    return 0
