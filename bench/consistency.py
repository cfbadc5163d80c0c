"""``haptinet bench consistency`` — the paper's Fig. 1B: force rendering with 1, 2 and 3 users.

Ten simulated triads (one cohort seed) × resistance 4/10/20 N. For each triad and level: every
member alone (Solo), every pair (haptic co-op, 2 users) and the triad (3 users), 20-s trials of
steady strokes on the same target, 0 ms delay. Measured: the trial-averaged resultant force
|Σ F_h| over the steady-stroke samples (box speed ≥ 5 cm/s, where the task needs exactly R), its
error vs the target resistance R, and vs the same triad's single-user force.
"""

from __future__ import annotations

import argparse
from dataclasses import dataclass
from itertools import combinations
from typing import Any

import numpy as np

from bench.common import machine_info, mean, publish, sd
from devices.headless import TrialConfig, run_trial
from devices.people.params import PersonParams
from devices.people.population import sample_cohort
from game.conditions import Condition
from game.metrics import force_error_pct
from harness.parallel import run_parallel

#: Paper, Results: trial-averaged absolute force error vs target within 4 % / 2 % / 3 %.
PAPER_TOLERANCE_PCT = {4.0: 4.0, 10.0: 2.0, 20.0: 3.0}
SERIES_BIN_S = 0.05


@dataclass(frozen=True)
class Job:
    group: int
    resistance_n: float
    members: tuple[int, ...]
    people: tuple[PersonParams, ...]
    seconds: float
    seed: int
    trajectory_seed: int
    predictor: str = "cvmp"


def trial(job: Job) -> dict[str, Any]:
    users = len(job.members)
    config = TrialConfig(
        condition=Condition.SOLO if users == 1 else Condition.HAPTIC,
        users=users,
        resistance_n=job.resistance_n,
        predictor=job.predictor,
        seconds=job.seconds,
        seed=job.seed,
        trajectory_seed=job.trajectory_seed,
        trajectory="strokes",
        people=job.people,
    )
    result = run_trial(config, keep_log=True)
    assert result.log is not None
    resultant = np.abs(np.sum(result.log.handle_force, axis=1))
    per_bin = round(SERIES_BIN_S / result.log.dt_s)
    usable = len(resultant) // per_bin * per_bin
    series = resultant[:usable].reshape(-1, per_bin).mean(axis=1)
    m = result.metrics
    return {
        "group": job.group,
        "resistance_n": job.resistance_n,
        "users": users,
        "members": list(job.members),
        "steady_force_n": m["steady_resultant_force_n"],
        "whole_trial_force_n": m["resultant_force_n"],
        "error_vs_target_pct": m["force_error_vs_target_pct"],
        "steady_fraction": m["steady_fraction"],
        "series": [round(float(v), 4) for v in series],
    }


def jobs(
    seed: int, groups: int, resistances: list[float], seconds: float, predictor: str = "cvmp"
) -> list[Job]:
    cohort = sample_cohort(seed, n_groups=groups, size=3)
    out: list[Job] = []
    for g, triad in enumerate(cohort):
        for r_i, resistance in enumerate(resistances):
            sets = [(m,) for m in range(3)] + list(combinations(range(3), 2)) + [(0, 1, 2)]
            for members in sets:
                out.append(
                    Job(
                        group=g,
                        resistance_n=resistance,
                        members=members,
                        people=tuple(triad[m] for m in members),
                        seconds=seconds,
                        seed=seed * 1000 + g * 10 + r_i,
                        # One target per triad: solo, dyads and triad face the same strokes.
                        trajectory_seed=seed * 100 + g,
                        predictor=predictor,
                    )
                )
    return out


