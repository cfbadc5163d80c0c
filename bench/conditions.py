"""``haptinet bench conditions`` — the paper's Fig. 1C–D: Solo vs Visual co-op vs Haptic co-op.

Paper (Results, "HaptiNet-mediated haptic coordination outperforms solo and vision-only
conditions"; Fig. 1C/D): three groups of different participants (G1 Solo, G2 Visual co-op,
G3 Haptic co-op) play the tracking-and-catching task; objective measures are the game score,
the tracking MAE and the normalised applied force. Fig. 1E (questionnaire ratings: engagement,
haptic realism, cooperation difficulty, cooperation realism) is people's opinion, which simulated
people do not have, so nothing is reported for it.

Design here (within-triad, paired). A simulated person neither learns, tires nor remembers a
previous trial (every trial builds a fresh :class:`~devices.people.human.SimulatedHuman`), so the
order and carry-over effects that make a between-groups design necessary with people do not
exist; playing every condition with the same triad removes the between-triad spread (skill,
strategy mix) from each comparison instead. For each of ``--groups`` triads (cohort ``--seed``)
and each of ``--trials`` trials: every member plays Solo, and the triad plays Visual co-op and
Haptic co-op, all on the same target (one trajectory seed per triad and trial; the falling items
follow the target, ``game.catching``), 0-ms links, ``--predictor`` (CVMP default, as bench
consistency argues), R = ``--resistance``. Unit of analysis: the triad (Solo = the mean of its
members). Paired Wilcoxon signed-rank (the paper's non-parametric style) and paired t, Holm over
the three comparisons of each measure. The between-group version (G1 = the members of the first
third of the triads as individual participants, G2 / G3 = the next thirds as triads; Mann-Whitney
U, Holm) is reported too, from the same trials.
"""

from __future__ import annotations

import argparse
from dataclasses import dataclass, replace
from typing import TYPE_CHECKING, Any

import numpy as np

from bench.common import machine_info, publish

if TYPE_CHECKING:
    from pathlib import Path

    from bench.stats import Comparison
    from devices.people.params import PersonParams

CONDITIONS: tuple[str, ...] = ("solo", "visual", "haptic")
LABELS = {"solo": "Solo", "visual": "Visual co-op", "haptic": "Haptic co-op"}
#: Measure key → (label, unit).
MEASURES: dict[str, tuple[str, str]] = {
    "score": ("game score", "%"),
    "tracking_mae_cm": ("tracking MAE", "cm"),
    "applied_force_norm": ("normalised applied force", "× R"),
    # Secondary: the same force over the fair share R/n (game.metrics.normalised_effort), the
    # other way the paper's normalisation can be read (its main text does not define it).
    "effort_fair_share": ("applied force / fair share", "× R/n"),
}
#: Measures whose trial value is a list (one per user), averaged over the users.
PER_USER = ("applied_force_norm", "effort_fair_share")
#: The three comparisons, (a, b): b relative to a, the baseline first (bench.stats convention).
COMPARISONS: tuple[tuple[str, str], ...] = (
    ("solo", "haptic"),
    ("visual", "haptic"),
    ("solo", "visual"),
)
PAPER_TEST = "not stated in the main text (full statistics in its Tables S4-S7)"

#: The paper's numbers (Results and Abstract), per measure and comparison key "b_vs_a".
#: ``p`` is the reported value or bound; ``significant`` what the text says.
PAPER: dict[str, dict[str, dict[str, Any]]] = {
    "score": {
        "haptic_vs_solo": {"change_pct": 24.0, "p": 0.001, "p_text": "P = 0.001",
                           "significant": True},
        "haptic_vs_visual": {"change_pct": 22.0, "p": 0.005, "p_text": "P = 0.005",
                             "significant": True},
        "visual_vs_solo": {"change_pct": None, "p": None, "p_text": "ns",
                           "significant": False},
    },
    "tracking_mae_cm": {
        "haptic_vs_solo": {"change_pct": None, "direction": "lower", "p": 0.001,
                           "p_text": "P < 0.001", "significant": True},
        "haptic_vs_visual": {"change_pct": None, "direction": "lower", "p": 0.001,
                             "p_text": "P < 0.001", "significant": True},
        "visual_vs_solo": {"change_pct": None, "p": None, "p_text": "ns",
                           "significant": False},
    },
    "applied_force_norm": {
        "haptic_vs_solo": {"change_pct": None, "direction": "higher", "p": 0.001,
                           "p_text": "P < 0.001", "significant": True},
        "haptic_vs_visual": {"change_pct": None, "p": None, "p_text": "not reported",
                             "significant": None},
        "visual_vs_solo": {"change_pct": None, "direction": "higher", "p": 0.001,
                           "p_text": "P < 0.001", "significant": True},
    },
}  # fmt: skip
PAPER["effort_fair_share"] = {
    key: {
        **claim,
        "note": "the paper's normalised applied force, read as per-user force over "
        "the fair share R/n (the main text does not say which)",
    }
    for key, claim in PAPER["applied_force_norm"].items()
}

