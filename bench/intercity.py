"""``haptinet bench intercity`` — the paper's Fig. 4D–F: remote validation over three city links.

Protocol (paper, Results "Long-distance deployment of HaptiNet across 4000 km", Fig. 4A–F):
triads whose members sit in three cities A, B, C, linked A–B 34.5 ms, A–C 40.1 ms, B–C 43.8 ms
(:data:`game.latency.PROFILES` ``intercity-ab/-ac/-bc``, with jitter). Each triad plays

1. **baseline**: every member alone (Solo), ``--trials`` trials each;
2. **training**: Solo (every member alone), Co-op 1 (haptic co-op, CVMP) and Co-op 2 (haptic
   co-op, ILMP), ``--trials`` each, in an order drawn per triad from ``--seed``;
3. **post-training test**: the same three conditions, in a second drawn order.

Links: :class:`devices.headless.TrialConfig` takes per-pair links (``pair_links``), so member 0
is city A, 1 is B and 2 is C and every co-op trial runs over all three links at once, as the
paper's triads did — no rotation or averaging over single-link trials is needed.

Measures per triad, phase and condition (the triad is the subject, as in Fig. 4D's dots):
score (% caught) and tracking MAE (Solo: the mean over the three members; Co-op: the shared
box); |F_h|, each member's mean absolute applied force, averaged over the members; |F_res|, the
mean |Σ F_h| of the group (Solo: each member's own |F_h|, averaged). Both forces are divided by
the triad's baseline |F_h| (the mean over its members of their baseline Solo |F_h|), as Fig. 4F
normalises "to |F_h| during the baseline period".

Statistics (:mod:`bench.stats`): one-way RM-ANOVA over the three conditions per phase, then all
pairs by paired t (or Wilcoxon, ``--posthoc``), Holm-corrected; and baseline Solo vs post-test
Solo, which for simulated people is a check, not a finding: they do not learn or tire between
trials (each trial builds a fresh :class:`~devices.people.human.SimulatedHuman`), so the order of
conditions and the phase change nothing but the noise and target seeds.

The questionnaire of Fig. 4E is not simulated: simulated people have no opinions.
"""

from __future__ import annotations

import argparse
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from functools import partial
from typing import TYPE_CHECKING, Any

import numpy as np

from bench.common import machine_info, publish

if TYPE_CHECKING:
    from pathlib import Path

    from devices.people.params import PersonParams
    from game.latency import LinkProfile

#: Conditions in table / post-hoc order (Solo first: every comparison is b relative to a).
CONDITIONS: tuple[str, ...] = ("Solo", "Co-op 1", "Co-op 2")
#: The predictor each co-op condition uses (paper: Co-op 1 = CVMP, Co-op 2 = ILMP).
PREDICTOR: dict[str, str] = {"Co-op 1": "cvmp", "Co-op 2": "ilmp"}
PHASES: tuple[str, ...] = ("baseline", "training", "post-test")
#: Phases with all three conditions (baseline is Solo only).
SESSIONS: tuple[str, ...] = ("training", "post-test")
MEASURES: tuple[str, ...] = ("score", "tracking_mae_cm", "f_h_norm", "f_res_norm")
LABELS: dict[str, str] = {
    "score": "score (%)",
    "tracking_mae_cm": "tracking MAE (cm)",
    "f_h_norm": "|F_h| / baseline |F_h|",
    "f_res_norm": "|F_res| / baseline |F_h|",
}
#: Member slot → city, and the three links (paper Fig. 4B; profiles in game/latency.py).
CITIES: tuple[str, ...] = ("A", "B", "C")
LINKS: tuple[tuple[int, int, str], ...] = (
    (0, 1, "intercity-ab"),
    (0, 2, "intercity-ac"),
    (1, 2, "intercity-bc"),
)

