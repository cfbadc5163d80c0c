"""``haptinet bench latency`` — the paper's Fig. 3C–G: predictors against network delay.

Ten simulated triads (one cohort seed) in haptic co-op at R = 10 N on the game's multi-sine,
for each predictor and each constant delay per directed link. Per (predictor, delay): the
remote-copy position error and its overshoot at reversals, the resultant force, its ratio to the
same triad's 0-ms force, the score; and per predictor the slope of the force ratio per 10 ms.
"""

from __future__ import annotations

import argparse
from dataclasses import dataclass
from typing import Any

import numpy as np

from bench.common import machine_info, mean, publish, run_parallel, sd
from devices.headless import TrialConfig, run_trial
from devices.people.params import PersonParams
from devices.people.population import sample_cohort
from game.conditions import Condition
from game.latency import LinkProfile
from game.metrics import slope_per_10ms, turning_points

#: Paper, Fig. 3F: slope of the force ratio per 10 ms of delay.
PAPER_SLOPE = {"nmp": 0.193, "cvmp": 0.051, "ilmp": 0.009}


@dataclass(frozen=True)
class Job:
    group: int
    predictor: str
    delay_ms: float
    people: tuple[PersonParams, ...]
    resistance_n: float
    seconds: float
    seed: int
    trajectory_seed: int
    keep_trace: bool = False


def trial(job: Job) -> dict[str, Any]:
    config = TrialConfig(
        condition=Condition.HAPTIC,
        users=len(job.people),
        resistance_n=job.resistance_n,
        predictor=job.predictor,
        link=LinkProfile(delay_ms=job.delay_ms),
        seconds=job.seconds,
        seed=job.seed,
        trajectory_seed=job.trajectory_seed,
        people=job.people,
    )
    result = run_trial(config, keep_log=job.keep_trace)
    m = result.metrics
    out: dict[str, Any] = {
        "group": job.group,
        "predictor": job.predictor,
        "delay_ms": job.delay_ms,
        "position_error_mm": m["position_error_mm"],
        "reversal_overshoot_mm": m["reversal_overshoot_mm"],
        "resultant_force_n": m["resultant_force_n"],
        "score": m["score"],
        "tracking_mae_cm": m["tracking_mae_cm"],
        "max_rendered_force_n": m["max_rendered_force_n"],
    }
    if job.keep_trace and result.log is not None:
        log = result.log
        # Terminal 0's copy of user 1 against user 1's own measured position, 5–12 s.
        a = (log.t_s >= 5.0) & (log.t_s < 12.0)
        out["trace"] = {
            "t_s": log.t_s[a][::2].round(4).tolist(),
            "true_x_m": log.hand_x[a, 1][::2].round(6).tolist(),
            "copy_x_m": np.nan_to_num(log.copy_x[(0, 1)][a][::2]).round(6).tolist(),
        }
    return out


def jobs(args: argparse.Namespace, predictors: list[str], delays: list[float]) -> list[Job]:
    cohort = sample_cohort(args.seed, n_groups=args.groups, size=3)
    out = []
    for g, triad in enumerate(cohort):
        for p in predictors:
            for d in delays:
                out.append(
                    Job(
                        group=g,
                        predictor=p,
                        delay_ms=d,
                        people=tuple(triad),
                        resistance_n=args.resistance,
                        seconds=args.seconds,
                        # Same seed across predictors and delays: only the condition changes.
                        seed=args.seed * 1000 + g,
                        trajectory_seed=args.seed * 100 + g,
                        keep_trace=(g == 0 and d == max(delays)),
                    )
                )
    return out


def summarise(
    trials: list[dict[str, Any]], predictors: list[str], delays: list[float]
) -> dict[str, Any]:
    by_key = {(t["group"], t["predictor"], t["delay_ms"]): t for t in trials}
    groups = sorted({t["group"] for t in trials})
    rows = []
    slopes: dict[str, float] = {}
    for p in predictors:
        ratios_mean = []
        for d in delays:
            sel = [by_key[(g, p, d)] for g in groups]
            ratios = [
                by_key[(g, p, d)]["resultant_force_n"] / by_key[(g, p, 0.0)]["resultant_force_n"]
                for g in groups
                if (g, p, 0.0) in by_key
            ]
            ratio = mean(ratios)
            ratios_mean.append(ratio)
            rows.append(
                {
                    "predictor": p,
                    "delay_ms": d,
                    "position_error_mm": round(mean(t["position_error_mm"] for t in sel), 4),
                    "reversal_overshoot_mm": round(
                        mean(t["reversal_overshoot_mm"] for t in sel), 4
                    ),
                    "resultant_force_n": round(mean(t["resultant_force_n"] for t in sel), 4),
                    "resultant_force_sd_n": round(sd(t["resultant_force_n"] for t in sel), 4),
                    "force_ratio": round(ratio, 4),
                    "score": round(mean(t["score"] for t in sel), 3),
                    "tracking_mae_cm": round(mean(t["tracking_mae_cm"] for t in sel), 4),
                    "max_rendered_force_n": round(max(t["max_rendered_force_n"] for t in sel), 3),
                    "trials": len(sel),
                }
            )
        slopes[p] = round(slope_per_10ms(delays, ratios_mean), 4)
    return {"rows": rows, "slope_per_10ms": slopes}


