"""``haptinet dataset``: record ILMP training data from the simulated population.

The paper trains on single-user loaded tracking trials; those are the default. Optionally also
cooperative (haptic co-op, 3-user) trials recorded with CVMP compensation over a spread of
delays, where a partner's motion is shaped by the coupling — the distribution the predictor meets
in a room. Seeds come from the dataset's own seed and never reuse the benchmarks' cohorts or
targets (``RESERVED_POPULATION_SEEDS``); the manifest lists every one.
"""

from __future__ import annotations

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
RESERVED_POPULATION_SEEDS = frozenset({2026, 4242})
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