#: The paper's statements (Results, Fig. 4D–F; Tables S15–S17 are not in the text we have), as
#: data. "<0.001" / "ns" are the paper's; None where the paper states nothing about that pair.
PAPER: dict[str, Any] = {
    "participants": 48,
    "triads": 16,
    "link_delay_ms": {"A-B": 34.5, "A-C": 40.1, "B-C": 43.8},
    "measures": {
        "score": {
            phase: {
                "anova_p": "<0.001",
                "posthoc": {
                    "Solo vs Co-op 1": None,
                    "Solo vs Co-op 2": "<0.001 (Co-op 2 higher)",
                    "Co-op 1 vs Co-op 2": "<0.001 (Co-op 2 higher)",
                },
            }
            for phase in SESSIONS
        },
        "tracking_mae_cm": {
            phase: {
                "anova_p": None,
                "posthoc": {
                    "Solo vs Co-op 1": None,
                    "Solo vs Co-op 2": None,
                    "Co-op 1 vs Co-op 2": None,
                },
                "text": "Tracking MAE showed a consistent pattern (Fig. S10)",
            }
            for phase in SESSIONS
        },
        "f_h_norm": {
            phase: {
                "anova_p": None,
                "posthoc": {
                    "Solo vs Co-op 1": None,
                    "Solo vs Co-op 2": None,
                    "Co-op 1 vs Co-op 2": "ns",
                },
            }
            for phase in SESSIONS
        },
        "f_res_norm": {
            phase: {
                "anova_p": "<0.001",
                "posthoc": {
                    "Solo vs Co-op 1": "<0.001",
                    "Solo vs Co-op 2": "ns",
                    "Co-op 1 vs Co-op 2": "<0.001",
                },
            }
            for phase in SESSIONS
        },
    },
    "questionnaire": {
        "engagement": {
            "Solo vs Co-op 2": "0.003",
            "Co-op 1 vs Co-op 2": "<0.001",
            "Solo vs Co-op 1": "0.445",
        },
        "haptic_realism": {
            "Solo vs Co-op 1": "0.003",
            "Co-op 1 vs Co-op 2": "0.012",
            "Solo vs Co-op 2": "0.539",
        },
        "coop_difficulty": {"Co-op 1 vs Co-op 2": "0.047"},
        "coop_realism": {"Co-op 1 vs Co-op 2": "<0.001"},
    },
}
QUESTIONNAIRE_NOTE = (
    "Fig. 4E (engagement, haptic realism, co-op difficulty, co-op realism) is not reproduced: "
    "simulated people have no opinions. The paper's P values are kept under paper.questionnaire."
)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    # The paper's 48 participants = 16 triads (bench/cli.py's common default is 10).
    parser.set_defaults(groups=16)
    for action in parser._actions:
        if "--groups" in action.option_strings:
            action.help = "simulated triads (default: 16, the paper's 48 participants)"
    parser.add_argument(
        "--trials", type=int, default=3, help="trials per condition per phase (default: 3)"
    )
    parser.add_argument("--resistance", type=float, default=10.0, help="N (default: 10)")
    parser.add_argument("--model", default=None, help="ILMP model file (default: shipped)")
    parser.add_argument(
        "--posthoc",
        choices=("t", "wilcoxon"),
        default="t",
        help="post-hoc paired test, Holm-corrected (default: t)",
    )


# --------------------------------------------------------------------------- trials


@dataclass(frozen=True)
class Job:
    group: int
    phase: str
    condition: str
    rep: int
    #: Triad slots playing this trial: one member (Solo) or all three (Co-op).
    members: tuple[int, ...]
    people: tuple[PersonParams, ...]
    pair_links: tuple[tuple[int, int, LinkProfile], ...]
    seconds: float
    resistance_n: float
    seed: int
    trajectory_seed: int
    model_path: str | None


def _seed(*parts: int) -> int:
    """A 31-bit seed from a tuple of ints (numpy's SeedSequence hash: distinct tuples, distinct
    seeds with overwhelming probability, independent of how many trials are asked for)."""
    return int(np.random.SeedSequence(list(parts)).generate_state(1)[0] >> 1)


