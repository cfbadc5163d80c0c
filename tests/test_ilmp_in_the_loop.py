"""The shipped ILMP inside coupled rooms: it never destabilises them; no benchmark data leaks in."""

from __future__ import annotations

import json

import numpy as np
import pytest

from devices.headless import TrialConfig, run_trial
from devices.interface import DeviceLimits
from devices.people.population import sample_cohort
from game.latency import LinkProfile
from haptinet.recording import (
    RESERVED_POPULATION_SEEDS,
    RESERVED_TRAJECTORY_SEEDS,
    Recipe,
    plan,
)
from predictors.registry import DEFAULT_MODEL, load_bundle

#: Population seeds the ILMP was never trained on, beyond the benchmark's cohort.
EXTRA_SEEDS = list(range(9001, 9021))


@pytest.mark.parametrize("population_seed", EXTRA_SEEDS)
def test_ilmp_never_diverges(population_seed):
    for delay_ms in (50.0, 100.0):
        config = TrialConfig(
            users=3,
            predictor="ilmp",
            link=LinkProfile(delay_ms=delay_ms, jitter_ms=2.0),
            seconds=6.0,
            seed=population_seed,
            population_seed=population_seed,
        )
        result = run_trial(config, keep_log=True)
        m = result.metrics
        assert result.log is not None
        assert np.all(np.isfinite(result.log.replica_x))
        assert m["max_rendered_force_n"] < 0.75 * DeviceLimits().max_force_n
        assert m["max_energy_j"] < 0.5 * 3 * 2.5 * 1.2**2  # as in the NMP/CVMP bound
        assert m["replica_spread_mm"] < 15.0
        assert m["predictor_stats"]["predictions"] > 0


def test_the_shipped_model_is_there_and_says_how_it_was_made():
    bundle = load_bundle(DEFAULT_MODEL)
    assert DEFAULT_MODEL.stat().st_size < 2_000_000
    training = bundle.training
    assert "haptinet train" in training["command"]
    assert all("haptinet dataset" in d["recipe"]["command"] for d in training["datasets"])
    for name in ("proxy", "box"):
        assert bundle.channel(name).features.horizon >= 10
    json.dumps(training)  # plain JSON provenance


def test_training_data_never_holds_the_benchmarks_people_or_targets():
    jobs = plan(Recipe(seed=1, trials=200, coop_trials=60))
    pops = {j.config.population_seed for j in jobs}
    trajs = {j.config.trajectory_seed for j in jobs}
    assert not pops & RESERVED_POPULATION_SEEDS
    assert not trajs & RESERVED_TRAJECTORY_SEEDS
    bench_people = {p for s in RESERVED_POPULATION_SEEDS for g in sample_cohort(s) for p in g}
    data_people = {p for j in jobs for p in j.config.people or ()}
    assert not bench_people & data_people
    # And the benchmark's own trials draw from exactly those reserved seeds.
    assert 2026 in RESERVED_POPULATION_SEEDS and 2026 * 100 + 9 in RESERVED_TRAJECTORY_SEEDS