QUESTIONNAIRE = {
    "reported": False,
    "reason": "Fig. 1E (engagement, haptic realism, cooperation difficulty, cooperation "
    "realism) are participants' ratings; simulated people have no opinions, so there is "
    "nothing to measure.",
}


def comparison_key(a: str, b: str) -> str:
    return f"{b}_vs_{a}"


@dataclass(frozen=True)
class Job:
    triad: int
    trial: int
    condition: str
    members: tuple[int, ...]
    people: tuple[PersonParams, ...]
    seconds: float
    seed: int
    trajectory_seed: int
    resistance_n: float
    predictor: str


def trajectory_seed(seed: int, triad: int, trial: int) -> int:
    """One target per triad and trial, shared by its Solo, Visual and Haptic plays."""
    return seed * 1_000_000 + triad * 1000 + trial


def noise_seed(seed: int, triad: int, trial: int, slot: int) -> int:
    """Root seed of a play (motor noise, robots): slot 0–2 a member's Solo, 3 the triad's
    Visual and Haptic plays (the same streams in both: common random numbers)."""
    return seed * 1_000_000 + triad * 1000 + trial * 10 + slot


def jobs(
    seed: int,
    groups: int,
    trials: int,
    seconds: float,
    resistance_n: float = 10.0,
    predictor: str = "cvmp",
) -> list[Job]:
    from devices.people.population import sample_cohort

    cohort = sample_cohort(seed, n_groups=groups, size=3)
    # (condition, members, noise slot): each member's Solo, then the triad's two co-op plays.
    plays = [("solo", (m,), m) for m in range(3)] + [
        (condition, (0, 1, 2), 3) for condition in ("visual", "haptic")
    ]
    return [
        Job(
            triad=g,
            trial=k,
            condition=condition,
            members=members,
            people=tuple(triad[m] for m in members),
            seconds=seconds,
            seed=noise_seed(seed, g, k, slot),
            trajectory_seed=trajectory_seed(seed, g, k),
            resistance_n=resistance_n,
            predictor=predictor,
        )
        for g, triad in enumerate(cohort)
        for k in range(trials)
        for condition, members, slot in plays
    ]


def trial(job: Job) -> dict[str, Any]:
    from devices.headless import TrialConfig, run_trial
    from game.conditions import Condition

    config = TrialConfig(
        condition=Condition(job.condition),
        users=len(job.members),
        resistance_n=job.resistance_n,
        predictor=job.predictor,
        seconds=job.seconds,
        seed=job.seed,
        trajectory_seed=job.trajectory_seed,
        people=job.people,
    )
    m = run_trial(config).metrics
    applied = [float(f) for f in m["applied_force_n"]]
    return {
        "triad": job.triad,
        "trial": job.trial,
        "condition": job.condition,
        "members": list(job.members),
        "seed": job.seed,
        "trajectory_seed": job.trajectory_seed,
        "score": m["score"],
        "caught": m["caught"],
        "dropped": m["dropped"],
        "tracking_mae_cm": m["tracking_mae_cm"],
        "applied_force_n": applied,
        # The paper's normalised applied force: each user's mean |F_h| over R (not the metrics'
        # normalised_effort, which divides by the fair share R/n).
        "applied_force_norm": [f / job.resistance_n for f in applied],
        "effort_fair_share": [f * len(applied) / job.resistance_n for f in applied],
        "resultant_force_n": m["resultant_force_n"],
    }


def _mean(values: list[float]) -> float:
    return float(np.mean(values))