def condition_orders(seed: int, groups: int) -> list[dict[str, list[str]]]:
    """Per triad and session phase, the order its three conditions are played in (seeded)."""
    out: list[dict[str, list[str]]] = []
    for g in range(groups):
        orders: dict[str, list[str]] = {}
        for p_i, phase in enumerate(SESSIONS):
            rng = np.random.default_rng([seed, g, p_i, 7])
            orders[phase] = [CONDITIONS[i] for i in rng.permutation(len(CONDITIONS))]
        out.append(orders)
    return out


def make_jobs(
    seed: int,
    groups: int,
    trials: int,
    seconds: float,
    resistance_n: float,
    model_path: str | None,
    orders: list[dict[str, list[str]]],
) -> list[Job]:
    from devices.people.population import sample_cohort
    from game.latency import parse_profile

    links = tuple((i, j, parse_profile(name)) for i, j, name in LINKS)
    cohort = sample_cohort(seed, n_groups=groups, size=3)
    out: list[Job] = []
    for g, triad in enumerate(cohort):
        for p_i, phase in enumerate(PHASES):
            played = ["Solo"] if phase == "baseline" else orders[g][phase]
            for condition in played:
                c_i = CONDITIONS.index(condition)
                sets = [(m,) for m in range(3)] if condition == "Solo" else [(0, 1, 2)]
                for rep in range(trials):
                    # One target per (triad, phase, repetition): the three conditions (and the
                    # three solo members) face the same trajectory, so condition is what differs.
                    trajectory_seed = _seed(seed, g, p_i, rep, 1)
                    for members in sets:
                        out.append(
                            Job(
                                group=g,
                                phase=phase,
                                condition=condition,
                                rep=rep,
                                members=members,
                                people=tuple(triad[m] for m in members),
                                pair_links=links if len(members) == 3 else (),
                                seconds=seconds,
                                resistance_n=resistance_n,
                                seed=_seed(seed, g, p_i, c_i, rep, members[0], len(members)),
                                trajectory_seed=trajectory_seed,
                                model_path=model_path,
                            )
                        )
    return out


def trial(job: Job) -> dict[str, Any]:
    from devices.headless import TrialConfig, run_trial
    from game.conditions import Condition

    users = len(job.members)
    config = TrialConfig(
        condition=Condition.SOLO if users == 1 else Condition.HAPTIC,
        users=users,
        resistance_n=job.resistance_n,
        predictor=PREDICTOR.get(job.condition, "cvmp"),
        pair_links=job.pair_links,
        seconds=job.seconds,
        seed=job.seed,
        trajectory_seed=job.trajectory_seed,
        people=job.people,
        model_path=job.model_path,
    )
    m = run_trial(config).metrics
    return {
        "group": job.group,
        "phase": job.phase,
        "condition": job.condition,
        "rep": job.rep,
        "members": list(job.members),
        "predictor": config.predictor if users > 1 else None,
        "seed": job.seed,
        "trajectory_seed": job.trajectory_seed,
        "score": m["score"],
        "tracking_mae_cm": m["tracking_mae_cm"],
        "applied_force_n": m["applied_force_n"],
        "resultant_force_n": m["resultant_force_n"],
        "position_error_mm": m["position_error_mm"],
        "guard_saturated_rate": m["predictor_stats"]["guard_saturated_rate"],
    }


# --------------------------------------------------------------------------- per-triad values


def _mean(values: Sequence[float]) -> float:
    return float(np.mean(np.asarray(values, dtype=np.float64)))


