"""``haptinet dataset``: record ILMP training data from the simulated population.

The paper trains on single-user loaded tracking trials; those are the default. Optionally also
cooperative (haptic co-op, 3-user) trials recorded with CVMP compensation over a spread of
delays, where a partner's motion is shaped by the coupling — the distribution the predictor meets
in a room. Seeds come from the dataset's own seed and never reuse the benchmarks' cohorts or
targets (``RESERVED_POPULATION_SEEDS``); the manifest lists every one.

``haptinet dataset --from-records`` writes the same format from a clinic's recorded networked
trials instead (:func:`dataset_from_records`): the server's 100 Hz log of every terminal's
state packets, resampled onto one 100 Hz grid.
"""

from __future__ import annotations

import argparse
import math
from collections.abc import Sequence
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np

from devices.headless import TrialConfig, run_trial
from devices.people.population import sample_group
from game.conditions import Condition
from game.latency import LinkProfile
from game.params import RESISTANCE_LEVELS_N, T_NET_S
from harness.parallel import run_parallel
from predictors.dataset import TARGET_LOOKAHEAD, TrialRecord, write_manifest, write_trial
from predictors.features import SERIES

#: Cohort seeds the benchmarks draw their triads from (and their targets from seed·100 + g):
#: training data must never contain them.
RESERVED_POPULATION_SEEDS = frozenset({2026, 4242, 7171})  # 7171: bench ablation
RESERVED_TRAJECTORY_SEEDS = frozenset(
    s * 100 + g for s in RESERVED_POPULATION_SEEDS for g in range(100)
)


@dataclass(frozen=True)
class Recipe:
    """What ``haptinet dataset`` records; written into the manifest as it is."""

    seed: int
    trials: int
    coop_trials: int = 0
    coop_delays_ms: tuple[float, ...] = (0.0, 10.0, 30.0, 50.0)
    seconds: float = 20.0
    population: str = "healthy"
    coop_predictor: str = "cvmp"
    model_path: str | None = None

    def command(self, out: Path) -> str:
        delays = ",".join(f"{d:g}" for d in self.coop_delays_ms)
        return (
            f"haptinet dataset --out {out} --trials {self.trials} --seed {self.seed} "
            f"--coop-trials {self.coop_trials} --coop-delays-ms {delays} "
            f"--seconds {self.seconds:g} --population {self.population} "
            f"--coop-predictor {self.coop_predictor}"
            + (f" --model {self.model_path}" if self.model_path else "")
        )


@dataclass(frozen=True)
class RecordJob:
    index: int
    config: TrialConfig


def plan(recipe: Recipe) -> list[RecordJob]:
    seed, trials, coop_trials = recipe.seed, recipe.trials, recipe.coop_trials
    coop_delays_ms, seconds, population = recipe.coop_delays_ms, recipe.seconds, recipe.population
    coop_predictor, model_path = recipe.coop_predictor, recipe.model_path
    rng = np.random.default_rng([seed, 0xDA7A])
    jobs: list[RecordJob] = []

    def fresh(reserved: frozenset[int]) -> int:
        while True:
            s = int(rng.integers(1, 2**31 - 1))
            if s not in reserved:
                return s

    for k in range(trials + coop_trials):
        coop = k >= trials
        users = 3 if coop else 1
        pop_seed = fresh(RESERVED_POPULATION_SEEDS)
        traj_seed = fresh(RESERVED_TRAJECTORY_SEEDS)
        resistance = float(RESISTANCE_LEVELS_N[int(rng.integers(len(RESISTANCE_LEVELS_N)))])
        delay = float(coop_delays_ms[int(rng.integers(len(coop_delays_ms)))]) if coop else 0.0
        config = TrialConfig(
            condition=Condition.HAPTIC if coop else Condition.SOLO,
            users=users,
            resistance_n=resistance,
            predictor=coop_predictor if coop else "cvmp",
            model_path=model_path if coop else None,
            link=LinkProfile(delay_ms=delay),
            seconds=seconds,
            seed=fresh(frozenset()),
            population_seed=pop_seed,
            trajectory_seed=traj_seed,
            population=population,
            people=tuple(sample_group(pop_seed, size=users, kind=population)),
        )
        jobs.append(RecordJob(k, config))
    return jobs


def record(job: RecordJob) -> TrialRecord:
    config = job.config
    result = run_trial(config, keep_log=True)
    assert result.log is not None
    packets = result.log.packets
    n = min(len(p) for p in packets)
    # The dataset's columns are named as the packet's fields: one name, one meaning.
    series = {
        name: np.array(
            [[getattr(packets[u][k], name) for u in range(config.users)] for k in range(n)]
        )
        for name in SERIES
    }
    t = np.array([packets[0][k].t_sent_s for k in range(n)])
    target_x = config.plan.target().sequence(0.0, T_NET_S, n + TARGET_LOOKAHEAD)
    meta: dict[str, Any] = config.describe()
    meta["people"] = [asdict(p) for p in config.people or ()]
    return TrialRecord(t_s=t, target_x_m=np.asarray(target_x), series=series, meta=meta)


def record_dataset(out: Path, recipe: Recipe, workers: int = 1, quiet: bool = False) -> Path:
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    jobs = plan(recipe)
    records = run_parallel(record, jobs, workers, "dataset", quiet=quiet)
    entries = [write_trial(out, job.index, rec) for job, rec in zip(jobs, records, strict=True)]
    manifest_recipe = {"command": recipe.command(out), **asdict(recipe), "trajectory": "multisine"}
    manifest_recipe["coop_delays_ms"] = list(recipe.coop_delays_ms)
    return write_manifest(out, entries, manifest_recipe)