def per_triad(trials: list[dict[str, Any]], groups: int) -> list[dict[str, Any]]:
    """One value per triad and condition: the mean over its trials (and, Solo, its members);
    a trial's normalised applied force is the mean over the users who played it."""
    rows: list[dict[str, Any]] = []
    for g in range(groups):
        row: dict[str, Any] = {"triad": g}
        for condition in CONDITIONS:
            sel = [t for t in trials if t["triad"] == g and t["condition"] == condition]
            cell: dict[str, Any] = {
                "trials": len(sel),
                "score": _mean([t["score"] for t in sel]),
                "tracking_mae_cm": _mean([t["tracking_mae_cm"] for t in sel]),
                **{key: _mean([_mean(t[key]) for t in sel]) for key in PER_USER},
            }
            if condition == "solo":
                cell["members"] = [
                    {
                        "member": m,
                        **{
                            key: _mean(
                                [_mean(t[key]) if key in PER_USER else t[key]
                                 for t in sel if t["members"] == [m]]
                            )
                            for key in MEASURES
                        },
                    }
                    for m in range(3)
                ]  # fmt: skip
            row[condition] = cell
        rows.append(row)
    return rows


def values(rows: list[dict[str, Any]], condition: str, measure: str) -> list[float]:
    return [float(r[condition][measure]) for r in rows]


def _paired_or_none(
    a: list[float], b: list[float], names: tuple[str, str], test: str
) -> Comparison | str:
    from bench.stats import paired

    try:
        return paired(a, b, names, test)  # type: ignore[arg-type]
    except ValueError as exc:
        return str(exc)


def compare(rows: list[dict[str, Any]]) -> dict[str, list[dict[str, Any]]]:
    """Per measure: the three paired comparisons, Wilcoxon and t, each Holm over the three."""
    from bench.stats import holm

    out: dict[str, list[dict[str, Any]]] = {}
    for measure in MEASURES:
        by_test: dict[str, list[Comparison | str]] = {}
        for test in ("wilcoxon", "t"):
            raw = [
                _paired_or_none(values(rows, a, measure), values(rows, b, measure), (a, b), test)
                for a, b in COMPARISONS
            ]
            ok = [c for c in raw if not isinstance(c, str)]
            adjusted = iter(holm([c.p for c in ok]))
            by_test[test] = [
                c if isinstance(c, str) else replace(c, p_adjusted=next(adjusted)) for c in raw
            ]
        out[measure] = [
            {
                "a": a,
                "b": b,
                "key": comparison_key(a, b),
                **{
                    test: (
                        {"error": c} if isinstance(c, str) else c.to_json()
                    )
                    for test, c in ((t, by_test[t][i]) for t in ("wilcoxon", "t"))
                },
                "paper": PAPER[measure][comparison_key(a, b)],
            }
            for i, (a, b) in enumerate(COMPARISONS)
        ]  # fmt: skip
    return out


def between_groups(rows: list[dict[str, Any]]) -> dict[str, Any]:
    """The paper's own design from the same trials: different people in each group.

    G1 = every member of the first third of the triads, each an individual participant (the
    paper's G1 dots); G2 = the second third's Visual plays, G3 = the rest's Haptic plays, one
    value per triad. Mann-Whitney U, Holm over the three comparisons of each measure.
    """
    from bench.stats import holm, summarise, unpaired

    n = len(rows)
    cut1, cut2 = n // 3, 2 * n // 3
    if cut1 < 1 or cut2 - cut1 < 2 or n - cut2 < 2:
        return {"skipped": f"needs at least 6 triads (2 per group), got {n}"}
    groups = {
        "solo": [m for r in rows[:cut1] for m in r["solo"]["members"]],
        "visual": [r["visual"] for r in rows[cut1:cut2]],
        "haptic": [r["haptic"] for r in rows[cut2:]],
    }
    triads = {"solo": list(range(cut1)), "visual": list(range(cut1, cut2)),
              "haptic": list(range(cut2, n))}  # fmt: skip
    result: dict[str, Any] = {
        "design": "G1 Solo = members of triads "
        f"{triads['solo']} (individual participants), G2 Visual = triads {triads['visual']}, "
        f"G3 Haptic = triads {triads['haptic']}",
        "triads": triads,
        "values": {c: {m: [float(u[m]) for u in groups[c]] for m in MEASURES} for c in groups},
        "summaries": {},
        "comparisons": {},
    }
    for measure in MEASURES:
        vals = result["values"]
        result["summaries"][measure] = {
            c: summarise(vals[c][measure]).to_json() for c in CONDITIONS
        }
        raw: list[Comparison | str] = []
        for a, b in COMPARISONS:
            try:
                raw.append(unpaired(vals[a][measure], vals[b][measure], (a, b), "mannwhitney"))
            except ValueError as exc:
                raw.append(str(exc))
        ok = [c for c in raw if not isinstance(c, str)]
        adjusted = iter(holm([c.p for c in ok]))
        result["comparisons"][measure] = [
            {
                "a": a,
                "b": b,
                "key": comparison_key(a, b),
                "mannwhitney": {"error": c}
                if isinstance(c, str)
                else replace(c, p_adjusted=next(adjusted)).to_json(),
            }
            for (a, b), c in zip(COMPARISONS, raw, strict=True)
        ]
    return result


