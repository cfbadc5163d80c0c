"""``haptinet bench latency`` — the paper's Fig. 3C–G: predictors against network delay.

Ten simulated triads (one cohort seed) in haptic co-op at R = 10 N on the game's multi-sine,
for each predictor and each constant delay per directed link. Per (predictor, delay): the
remote-copy position error and its overshoot at reversals, the resultant force, its ratio to the
same triad's 0-ms force, the score; and per predictor the slope of the force ratio per 10 ms.
"""

from __future__ import annotations

import argparse
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np

from bench.common import machine_info, mean, publish, sd
from devices.headless import TrialConfig, run_trial
from devices.people.params import PersonParams
from devices.people.population import sample_cohort
from devices.simulated_robot import RobotParams
from game.conditions import Condition
from game.latency import PROFILES, LinkProfile
from game.metrics import slope_per_10ms, turning_points
from harness.parallel import run_parallel

#: Paper, Fig. 3F: slope of the force ratio per 10 ms of delay.
PAPER_SLOPE = {"nmp": 0.193, "cvmp": 0.051, "ilmp": 0.009}


@dataclass(frozen=True)
class NetworkCondition:
    """One network condition: a constant delay on every link, or named per-pair links."""

    label: str
    delay_ms: float
    link: LinkProfile = field(default_factory=LinkProfile)
    pair_links: tuple[tuple[int, int, LinkProfile], ...] = ()


def constant(delay_ms: float) -> NetworkCondition:
    return NetworkCondition(f"{delay_ms:g}ms", delay_ms, LinkProfile(delay_ms=delay_ms))


def intercity() -> NetworkCondition:
    """The paper's three intercity links in one triad: A–B, A–C, B–C (Fig. 4B), with jitter."""
    ab, ac, bc = (PROFILES[f"intercity-{k}"] for k in ("ab", "ac", "bc"))
    mean = (ab.delay_ms + ac.delay_ms + bc.delay_ms) / 3
    return NetworkCondition("intercity", mean, ab, ((0, 1, ab), (0, 2, ac), (1, 2, bc)))


def stress_100ms() -> NetworkCondition:
    """The stress case: 100 ms each way, twice the paper's largest delay."""
    return constant(100.0)


EXTRAS = {"intercity": intercity, "100": stress_100ms}


@dataclass(frozen=True)
class Job:
    group: int
    predictor: str
    condition: NetworkCondition
    people: tuple[PersonParams, ...]
    resistance_n: float
    seconds: float
    seed: int
    trajectory_seed: int
    keep_trace: bool = False
    model_path: str | None = None
    #: Robot measurement variants (for finding out what makes CVMP good or bad here).
    velocity_cutoff_hz: float | None = None
    jitter_ms: float = 0.0