def per_triad(trials: list[dict[str, Any]], groups: int) -> list[dict[str, Any]]:
    """One record per triad: its baseline reference and, per phase and condition, the four
    measures (plus the raw forces they come from)."""
    out: list[dict[str, Any]] = []
    for g in range(groups):
        mine = [t for t in trials if t["group"] == g]
        base = [t for t in mine if t["phase"] == "baseline"]
        # Each member's baseline |F_h| (mean over their trials), then the triad mean.
        member_base = [
            _mean([t["applied_force_n"][0] for t in base if t["members"] == [m]]) for m in range(3)
        ]
        ref = _mean(member_base)
        phases: dict[str, dict[str, dict[str, Any]]] = {}
        for phase in PHASES:
            phases[phase] = {}
            for condition in ("Solo",) if phase == "baseline" else CONDITIONS:
                sel = [t for t in mine if t["phase"] == phase and t["condition"] == condition]
                if condition == "Solo":
                    # Per member: mean over trials; the triad's value is the members' mean.
                    by_member = [[t for t in sel if t["members"] == [m]] for m in range(3)]
                    applied = [_mean([t["applied_force_n"][0] for t in b]) for b in by_member]
                    resultant = [_mean([t["resultant_force_n"] for t in b]) for b in by_member]
                    score = _mean([_mean([t["score"] for t in b]) for b in by_member])
                    mae = _mean([_mean([t["tracking_mae_cm"] for t in b]) for b in by_member])
                    res = _mean(resultant)
                else:
                    applied = [_mean([t["applied_force_n"][m] for t in sel]) for m in range(3)]
                    score = _mean([t["score"] for t in sel])
                    mae = _mean([t["tracking_mae_cm"] for t in sel])
                    res = _mean([t["resultant_force_n"] for t in sel])
                phases[phase][condition] = {
                    "trials": len(sel),
                    "score": score,
                    "tracking_mae_cm": mae,
                    "f_h_norm": _mean(applied) / ref,
                    "f_res_norm": res / ref,
                    "applied_force_n": applied,
                    "resultant_force_n": res,
                }
        out.append(
            {"group": g, "baseline_f_h_n": member_base, "baseline_ref_n": ref, "phases": phases}
        )
    return out


def values(triads: list[dict[str, Any]], phase: str, condition: str, measure: str) -> list[float]:
    """One value per triad (in triad order)."""
    return [float(t["phases"][phase][condition][measure]) for t in triads]


# --------------------------------------------------------------------------- statistics


def _guarded(fn: Callable[[], Any]) -> Any:
    """A statistic's JSON, or ``{"error": why}`` for degenerate data (bench.stats refuses it)."""
    try:
        result = fn()
    except ValueError as exc:
        return {"error": str(exc)}
    if isinstance(result, list):
        return [r.to_json() for r in result]
    return result.to_json()


def statistics(triads: list[dict[str, Any]], posthoc_test: str) -> dict[str, Any]:
    from bench import stats

    test: Any = posthoc_test
    summaries: dict[str, Any] = {}
    comparisons: dict[str, Any] = {}
    for measure in MEASURES:
        summaries[measure] = {}
        comparisons[measure] = {}
        for phase in PHASES:
            conds = ("Solo",) if phase == "baseline" else CONDITIONS
            summaries[measure][phase] = {
                c: _guarded(partial(stats.summarise, values(triads, phase, c, measure)))
                for c in conds
            }
        for phase in SESSIONS:
            data = {c: values(triads, phase, c, measure) for c in CONDITIONS}
            comparisons[measure][phase] = {
                "anova": _guarded(partial(stats.rm_anova, data)),
                "posthoc": _guarded(partial(stats.posthoc, data, test=test)),
            }
        a = values(triads, "baseline", "Solo", measure)
        b = values(triads, "post-test", "Solo", measure)
        comparisons[measure]["baseline_vs_post_solo"] = _guarded(
            partial(stats.paired, a, b, ("baseline Solo", "post-test Solo"), test=test)
        )
    return {"summaries": summaries, "comparisons": comparisons}


# --------------------------------------------------------------------------- output


def _p_text(p: float | None) -> str:
    if p is None:
        return "—"
    from bench.stats import format_p

    return format_p(p).removeprefix("P ").removeprefix("= ").replace("< ", "<")


def _posthoc_p(entry: Any, a: str, b: str) -> float | None:
    if not isinstance(entry, list):
        return None
    for c in entry:
        if c["a"] == a and c["b"] == b:
            return float(c["p_adjusted"])
    return None


PAIRS: tuple[tuple[str, str], ...] = (
    ("Solo", "Co-op 1"),
    ("Solo", "Co-op 2"),
    ("Co-op 1", "Co-op 2"),
)