def plot(
    rows: list[dict[str, Any]], comparisons: dict[str, list[dict[str, Any]]], path: Path
) -> None:
    import matplotlib

    from bench.stats import stars

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    colours = {"solo": "#8c8c8c", "visual": "#4c78a8", "haptic": "#d62828"}
    fig, axes = plt.subplots(1, len(MEASURES), figsize=(4.0 * len(MEASURES), 3.8))
    x = np.arange(len(CONDITIONS))
    for ax, (measure, (label, unit)) in zip(axes, MEASURES.items(), strict=True):
        data = np.array([values(rows, c, measure) for c in CONDITIONS])  # conditions × triads
        means = data.mean(axis=1)
        ax.bar(x, means, width=0.6, color=[colours[c] for c in CONDITIONS], alpha=0.35,
               edgecolor=[colours[c] for c in CONDITIONS], lw=1.2)  # fmt: skip
        jitter = np.linspace(-0.12, 0.12, data.shape[1]) if data.shape[1] > 1 else np.zeros(1)
        for j in range(data.shape[1]):
            ax.plot(x + jitter[j], data[:, j], color="#bbbbbb", lw=0.6, zorder=1)
        for i, c in enumerate(CONDITIONS):
            ax.scatter(x[i] + jitter, data[i], s=14, color=colours[c], zorder=2)
        top = float(data.max())
        span = max(top - min(0.0, float(data.min())), 1e-9)
        # Brackets: Holm-adjusted Wilcoxon P of the paired comparison.
        for level, comp in enumerate(
            sorted(comparisons[measure], key=lambda r: abs(CONDITIONS.index(r["a"])
                                                          - CONDITIONS.index(r["b"])))
        ):  # fmt: skip
            i, j = CONDITIONS.index(comp["a"]), CONDITIONS.index(comp["b"])
            y = top + span * (0.08 + 0.11 * level)
            ax.plot([i, i, j, j], [y - span * 0.02, y, y, y - span * 0.02], color="k", lw=0.8)
            ax.text((i + j) / 2, y + span * 0.01, stars(comp["wilcoxon"].get("p_adjusted")),
                    ha="center", va="bottom", fontsize=9)  # fmt: skip
        ax.set_ylim(min(0.0, float(data.min())), top + span * 0.45)
        ax.set_xticks(x, [LABELS[c] for c in CONDITIONS], fontsize=8)
        ax.set_ylabel(f"{label} ({unit})")
        ax.set_title(label)
    fig.suptitle(
        f"Solo / Visual co-op / Haptic co-op (cf. paper Fig. 1D), {len(rows)} simulated triads; "
        "dots: triads (Solo = mean of members); Wilcoxon, Holm",
        fontsize=9,
    )
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--trials", type=int, default=3, help="trials per condition per triad (default: 3)"
    )
    parser.add_argument(
        "--predictor",
        default="cvmp",
        help="compensation on the 0-ms links (default: cvmp, as bench consistency argues)",
    )
    parser.add_argument(
        "--resistance", type=float, default=10.0, help="task resistance R in N (default: 10)"
    )


def _fmt_change(c: dict[str, Any]) -> str:
    change = c.get("change_pct")
    return "—" if change is None else f"{change:+.1f} %"


def _fmt_p(c: dict[str, Any], key: str = "p") -> str:
    from bench.stats import format_p

    value = c.get(key)
    return "—" if value is None else format_p(value)