def summarise(trials: list[dict[str, Any]], resistances: list[float]) -> list[dict[str, Any]]:
    rows: list[dict[str, Any]] = []
    for resistance in resistances:
        solo_mean = float("nan")
        for users in (1, 2, 3):
            sel = [t for t in trials if t["resistance_n"] == resistance and t["users"] == users]
            groups = sorted({t["group"] for t in sel})
            # One value per triad (the mean of its solo trials / of its dyads), as in Fig. 1B.
            per_group = [mean(t["steady_force_n"] for t in sel if t["group"] == g) for g in groups]
            force = mean(per_group)
            if users == 1:
                solo_mean = force
            rows.append(
                {
                    "resistance_n": resistance,
                    "users": users,
                    "mean_force_n": round(force, 4),
                    "sd_force_n": round(sd(per_group), 4),
                    "error_vs_target_pct": round(force_error_pct(force, resistance), 3),
                    "error_vs_solo_pct": round(force_error_pct(force, solo_mean), 3),
                    "mean_trial_error_vs_target_pct": round(
                        mean(t["error_vs_target_pct"] for t in sel), 3
                    ),
                    "max_trial_error_vs_target_pct": round(
                        max(t["error_vs_target_pct"] for t in sel), 3
                    ),
                    "whole_trial_force_n": round(mean(t["whole_trial_force_n"] for t in sel), 4),
                    "steady_fraction": round(mean(t["steady_fraction"] for t in sel), 3),
                    "trials": len(sel),
                    "paper_tolerance_pct": PAPER_TOLERANCE_PCT.get(resistance),
                }
            )
    return rows


def plot(trials: list[dict[str, Any]], resistances: list[float], path: Any) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    colours = {1: "#777777", 2: "#2a9d47", 3: "#d62828"}
    fig, axes = plt.subplots(1, len(resistances), figsize=(4.2 * len(resistances), 3.4))
    axes = np.atleast_1d(axes)
    for ax, resistance in zip(axes, resistances, strict=True):
        for users in (1, 2, 3):
            sel = [t for t in trials if t["resistance_n"] == resistance and t["users"] == users]
            if not sel:
                continue
            n = min(len(t["series"]) for t in sel)
            arr = np.array([t["series"][:n] for t in sel])
            t_axis = np.arange(n) * SERIES_BIN_S
            mu, sig = arr.mean(axis=0), arr.std(axis=0)
            label = {1: "single user", 2: "two users", 3: "three users"}[users]
            ax.plot(t_axis, mu, color=colours[users], lw=1.2, label=label)
            ax.fill_between(t_axis, mu - sig, mu + sig, color=colours[users], alpha=0.15, lw=0)
        ax.axhline(resistance, color="k", ls="--", lw=0.8)
        ax.set_title(f"R = {resistance:g} N")
        ax.set_xlabel("time (s)")
        ax.set_ylim(0, resistance * 1.8)
    axes[0].set_ylabel("resultant force |ΣF_h| (N)")
    axes[0].legend(loc="lower right", fontsize=8)
    fig.suptitle("Force rendering with 1, 2, 3 users (cf. paper Fig. 1B), mean ± SD")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def run(args: argparse.Namespace) -> int:
    resistances = [float(x) for x in args.resistances.split(",") if x.strip()]
    all_jobs = jobs(args.seed, args.groups, resistances, args.seconds, args.predictor)
    trials = run_parallel(trial, all_jobs, args.workers, "consistency", quiet=args.json)
    rows = summarise(trials, resistances)
    result = {
        "benchmark": "consistency",
        "command": f"haptinet bench consistency --seed {args.seed} --groups {args.groups} "
        f"--seconds {args.seconds:g} --predictor {args.predictor}",
        "predictor": args.predictor,
        "definition": {
            "target_resistance": "R, the Coulomb level of F_env; in steady sliding the task "
            "requires exactly R",
            "mean_force_n": "mean over triads of the trial-averaged |Σ F_h| on steady samples "
            "(box speed ≥ 5 cm/s and |acceleration| ≤ 0.5 m/s², 50-ms mean), after a 1-s warm-up",
            "error_vs_target_pct": "|mean_force − R| / R",
            "error_vs_solo_pct": "|mean_force(n users) − mean_force(1 user)| / mean_force(1)",
        },
        "machine": machine_info(),
        "rows": rows,
    }

    def table() -> None:
        print(
            f"{'R (N)':>6} {'users':>5} {'force (N)':>10} {'±SD':>6} {'err vs R %':>10} "
            f"{'err vs solo %':>13} {'paper tol %':>11}"
        )
        for r in rows:
            print(
                f"{r['resistance_n']:6g} {r['users']:5d} {r['mean_force_n']:10.3f} "
                f"{r['sd_force_n']:6.3f} {r['error_vs_target_pct']:10.2f} "
                f"{r['error_vs_solo_pct']:13.2f} {r['paper_tolerance_pct'] or float('nan'):11g}"
            )

    publish(
        "consistency",
        result,
        args.out,
        args.json,
        None if args.no_plot else lambda path: plot(trials, resistances, path),
        table,
    )
    return 0