def print_table(result: Mapping[str, Any]) -> None:
    n = result["options"]["groups"]
    summ = result["summaries"]
    comp = result["comparisons"]
    paper = result["paper"]["measures"]
    print(
        f"intercity (Fig. 4D-F): {n} triads (paper: {PAPER['triads']} triads, "
        f"{PAPER['participants']} participants); RM-ANOVA over conditions, post-hoc "
        f"{result['options']['posthoc_test']} (Holm); P ours (paper)"
    )
    header = (
        f"{'measure':<24} {'phase':<9} {'n':>3} {'Solo':>15} {'Co-op 1 CVMP':>15} "
        f"{'Co-op 2 ILMP':>15}  {'ANOVA P':<16} {'S–C1':<16} {'S–C2':<16} {'C1–C2':<16}"
    )
    print(header)
    for measure in MEASURES:
        for phase in PHASES:
            cells = []
            for c in CONDITIONS:
                s = summ[measure][phase].get(c)
                cells.append(f"{s['mean']:7.3f} ± {s['sd']:5.3f}" if s and "mean" in s else "—")
            if phase == "baseline":
                p_cols = ["" for _ in range(4)]
            else:
                an = comp[measure][phase]["anova"]
                ph = comp[measure][phase]["posthoc"]
                pp = paper[measure][phase]
                ours = [an.get("p") if "p" in an else None] + [
                    _posthoc_p(ph, a, b) for a, b in PAIRS
                ]
                theirs = [pp["anova_p"]] + [pp["posthoc"][f"{a} vs {b}"] for a, b in PAIRS]
                p_cols = [
                    f"{_p_text(o)} ({(t or '—').split(' ')[0]})"
                    for o, t in zip(ours, theirs, strict=True)
                ]
            n_phase = summ[measure][phase]["Solo"].get("n", "")
            print(
                f"{LABELS[measure]:<24} {phase:<9} {n_phase!s:>3} {cells[0]:>15} {cells[1]:>15} "
                f"{cells[2]:>15}  {p_cols[0]:<16} {p_cols[1]:<16} {p_cols[2]:<16} {p_cols[3]:<16}"
            )
    print("baseline Solo vs post-test Solo (no learning is modelled, so any difference is noise):")
    for measure in MEASURES:
        c = comp[measure]["baseline_vs_post_solo"]
        text = f"{c['test']}, P = {_p_text(c['p'])}" if "p" in c else c["error"]
        print(f"  {LABELS[measure]:<24} {text}")
    print(f"questionnaire (Fig. 4E): {QUESTIONNAIRE_NOTE}")


