"""``haptinet bench channel`` — the haptic channel beyond the paper: long, jittery, lossy links,
the delay gain schedule against the passivity layer, for each predictor, in rooms of 3 and 6.

Simulated groups (one cohort seed) in haptic co-op at R = 10 N on the game's multi-sine. Per
(users, channel, predictor, delay): the resultant force and its ratio to the same group's
0-ms trial with the same predictor (the paper's conditions: the gain schedule, no jitter or
loss), the remote-copy error, the largest kinetic energy and rendered force (a limit cycle shows
in both), the passivity layer's worst overdraw and the share of steps it acted, and the score.
Links beyond 0 ms carry ``--jitter-ms`` of jitter and ``--loss`` loss in each direction.

``--deadbands off,on``: every condition without and with the perceptual deadband on the state
stream (``game.deadband``; a room's thresholds for each predictor unless ``--deadband-k``,
``--deadband-floor`` or ``--deadband-interval-ms`` say otherwise), with the state packets each
terminal sent per second.
"""

from __future__ import annotations

import argparse
import sys
from dataclasses import asdict, dataclass, replace
from typing import Any

from bench.common import machine_info, mean, publish, sd
from devices.headless import TrialConfig, run_trial
from devices.people.params import PersonParams
from devices.people.population import sample_cohort
from game.conditions import Condition
from game.deadband import DeadbandParams
from game.latency import LinkProfile
from predictors.ilmp import MAX_BRIDGED_GAP_S, ILMPOptions

#: The device's force limit: a trial that reaches it is rendering a limit cycle, not the task.
SATURATED_N = 59.9


@dataclass(frozen=True)
class Job:
    group: int
    users: int
    channel: str
    predictor: str
    delay_ms: float
    jitter_ms: float
    loss: float
    deadband: bool
    deadband_params: DeadbandParams
    people: tuple[PersonParams, ...]
    resistance_n: float
    seconds: float
    seed: int
    #: The ILMP's switches (None: as shipped; ``--ilmp-bridge-ms`` sets its history bridge).
    ilmp_options: ILMPOptions | None = None


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.set_defaults(groups=6, seed=1515)
    for action in parser._actions:
        if "--groups" in action.option_strings:
            action.help = "simulated groups per room size (default: 6)"
        if "--seed" in action.option_strings:
            action.help = "cohort seed (default: 1515, this benchmark's own)"
    parser.add_argument("--delays", default="0,30,50,100,150", help="one-way ms (default: 0–150)")
    parser.add_argument("--jitter-ms", type=float, default=10.0, help="beyond 0 ms (default: 10)")
    parser.add_argument("--loss", type=float, default=0.05, help="beyond 0 ms (default: 0.05)")
    parser.add_argument("--users", default="3,6", help="room sizes (default: 3,6)")
    parser.add_argument("--channels", default="gain,passivity", help="(default: gain,passivity)")
    parser.add_argument("--predictors", default="nmp,cvmp,ilmp", help="(default: all three)")
    parser.add_argument("--resistance", type=float, default=10.0, help="N (default: 10)")
    parser.add_argument(
        "--deadbands", default="off,on", help="the perceptual deadband off, on (default: both)"
    )
    parser.add_argument(
        "--deadband-k", type=float, default=None,
        help="the deadband's Weber fraction of the handle force (default: the room's for the "
        "predictor, DeadbandParams.for_predictor: ILMP 0.25, CVMP and NMP 0.1)",
    )  # fmt: skip
    parser.add_argument(
        "--deadband-floor", type=float, default=None,
        help="its absolute floor, N (default: the room's, ILMP 1.5, CVMP and NMP 0.3)",
    )  # fmt: skip
    parser.add_argument(
        "--ilmp-bridge-ms", type=float, default=None,
        help="the longest gap between a partner's packets the ILMP's history is interpolated "
        f"across, ms (default: {MAX_BRIDGED_GAP_S * 1e3:g}; longer deadband intervals want more)",
    )  # fmt: skip
    parser.add_argument(
        "--deadband-interval-ms", type=float, default=None,
        help="its maximum interval between states, ms (default: 50; at most the 100-ms stale "
        "threshold)",
    )  # fmt: skip