def plot(trials: list[dict[str, Any]], summary: dict[str, Any], path: Any) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    colours = {"nmp": "#d62828", "cvmp": "#f4a261", "ilmp": "#2a9d8f"}
    traces = sorted(
        (t for t in trials if "trace" in t), key=lambda t: list(colours).index(t["predictor"])
    )
    rows = summary["rows"]
    preds = sorted({r["predictor"] for r in rows}, key=lambda p: list(colours).index(p))
    fig = plt.figure(figsize=(4.6 * max(len(traces), 2), 7.2))
    grid = fig.add_gridspec(2, max(len(traces), 2))
    # Top row (cf. Fig. 3C): in each predictor's own trial, the partner's true motion and the
    # copy this terminal rendered from the delayed packets.
    for k, t in enumerate(traces):
        ax = fig.add_subplot(grid[0, k])
        tr = t["trace"]
        ts = np.asarray(tr["t_s"])
        true = np.asarray(tr["true_x_m"]) * 100
        copy = np.asarray(tr["copy_x_m"]) * 100
        # Zoom on the fastest reversal of the partner (the same rule for every predictor):
        # at full scale a few millimetres of overshoot would be invisible.
        turns = turning_points(true / 100)
        step = ts[1] - ts[0]
        lead = max(1, round(0.1 / step))
        speed = [abs(true[i] - true[max(0, i - lead)]) for i in turns]
        if turns:
            i = turns[int(np.argmax(speed))]
            sel = (ts >= ts[i] - 0.4) & (ts <= ts[i] + 0.5)
            ax.axhline(true[i], color="k", lw=0.6, ls=":")
        else:
            sel = np.ones_like(ts, dtype=bool)
        ax.plot(ts[sel], true[sel], color="k", lw=1.6, label="true")
        ax.plot(ts[sel], copy[sel], color=colours[t["predictor"]], lw=1.3, label="rendered copy")
        ax.set_title(f"{t['predictor'].upper()}, {t['delay_ms']:g} ms: a reversal (cf. Fig. 3C)")
        ax.set_xlabel("time (s)")
        ax.set_ylabel("remote proxy (cm)")
        ax.legend(fontsize=7)
    ax_err = fig.add_subplot(grid[1, 0])
    ax_ratio = fig.add_subplot(grid[1, 1])
    for p in preds:
        rr = [r for r in rows if r["predictor"] == p]
        d = [r["delay_ms"] for r in rr]
        ax_err.plot(
            d, [r["position_error_mm"] for r in rr], "o-", color=colours[p], label=p.upper()
        )
        ax_ratio.plot(
            d,
            [r["force_ratio"] for r in rr],
            "o-",
            color=colours[p],
            label=f"{p.upper()} slope {summary['slope_per_10ms'][p]:.3f}/10 ms",
        )
    ax_err.set_title("remote-copy position error (cf. Fig. 3D)")
    ax_err.set_xlabel("delay (ms)")
    ax_err.set_ylabel("mm")
    ax_err.legend(fontsize=7)
    ax_ratio.set_title("force ratio to 0 ms (cf. Fig. 3F)")
    ax_ratio.set_xlabel("delay (ms)")
    ax_ratio.axhline(1.0, color="k", lw=0.6, ls="--")
    ax_ratio.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)


def run(args: argparse.Namespace) -> int:
    predictors = [p.strip().lower() for p in args.predictors.split(",") if p.strip()]
    delays = [float(d) for d in args.delays_ms.split(",") if d.strip()]
    if 0.0 not in delays:
        delays = [0.0, *delays]
    all_jobs = jobs(args, predictors, delays)
    trials = run_parallel(trial, all_jobs, args.workers, "latency", quiet=args.json)
    summary = summarise(trials, predictors, delays)
    result = {
        "benchmark": "latency",
        "command": f"haptinet bench latency --predictors {','.join(predictors)} "
        f"--delays-ms {','.join(f'{d:g}' for d in delays)} --seed {args.seed} "
        f"--groups {args.groups} --seconds {args.seconds:g} --resistance {args.resistance:g}",
        "definition": {
            "force_ratio": "resultant force at the delay / the same triad's at 0 ms, mean "
            "over triads",
            "slope_per_10ms": "least-squares slope of (force_ratio − 1) vs delay/10 ms "
            "through the 0-ms point",
            "position_error_mm": "mean |copy − true| of remote proxies over ordered pairs",
            "reversal_overshoot_mm": "mean excursion of the copy beyond the true motion's "
            "running extreme, 0.3 s after each turn",
        },
        "paper_slope_per_10ms": PAPER_SLOPE,
        "machine": machine_info(),
        **summary,
    }

    def table() -> None:
        print(
            f"{'pred':>5} {'delay':>5} {'pos err mm':>10} {'overshoot':>9} {'force N':>8} "
            f"{'ratio':>6} {'score':>6}"
        )
        for r in summary["rows"]:
            print(
                f"{r['predictor']:>5} {r['delay_ms']:5g} {r['position_error_mm']:10.3f} "
                f"{r['reversal_overshoot_mm']:9.3f} {r['resultant_force_n']:8.3f} "
                f"{r['force_ratio']:6.3f} {r['score']:6.1f}"
            )
        for p, s in summary["slope_per_10ms"].items():
            print(f"slope per 10 ms {p}: {s:.4f}  (paper {PAPER_SLOPE.get(p, float('nan'))})")

    publish(
        "latency",
        result,
        args.out,
        args.json,
        None if args.no_plot else lambda path: plot(trials, summary, path),
        table,
    )
    return 0