# -- from recorded networked trials ---------------------------------------------------------------
#: The packet fields a recorded row holds for each dataset series (``server.records.LogRow``).
ROW_FIELDS = {
    "proxy_x_m": "x_m",
    "proxy_v_m_s": "v_m_s",
    "box_x_m": "box_x_m",
    "box_v_m_s": "box_v_m_s",
    "handle_force_n": "force_n",
}


def record_from_rows(
    rows: Sequence[Any],
    users: int,
    trajectory: str,
    trajectory_seed: int,
    seconds: float,
    meta: dict[str, Any],
) -> TrialRecord:
    """One recorded trial's server log as a dataset trial, on the dataset's 100-Hz grid.

    Each terminal stamps its packets with its own ticks' game time, so the users' packets are
    not on one grid (and a lost packet leaves a gap): every series is resampled, linearly in
    game time, onto t_k = t_start + k·T_net, from the first grid time every user has reached
    to the last packet every user sent. The target is the trial's own (``trial_trajectory``)
    on the same grid, ``TARGET_LOOKAHEAD`` samples past the end, as :func:`record` writes it.
    ``meta`` gets ``t_start_s`` and the largest gap between one user's packets (``max_gap_s``).
    """
    from game.trial_plan import trial_trajectory
    from haptinet.replay import packets_of

    per_user = [packets_of(rows, u) for u in range(users)]
    if any(len(p) < 2 for p in per_user):
        raise ValueError("every user needs at least two recorded packets")
    times = [np.array([r.game_t_s for r in p], dtype=float) for p in per_user]
    first = max(float(t[0]) for t in times)
    last = min(float(t[-1]) for t in times)
    start = max(0.0, math.ceil(first / T_NET_S - 1e-9) * T_NET_S)
    if last < start:
        raise ValueError("the users' recorded packets do not overlap in time")
    n = math.floor((last - start) / T_NET_S + 1e-9) + 1
    grid = start + T_NET_S * np.arange(n, dtype=float)
    series = {
        name: np.column_stack(
            [
                np.interp(grid, t, np.array([getattr(r, field) for r in p], dtype=float))
                for t, p in zip(times, per_user, strict=True)
            ]
        )
        for name, field in ROW_FIELDS.items()
    }
    assert tuple(series) == SERIES
    target = trial_trajectory(trajectory, trajectory_seed, seconds)
    target_x = target.sequence(start, T_NET_S, n + TARGET_LOOKAHEAD)
    out_meta = dict(meta)
    out_meta["t_start_s"] = start
    out_meta["max_gap_s"] = max(float(np.max(np.diff(t))) for t in times)
    return TrialRecord(t_s=grid, target_x_m=np.asarray(target_x), series=series, meta=out_meta)


def dataset_from_records(records: Path, out: Path, trial_ids: Sequence[int] | None = None) -> Path:
    """``haptinet dataset --from-records``: recorded trials (default: every complete one) as
    a dataset ``haptinet train`` reads. Patient codes are left out of the manifest."""
    from server.records import Store

    store = Store(records)
    try:
        if trial_ids is None:
            chosen = [t for t in store.list_trials() if t.status == "complete"]
        else:
            chosen = []
            for tid in trial_ids:
                found = store.trial(tid)
                if found is None:
                    raise ValueError(f"no trial {tid} in {records}")
                chosen.append(found)
        entries = []
        out = Path(out)
        out.mkdir(parents=True, exist_ok=True)
        for index, trial in enumerate(chosen):
            meta: dict[str, Any] = {
                "source": "records",
                "trial_id": trial.id,
                "room_id": trial.room_id,
                "status": trial.status,
                "condition": trial.condition,
                "users": trial.users,
                "resistance_n": trial.resistance_n,
                "predictor": trial.predictor,
                "link": trial.latency_profile,
                "seconds": trial.seconds,
                "trajectory": trial.trajectory,
                "trajectory_seed": trial.trajectory_seed,
                "phase": trial.phase,
            }
            rec = record_from_rows(
                store.trial_log(trial.id),
                trial.users,
                trial.trajectory,
                trial.trajectory_seed,
                trial.seconds,
                meta,
            )
            entries.append(write_trial(out, index, rec))
    finally:
        store.close()
    if not entries:
        raise ValueError(f"no trials to write from {records}")
    ids = ",".join(str(e["trial_id"]) for e in entries)
    recipe = {
        "command": f"haptinet dataset --from-records {records} --trials {ids} --out {out}",
        "from_records": str(records),
        "trials": [e["trial_id"] for e in entries],
    }
    return write_manifest(out, entries, recipe)


def records_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="haptinet dataset",
        description="Turn recorded networked trials (the server's 100 Hz logs) into an ILMP "
        "dataset in the format 'haptinet train' reads (predictors/dataset.py).",
    )
    p.add_argument("--from-records", type=Path, required=True, metavar="PATH",
                   help="the server's SQLite records file (DIR/haptinet.sqlite)")  # fmt: skip
    p.add_argument("--trials", default=None, metavar="IDS",
                   help="comma list of trial ids (default: every complete trial)")  # fmt: skip
    p.add_argument("--out", type=Path, required=True, help="dataset directory")
    return p


def records_dataset_main(argv: Sequence[str]) -> int:
    args = records_parser().parse_args(list(argv))
    if not Path(args.from_records).is_file():
        raise SystemExit(f"haptinet: no records file {args.from_records}")
    try:
        ids = (
            [int(v) for v in args.trials.split(",") if v.strip()]
            if args.trials is not None
            else None
        )
        path = dataset_from_records(args.from_records, args.out, ids)
    except ValueError as exc:
        raise SystemExit(f"haptinet: {exc}") from None
    print(f"wrote {path}")
    return 0