def ilmp_options(args: argparse.Namespace) -> ILMPOptions | None:
    ms = args.ilmp_bridge_ms
    return None if ms is None else ILMPOptions(bridge_gap_s=ms / 1e3)


def deadband_params(args: argparse.Namespace, predictor: str) -> DeadbandParams:
    """The room's thresholds for ``predictor``, with any the command line sets instead."""
    given = {"k": args.deadband_k, "floor_n": args.deadband_floor}
    if args.deadband_interval_ms is not None:
        given["max_interval_s"] = args.deadband_interval_ms / 1e3
    return replace(
        DeadbandParams.for_predictor(predictor),
        **{name: v for name, v in given.items() if v is not None},
    )


def _floats(text: str) -> list[float]:
    return [float(x) for x in text.split(",") if x.strip()]


def _words(text: str) -> list[str]:
    return [x.strip() for x in text.split(",") if x.strip()]


def jobs(args: argparse.Namespace) -> list[Job]:
    out: list[Job] = []
    options = ilmp_options(args)
    for users in (int(u) for u in _words(args.users)):
        cohort = sample_cohort(args.seed * 10 + users, n_groups=args.groups, size=users)
        for g, group in enumerate(cohort):
            for predictor in _words(args.predictors):
                band = deadband_params(args, predictor)
                # 0 ms is every ratio's reference (gain schedule, no deadband): always run, so a
                # sweep of a few delays, one channel or the deadband alone still has it.
                cells = [(0.0, "gain", "off")]
                for delay in _floats(args.delays):
                    for channel in _words(args.channels):
                        if delay == 0.0 and channel != "gain":
                            continue  # 0 ms: the reference; both channels are the paper's gains
                        for deadband in _words(args.deadbands):
                            if (delay, channel, deadband) not in cells:
                                cells.append((delay, channel, deadband))
                for delay, channel, deadband in cells:
                    out.append(
                        Job(g, users, channel, predictor, delay,
                            args.jitter_ms if delay > 0 else 0.0,
                            args.loss if delay > 0 else 0.0, deadband == "on", band,
                            tuple(group), args.resistance, args.seconds, args.seed * 100 + g,
                            options)
                    )  # fmt: skip
    return out


def trial(job: Job) -> dict[str, Any]:
    config = TrialConfig(
        condition=Condition.HAPTIC, users=job.users, resistance_n=job.resistance_n,
        predictor=job.predictor, seconds=job.seconds, seed=job.seed, people=job.people,
        link=LinkProfile(delay_ms=job.delay_ms, jitter_ms=job.jitter_ms, loss=job.loss),
        channel=job.channel, deadband=job.deadband_params if job.deadband else None,
        ilmp_options=job.ilmp_options,
    )  # fmt: skip
    m = run_trial(config).metrics
    p = m.get("passivity") or {}
    db = m.get("deadband") or {}
    return {
        "group": job.group,
        "users": job.users,
        "channel": job.channel,
        "predictor": job.predictor,
        "delay_ms": job.delay_ms,
        "deadband": job.deadband,
        # Without the deadband a terminal sends every T_net: 100 a second.
        "packets_per_s": db.get("packets_per_s", 100.0),
        "resultant_force_n": m["resultant_force_n"],
        "copy_error_mm": m["position_error_mm"],
        "replica_spread_mm": m["replica_spread_mm"],
        "max_energy_j": m["max_energy_j"],
        "max_rendered_force_n": m["max_rendered_force_n"],
        "worst_generated_j": p.get("worst_generated_j"),
        "passivity_active": p.get("active_fraction"),
        "score": m["score"],
    }