def run(args: argparse.Namespace) -> int:
    from bench.stats import summarise
    from harness.parallel import run_parallel

    if args.groups < 2:
        raise SystemExit("bench conditions: --groups must be at least 2 (paired tests)")
    if args.trials < 1:
        raise SystemExit("bench conditions: --trials must be at least 1")
    if not args.resistance > 0:
        raise SystemExit("bench conditions: --resistance must be > 0 N")
    all_jobs = jobs(
        args.seed, args.groups, args.trials, args.seconds, args.resistance, args.predictor
    )
    trials = run_parallel(trial, all_jobs, args.workers, "conditions", quiet=args.json)
    rows = per_triad(trials, args.groups)
    summaries = {
        m: {c: summarise(values(rows, c, m)).to_json() for c in CONDITIONS} for m in MEASURES
    }
    comparisons = compare(rows)
    between = between_groups(rows)
    options = {
        "seed": args.seed,
        "groups": args.groups,
        "trials": args.trials,
        "seconds": args.seconds,
        "predictor": args.predictor,
        "resistance_n": args.resistance,
        "link": "0 ms",
        "workers": args.workers,
    }
    result = {
        "benchmark": "conditions",
        "command": f"haptinet bench conditions --seed {args.seed} --groups {args.groups} "
        f"--trials {args.trials} --seconds {args.seconds:g} --predictor {args.predictor} "
        f"--resistance {args.resistance:g}",
        "options": options,
        "design": {
            "type": "within-triad (paired): every triad plays every condition",
            "unit": "triad (Solo = mean of its three members' solo plays)",
            "per_triad_value": "mean over --trials trials on the same targets in each condition",
            "tests": "paired Wilcoxon signed-rank (primary) and paired t, Holm over the three "
            "comparisons of each measure; between-group Mann-Whitney U as a secondary view",
            "wilcoxon_floor_p": 2.0 / 2.0**args.groups,
            "wilcoxon_floor": "the smallest two-sided exact signed-rank P with n triads is "
            "2 / 2^n (every difference of one sign), 0.00195 for n = 10",
            "why": "simulated people do not learn, tire or remember trials, so there are no "
            "order effects; pairing removes the between-triad spread",
        },
        "definition": {
            "score": "100 × caught / dropped items over the trial (the shared score: the mean "
            "box in Visual co-op)",
            "tracking_mae_cm": "mean |x_box − x_target| after the 1-s warm-up (the mean box in "
            "Visual co-op, the shared box in Haptic co-op)",
            "applied_force_norm": "each user's mean |F_h| over R; a trial's value is the mean "
            "over its users",
        },
        "conditions": list(CONDITIONS),
        "machine": machine_info(),
        "paper": {"test": PAPER_TEST, "n": None, "comparisons": PAPER},
        "questionnaire": QUESTIONNAIRE,
        "per_triad": rows,
        "summaries": summaries,
        "comparisons": comparisons,
        "between_groups": between,
        "trials": trials,
    }

    def table() -> None:
        n = args.groups
        print(f"{'measure':<36} " + " ".join(f"{LABELS[c]:>16}" for c in CONDITIONS))
        for m, (label, unit) in MEASURES.items():
            cells = [summaries[m][c] for c in CONDITIONS]
            print(
                f"{label + ' (' + unit + ')':<36} "
                + " ".join(f"{s['mean']:>8.3f} ± {s['sd']:<5.3f}" for s in cells)
            )
        print(
            f"\npaired, n = {n} triads; ours: Wilcoxon signed-rank (P raw / Holm) and paired t "
            f"(P raw); paper: test {PAPER_TEST}"
        )
        print(f"(the smallest exact Wilcoxon P with {n} triads is 2/2^{n} = {2.0 / 2.0**n:.2g})")
        print(
            f"{'measure':<32} {'comparison':<18} {'ours Δ':>9} {'W':>6} {'P':>11} "
            f"{'P Holm':>11} {'t P':>11} {'paper Δ':>9} {'paper P':>12}"
        )
        for m, (label, _unit) in MEASURES.items():
            for comp in comparisons[m]:
                w, t, paper = comp["wilcoxon"], comp["t"], comp["paper"]
                what = f"{LABELS[comp['b']].split()[0]} vs {LABELS[comp['a']].split()[0]}"
                paper_change = (
                    f"{paper['change_pct']:+.0f} %"
                    if paper.get("change_pct") is not None
                    else paper.get("direction", "—")
                )
                print(
                    f"{label:<32} {what:<18} {_fmt_change(w):>9} "
                    f"{w.get('statistic', float('nan')):>6.1f} {_fmt_p(w):>11} "
                    f"{_fmt_p(w, 'p_adjusted'):>11} {_fmt_p(t):>11} {paper_change:>9} "
                    f"{paper['p_text']:>12}"
                )
        print(f"\nFig. 1E questionnaire: not reported — {QUESTIONNAIRE['reason']}")

    publish(
        "conditions",
        result,
        args.out,
        args.json,
        None if args.no_plot else lambda path: plot(rows, comparisons, path),
        table,
    )
    return 0
