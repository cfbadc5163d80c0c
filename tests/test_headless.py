"""The headless runner: deterministic by seed, bounded at every delay, honest metrics."""

from __future__ import annotations

import io
import json
from contextlib import redirect_stdout

import numpy as np
import pytest

from devices.headless import TrialConfig, run_trial
from devices.interface import DeviceLimits
from game.conditions import Condition
from game.latency import LinkProfile
from haptinet.cli import main
from tests.perturbed_room import perturbed_room


def sim_json(*args: str) -> str:
    buf = io.StringIO()
    with redirect_stdout(buf):
        assert main(["sim", "--json", "--seconds", "3", *args]) == 0
    return buf.getvalue()


def test_same_seed_gives_byte_identical_json_and_another_seed_does_not():
    args = ("--condition", "haptic", "--users", "3", "--predictor", "cvmp", "--delay-ms", "30")
    a = sim_json(*args, "--seed", "7")
    b = sim_json(*args, "--seed", "7")
    c = sim_json(*args, "--seed", "8")
    assert a == b
    assert a != c
    m = json.loads(a)
    for key in (
        "score",
        "tracking_mae_cm",
        "applied_force_n",
        "resultant_force_n",
        "normalised_effort",
        "position_error_mm",
        "reversal_overshoot_mm",
        "force_error_vs_target_pct",
    ):
        assert key in m, key
    assert len(m["applied_force_n"]) == 3


def cases(delays: list[float]) -> list[tuple[int, str, float]]:
    """Every (users, predictor, delay); one user has no link, so one case covers it."""
    multi = [(u, p, d) for u in (2, 3) for p in ("nmp", "cvmp") for d in delays]
    return [(1, "nmp", 0.0), *multi]


@pytest.mark.parametrize(("users", "predictor", "delay_ms"), cases([0.0, 50.0, 100.0]))
def test_the_coupled_room_stays_bounded_with_people_in_the_loop(users, predictor, delay_ms):
    config = TrialConfig(
        condition=Condition.SOLO if users == 1 else Condition.HAPTIC,
        users=users,
        predictor=predictor,
        link=LinkProfile(delay_ms=delay_ms),
        seconds=10.0,
        seed=3,
    )
    result = run_trial(config, keep_log=True)
    m = result.metrics
    log = result.log
    assert log is not None
    assert np.all(np.isfinite(log.replica_x))
    # An unstable room saturates the motors (60 N) and stores tens of joules in its masses
    # (seen before the delay-scheduled gains: 10–54 J, 60 N at 100 ms). A stable one stays
    # where people's own movements put it (0.3–1 J at 0 ms): forces under the device limit
    # with a margin, and no more kinetic energy than 1.2 m/s everywhere would hold. Growth
    # itself is tested without people, below, where nothing feeds the room energy.
    limit = DeviceLimits().max_force_n
    assert m["max_rendered_force_n"] < 0.75 * limit
    masses = users * (1.0 + 0.5 + 1.0)  # box replica + carriage + hand, per terminal
    assert log.energy_j.max() < 0.5 * masses * 1.2**2
    if users > 1:
        # The replicas of the one shared box agree to within a centimetre or so.
        assert m["replica_spread_mm"] < 15.0


@pytest.mark.parametrize(
    ("users", "predictor", "delay_ms"), cases([0.0, 10.0, 30.0, 50.0, 75.0, 100.0])
)
def test_a_perturbed_room_settles_instead_of_oscillating(users, predictor, delay_ms):
    """Start hands and replicas apart, let go: the delayed couplings must dissipate the energy."""
    early, late, _ = perturbed_room(users, predictor, LinkProfile(delay_ms=delay_ms))
    assert early > 0.01  # the perturbation did move things
    assert late < 0.05 * early


def test_movement_metrics_are_the_servers_on_the_same_hands():
    # The referee resamples each slot's 100-Hz packets (irregular game times) onto the 100-Hz
    # grid; the headless runner decimates its 1-kHz log. The same hands through the server's
    # path (packets every 10 ms, 3 ms off the grid) give the same movement metrics.
    from game.trial_metrics import MOVEMENT_KEYS, resampled_track, user_movement
    from game.trial_plan import trial_trajectory

    config = TrialConfig(Condition.HAPTIC, users=3, seconds=8.0, seed=2, trajectory_seed=5)
    result = run_trial(config, keep_log=True)
    log = result.log
    assert log is not None
    movement = result.metrics["movement"]
    assert len(movement) == 3 and set(movement[0]) == set(MOVEMENT_KEYS)
    target = trial_trajectory("multisine", 5, 8.0)
    for j in range(3):
        packets = slice(3, None, 10)  # what a terminal sends: one state per 10 ms
        track = resampled_track(
            log.t_s[packets], log.hand_x[packets, j], target.sequence, end_s=8.0
        )
        server = user_movement(track).to_json()
        assert movement[j]["n_movements"] == server["n_movements"], j
        for key in ("sparc", "path_length_ratio", "movement_time_s"):
            assert movement[j][key] == pytest.approx(server[key], rel=0.05), (j, key)
        # A hand that tracks a moving target moves, and not without excess.
        assert movement[j]["movement_time_s"] > 3.0 and movement[j]["path_length_ratio"] > 1.0