def summarise(trials: list[dict[str, Any]]) -> list[dict[str, Any]]:
    # The reference: the group's 0-ms trial with the same predictor, without the deadband.
    ref = {
        (t["users"], t["predictor"], t["group"]): t["resultant_force_n"]
        for t in trials
        if t["delay_ms"] == 0.0 and not t.get("deadband")
    }
    rows: list[dict[str, Any]] = []

    def key(t: dict[str, Any]) -> tuple[Any, ...]:
        return (t["users"], t["channel"], t["predictor"], t["delay_ms"], bool(t.get("deadband")))

    for users, channel, predictor, delay, deadband in sorted({key(t) for t in trials}):
        sel = [t for t in trials if key(t) == (users, channel, predictor, delay, deadband)]
        ratios = [t["resultant_force_n"] / ref[(users, predictor, t["group"])] for t in sel]
        worst = [t["worst_generated_j"] for t in sel if t["worst_generated_j"] is not None]
        rows.append(
            {
                "users": users,
                "channel": channel,
                "predictor": predictor,
                "delay_ms": delay,
                "deadband": deadband,
                "packets_per_s": mean(t.get("packets_per_s", 100.0) for t in sel),
                "n": len(sel),
                "force_ratio": mean(ratios),
                "force_ratio_sd": sd(ratios),
                "copy_error_mm": mean(t["copy_error_mm"] for t in sel),
                "replica_spread_mm": mean(t["replica_spread_mm"] for t in sel),
                "max_energy_j": max(t["max_energy_j"] for t in sel),
                "saturated_trials": sum(t["max_rendered_force_n"] >= SATURATED_N for t in sel),
                "worst_generated_j": max(worst) if worst else None,
                "passivity_active": mean(
                    t["passivity_active"] for t in sel if t["passivity_active"] is not None
                )
                if worst
                else None,
                "score": mean(t["score"] for t in sel),
            }
        )
    return rows


def print_table(result: dict[str, Any]) -> None:
    print(
        f"{'n':>2} {'channel':>9} {'pred':>5} {'ms':>4} {'db':>3} {'pkt/s':>6} {'F/F0':>6} "
        f"{'±':>5} {'copy mm':>8} {'spread':>7} {'E max J':>8} {'sat':>4} {'gen J':>8} "
        f"{'act %':>6} {'score':>6}"
    )
    for r in result["rows"]:
        gen = "—" if r["worst_generated_j"] is None else f"{r['worst_generated_j']:.4f}"
        act = "—" if r["passivity_active"] is None else f"{100 * r['passivity_active']:.1f}"
        print(
            f"{r['users']:2d} {r['channel']:>9} {r['predictor']:>5} {r['delay_ms']:4g} "
            f"{'on' if r['deadband'] else 'off':>3} {r['packets_per_s']:6.1f} "
            f"{r['force_ratio']:6.3f} {r['force_ratio_sd']:5.2f} {r['copy_error_mm']:8.2f} "
            f"{r['replica_spread_mm']:7.2f} {r['max_energy_j']:8.2f} {r['saturated_trials']:4d} "
            f"{gen:>8} {act:>6} {r['score']:6.1f}"
        )


def run(args: argparse.Namespace) -> int:
    from harness.parallel import run_parallel

    try:
        all_jobs = jobs(args)
    except ValueError as exc:  # a threshold out of range: say which, without a traceback
        print(f"haptinet bench channel: {exc}", file=sys.stderr)
        return 2
    trials = run_parallel(trial, all_jobs, args.workers, "channel", quiet=args.json)
    result = {
        "what": __doc__.split("\n\n")[0] if __doc__ else "",
        "config": {
            "seed": args.seed,
            "groups": args.groups,
            "seconds": args.seconds,
            "delays_ms": _floats(args.delays),
            "jitter_ms": args.jitter_ms,
            "loss": args.loss,
            "users": [int(u) for u in _words(args.users)],
            "channels": _words(args.channels),
            "predictors": _words(args.predictors),
            "resistance_n": args.resistance,
            "deadbands": _words(args.deadbands),
            "ilmp_bridge_s": (ilmp_options(args) or ILMPOptions()).bridge_gap_s,
            "deadband_params": {
                p: asdict(deadband_params(args, p)) for p in _words(args.predictors)
            },
        },
        "machine": machine_info(),
        "rows": summarise(trials),
        "trials": trials,
    }
    publish("channel", result, args.out, args.json, None, lambda: print_table(result))
    return 0