def plot(result: Mapping[str, Any], path: Path) -> None:
    import matplotlib

    from bench.stats import stars

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    triads = result["triads"]
    comp = result["comparisons"]
    colours = {"Solo": "#8d8d8d", "Co-op 1": "#f4a259", "Co-op 2": "#2a9d8f"}
    fig, axes = plt.subplots(1, len(MEASURES), figsize=(4.4 * len(MEASURES), 3.8))
    rng = np.random.default_rng(0)
    for ax, measure in zip(axes, MEASURES, strict=True):
        x = 0.0
        ticks: list[float] = []
        tick_labels: list[str] = []
        top = max(
            float(cell[measure])
            for t in triads
            for ph in t["phases"].values()
            for cell in ph.values()
        )
        for phase in PHASES:
            conds = ("Solo",) if phase == "baseline" else CONDITIONS
            pos: dict[str, float] = {}
            for c in conds:
                vals = np.asarray(values(triads, phase, c, measure))
                pos[c] = x
                if measure.startswith("f_"):
                    ax.boxplot(
                        vals,
                        positions=[x],
                        widths=0.6,
                        patch_artist=True,
                        showfliers=False,
                        boxprops={"facecolor": colours[c], "alpha": 0.5},
                        medianprops={"color": "k"},
                    )
                else:
                    ax.bar(
                        x,
                        vals.mean(),
                        0.7,
                        color=colours[c],
                        alpha=0.6,
                        label=c if phase == "training" else None,
                    )
                ax.scatter(x + rng.uniform(-0.15, 0.15, vals.size), vals, s=9, color="k", zorder=3)
                x += 1.0
            ticks.append(float(np.mean(list(pos.values()))))
            tick_labels.append(phase)
            if phase in SESSIONS:
                ph = comp[measure][phase]["posthoc"]
                for k, (a, b) in enumerate(PAIRS):
                    y = top * (1.06 + 0.09 * k)
                    ax.plot(
                        [pos[a], pos[a], pos[b], pos[b]],
                        [y * 0.985, y, y, y * 0.985],
                        color="k",
                        lw=0.7,
                    )
                    ax.text(
                        (pos[a] + pos[b]) / 2,
                        y,
                        stars(_posthoc_p(ph, a, b)),
                        ha="center",
                        va="bottom",
                        fontsize=7,
                    )
            x += 0.6
        ax.set_xticks(ticks, tick_labels)
        ax.set_ylabel(LABELS[measure])
        ax.set_ylim(0, top * 1.4)
    axes[0].legend(loc="upper left", fontsize=7)
    fig.suptitle(
        f"Intercity links A–B 34.5, A–C 40.1, B–C 43.8 ms (cf. paper Fig. 4D, 4F), "
        f"{result['options']['groups']} simulated triads; Co-op 1 = CVMP, Co-op 2 = ILMP; "
        "Holm post-hoc marks"
    )
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def run(args: argparse.Namespace) -> int:
    from harness.parallel import run_parallel

    if args.groups < 2:
        raise SystemExit("bench intercity: need --groups ≥ 2 (triads are the subjects)")
    if args.trials < 1:
        raise SystemExit("bench intercity: need --trials ≥ 1")
    model = str(args.model) if args.model is not None else None
    orders = condition_orders(args.seed, args.groups)
    jobs = make_jobs(
        args.seed, args.groups, args.trials, args.seconds, args.resistance, model, orders
    )
    trials = run_parallel(trial, jobs, args.workers, "intercity", quiet=args.json)
    triads = per_triad(trials, args.groups)
    for t, o in zip(triads, orders, strict=True):
        t["order"] = o
    result: dict[str, Any] = {
        "benchmark": "intercity",
        "command": f"haptinet bench intercity --seed {args.seed} --groups {args.groups} "
        f"--trials {args.trials} --seconds {args.seconds:g} --resistance {args.resistance:g} "
        f"--posthoc {args.posthoc}" + (f" --model {model}" if model else ""),
        "options": {
            "seed": args.seed,
            "groups": args.groups,
            "trials": args.trials,
            "seconds": args.seconds,
            "resistance_n": args.resistance,
            "model": model or "default",
            "posthoc_test": args.posthoc,
            "workers": args.workers,
        },
        "protocol": {
            "phases": {p: (["Solo"] if p == "baseline" else list(CONDITIONS)) for p in PHASES},
            "predictors": PREDICTOR,
            "cities": {f"member {i}": c for i, c in enumerate(CITIES)},
            "links": [{"between": [CITIES[i], CITIES[j]], "profile": name} for i, j, name in LINKS],
            "links_note": "TrialConfig.pair_links: every co-op trial runs over all three links at "
            "once (member 0 = A, 1 = B, 2 = C), no rotation needed",
            "subject": "triad (Solo values: mean over its three members)",
            "normalisation": "f_h_norm = mean over members of |F_h| / ref; f_res_norm = mean "
            "|Σ F_h| / ref; ref = mean over the triad's members of their baseline Solo |F_h|",
            "targets": "one multisine per (triad, phase, repetition), shared by the conditions",
            "learning": "none: simulated people neither learn nor tire between trials, so the "
            "condition order and the phase only change seeds",
        },
        "questionnaire": QUESTIONNAIRE_NOTE,
        "paper": PAPER,
        "machine": machine_info(),
        **statistics(triads, args.posthoc),
        "triads": triads,
        "trials": trials,
    }
    publish(
        "intercity",
        result,
        args.out,
        args.json,
        None if args.no_plot else lambda path: plot(result, path),
        lambda: print_table(result),
    )
    return 0