def trial(job: Job) -> dict[str, Any]:
    c = job.condition
    robot = RobotParams()
    if job.velocity_cutoff_hz is not None:
        robot = replace(robot, velocity_cutoff_hz=job.velocity_cutoff_hz)
    link = replace(c.link, jitter_ms=max(c.link.jitter_ms, job.jitter_ms))
    pair_links = tuple(
        (i, j, replace(p, jitter_ms=max(p.jitter_ms, job.jitter_ms))) for i, j, p in c.pair_links
    )
    config = TrialConfig(
        condition=Condition.HAPTIC,
        users=len(job.people),
        resistance_n=job.resistance_n,
        predictor=job.predictor,
        link=link,
        pair_links=pair_links,
        robot=robot,
        seconds=job.seconds,
        seed=job.seed,
        trajectory_seed=job.trajectory_seed,
        people=job.people,
        model_path=job.model_path,
    )
    result = run_trial(config, keep_log=job.keep_trace)
    m = result.metrics
    out: dict[str, Any] = {
        "group": job.group,
        "predictor": job.predictor,
        "label": c.label,
        "delay_ms": c.delay_ms,
        "position_error_mm": m["position_error_mm"],
        "reversal_overshoot_mm": m["reversal_overshoot_mm"],
        "resultant_force_n": m["resultant_force_n"],
        "score": m["score"],
        "tracking_mae_cm": m["tracking_mae_cm"],
        "max_rendered_force_n": m["max_rendered_force_n"],
        "max_energy_j": m["max_energy_j"],
        "predictor_stats": m["predictor_stats"],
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


def jobs(
    args: argparse.Namespace, predictors: list[str], conditions: list[NetworkCondition]
) -> list[Job]:
    pop_seed = args.population_seed if args.population_seed is not None else args.seed
    traj_seed = args.trajectory_seed if args.trajectory_seed is not None else args.seed
    cohort = sample_cohort(pop_seed, n_groups=args.groups, size=3)
    trace_label = "50ms" if any(c.label == "50ms" for c in conditions) else conditions[-1].label
    out = []
    for g, triad in enumerate(cohort):
        for p in predictors:
            for c in conditions:
                out.append(
                    Job(
                        group=g,
                        predictor=p,
                        condition=c,
                        people=tuple(triad),
                        resistance_n=args.resistance,
                        seconds=args.seconds,
                        # Same seed across predictors and delays: only the condition changes.
                        seed=pop_seed * 1000 + g,
                        trajectory_seed=traj_seed * 100 + g,
                        keep_trace=(g == 0 and c.label == trace_label),
                        model_path=str(args.model) if args.model else None,
                        velocity_cutoff_hz=args.velocity_cutoff_hz,
                        jitter_ms=args.jitter_ms,
                    )
                )
    return out


def _row(p: str, label: str, sel: list[dict[str, Any]], ratios: list[float]) -> dict[str, Any]:
    made = sum(t["predictor_stats"]["predictions"] for t in sel)
    return {
        "predictor": p,
        "link": label,
        "delay_ms": round(sel[0]["delay_ms"], 3),
        "position_error_mm": round(mean(t["position_error_mm"] for t in sel), 4),
        "reversal_overshoot_mm": round(mean(t["reversal_overshoot_mm"] for t in sel), 4),
        "resultant_force_n": round(mean(t["resultant_force_n"] for t in sel), 4),
        "resultant_force_sd_n": round(sd(t["resultant_force_n"] for t in sel), 4),
        "force_ratio": round(mean(ratios), 4),
        "score": round(mean(t["score"] for t in sel), 3),
        "tracking_mae_cm": round(mean(t["tracking_mae_cm"] for t in sel), 4),
        "max_rendered_force_n": round(max(t["max_rendered_force_n"] for t in sel), 3),
        "max_energy_j": round(max(t["max_energy_j"] for t in sel), 4),
        "guard_saturated_rate": round(
            sum(t["predictor_stats"]["guard_saturated"] for t in sel) / made, 4
        )
        if made
        else None,
        "fallbacks": sum(t["predictor_stats"]["fallbacks"] for t in sel),
        "trials": len(sel),
    }


def summarise(
    trials: list[dict[str, Any]], predictors: list[str], conditions: list[NetworkCondition]
) -> dict[str, Any]:
    by_key = {(t["group"], t["predictor"], t["label"]): t for t in trials}
    groups = sorted({t["group"] for t in trials})
    main = [c for c in conditions if c.label.endswith("ms") and c.delay_ms <= 50.0]
    rows, extra_rows = [], []
    slopes: dict[str, float] = {}
    for p in predictors:
        means = []
        for c in conditions:
            sel = [by_key[(g, p, c.label)] for g in groups]
            ratios = [
                by_key[(g, p, c.label)]["resultant_force_n"]
                / by_key[(g, p, "0ms")]["resultant_force_n"]
                for g in groups
            ]
            row = _row(p, c.label, sel, ratios)
            if c in main:
                rows.append(row)
                means.append(row["force_ratio"])
            else:
                extra_rows.append(row)
        slopes[p] = round(slope_per_10ms([c.delay_ms for c in main], means), 4)
    return {"rows": rows, "extra_rows": extra_rows, "slope_per_10ms": slopes}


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
    ax_score = fig.add_subplot(grid[1, 2]) if grid.ncols > 2 else None
    for p in preds:
        rr = [r for r in rows if r["predictor"] == p]
        d = [r["delay_ms"] for r in rr]
        ax_err.plot(
            d, [r["position_error_mm"] for r in rr], "o-", color=colours[p], label=p.upper()
        )
        if ax_score is not None:
            ax_score.plot(d, [r["score"] for r in rr], "o-", color=colours[p], label=p.upper())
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
    if ax_score is not None:
        ax_score.set_title("score (cf. Fig. 3G)")
        ax_score.set_xlabel("delay (ms)")
        ax_score.set_ylabel("caught / dropped (%)")
        ax_score.legend(fontsize=7)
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
    conditions = [constant(d) for d in delays]
    for name in (e.strip() for e in args.extra.split(",") if e.strip() and e != "none"):
        if name not in EXTRAS:
            raise SystemExit(f"haptinet: unknown extra condition {name!r}; known: {list(EXTRAS)}")
        conditions.append(EXTRAS[name]())
    if "ilmp" in predictors:
        from predictors.model_file import ModelFileError
        from predictors.registry import load_bundle

        try:
            load_bundle(args.model)  # refuse a bad model here, not in every worker
        except ModelFileError as exc:
            raise SystemExit(f"haptinet: {exc}") from None
    all_jobs = jobs(args, predictors, conditions)
    trials = run_parallel(trial, all_jobs, args.workers, "latency", quiet=args.json)
    summary = summarise(trials, predictors, conditions)
    result = {
        "benchmark": "latency",
        "command": f"haptinet bench latency --predictors {','.join(predictors)} "
        f"--delays-ms {','.join(f'{d:g}' for d in delays)} --extra {args.extra} "
        f"--seed {args.seed} --groups {args.groups} --seconds {args.seconds:g} "
        f"--resistance {args.resistance:g}"
        + (f" --population-seed {args.population_seed}" if args.population_seed is not None else "")
        + (f" --trajectory-seed {args.trajectory_seed}" if args.trajectory_seed is not None else "")
        + (f" --model {args.model}" if args.model else "")
        + (
            f" --velocity-cutoff-hz {args.velocity_cutoff_hz:g}"
            if args.velocity_cutoff_hz is not None
            else ""
        )
        + (f" --jitter-ms {args.jitter_ms:g}" if args.jitter_ms else ""),
        "definition": {
            "force_ratio": "resultant force under the condition / the same triad's at 0 ms, "
            "mean over triads",
            "slope_per_10ms": "least-squares slope of (force_ratio − 1) vs delay/10 ms "
            "through the 0-ms point, over the constant delays ≤ 50 ms",
            "position_error_mm": "mean |copy − true| of remote proxies over ordered pairs",
            "reversal_overshoot_mm": "mean excursion of the copy beyond the true motion's "
            "running extreme, 0.3 s after each turn",
            "intercity": "links A–B 34.5, A–C 40.1, B–C 43.8 ms with 2.5–3.5 ms jitter",
            "guard_saturated_rate": "ILMP packets whose prediction the guard had to clip",
        },
        "paper_slope_per_10ms": PAPER_SLOPE,
        "machine": machine_info(),
        **summary,
    }

    def table() -> None:
        print(
            f"{'pred':>5} {'link':>9} {'pos err mm':>10} {'overshoot':>9} {'force N':>8} "
            f"{'ratio':>6} {'score':>6}"
        )
        for r in [*summary["rows"], *summary["extra_rows"]]:
            print(
                f"{r['predictor']:>5} {r['link']:>9} {r['position_error_mm']:10.3f} "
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
