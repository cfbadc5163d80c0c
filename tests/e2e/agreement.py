"""A networked trial against the same room in the headless runner (``--device sim``'s terminal
and robots): the figures compared, the band they are compared with, and its floors."""

from __future__ import annotations

import statistics
from collections.abc import Sequence
from typing import Any

from devices.headless import TrialConfig, run_trial
from devices.people.params import PersonParams
from devices.simulated_robot import RobotParams
from game.conditions import Condition
from game.deadband import DeadbandParams
from game.latency import parse_profile

#: Per metric, the least half-width of the band, for when the headless runner's seed-to-seed
#: spread happens to be tiny.
FLOORS: dict[str, float] = {
    "tracking_mae_cm": 0.3,
    "resultant_force_n": 0.8,
    "total_applied_force_n": 1.5,
    "score": 20.0,
}


def agreement_room(
    seconds: float, users: int = 3, predictor: str = "ilmp", **settings: Any
) -> dict[str, Any]:
    """The room (``POST /api/rooms``) that :func:`headless_band` runs headless: ``users`` users,
    haptic, R = 10 N, the ILMP, 30 ms, one autostarted trial of target seed 1; ``settings``
    (e.g. ``channel``, ``deadband``) on top."""
    return {
        **settings,
        "users": users,
        "condition": "haptic",
        "resistance_n": 10,
        "predictor": predictor,
        "latency": "30ms",
        "seconds": seconds,
        "countdown_s": 1.0,
        "trials": 1,
        "autostart": True,
        "seed": 1,
    }


def headless_band(
    people: Sequence[PersonParams],
    delay_ms: float,
    seconds: float,
    n_seeds: int = 4,
    robot: RobotParams | None = None,
    predictor: str = "ilmp",
    channel: str = "gain",
    deadband: DeadbandParams | None = None,
) -> dict[str, tuple[float, float]]:
    """The haptic room (R = 10 N, trajectory seed 1, the ILMP unless ``predictor``) with
    ``people`` in the headless runner at a constant one-way partner delay of ``delay_ms``, on
    ``robot``'s robots (the simulated robot's defaults unless given): mean and SD per metric
    over noise seeds 1..n_seeds. With a ``deadband``, also the states each terminal sent per
    second (``states_per_s``)."""
    results = [
        run_trial(
            TrialConfig(
                Condition.HAPTIC,
                users=len(people),
                resistance_n=10.0,
                predictor=predictor,
                link=parse_profile(f"{delay_ms:.1f}ms"),
                seconds=seconds,
                seed=s,
                trajectory_seed=1,
                people=tuple(people),
                robot=robot or RobotParams(),
                channel=channel,
                deadband=deadband,
            )
        )
        for s in range(1, n_seeds + 1)
    ]
    figures = [
        {
            "tracking_mae_cm": r.metrics["tracking_mae_cm"],
            "resultant_force_n": r.metrics["resultant_force_n"],
            "total_applied_force_n": sum(r.metrics["applied_force_n"]),
            "score": r.metrics["score"],
            **({"states_per_s": r.metrics["deadband"]["packets_per_s"]} if deadband else {}),
        }
        for r in results
    ]
    return {
        k: (statistics.fmean(f[k] for f in figures), statistics.stdev(f[k] for f in figures))
        for k in figures[0]
    }


def recorded_figures(recorded: dict[str, Any]) -> dict[str, float]:
    """The same figures of a recorded trial (``Store.trial_metrics``)."""
    room = recorded["room"]
    return {
        "tracking_mae_cm": room["tracking_mae_cm"],
        "resultant_force_n": room["resultant_force_n"],
        "total_applied_force_n": sum(u["applied_force_n"] for u in recorded["users"]),
        "score": room["score"],
    }


def band_limit(key: str, sd: float) -> float:
    """How far from the band's mean a figure may be: 4 SD, or the metric's floor."""
    return max(4 * sd, FLOORS[key])
