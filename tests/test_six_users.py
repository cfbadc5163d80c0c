"""Rooms of six (issue 15, larger rooms): eq. 2–3 with the 1/(n − 1) normalisation render the
task's resistance to six people as to three, and an ILMP room of six stays stable at 50 ms."""

from __future__ import annotations

import pytest

from devices.headless import TrialConfig, run_trial
from devices.people.population import sample_cohort
from game.conditions import Condition
from game.latency import LinkProfile

#: A cohort seed of its own (not a benchmark's or the training data's).
COHORT = 7606
R_N = 10.0


def _run(group: int, people: tuple[object, ...], predictor: str, delay_ms: float) -> dict:
    config = TrialConfig(
        condition=Condition.HAPTIC, users=len(people), resistance_n=R_N, predictor=predictor,
        seconds=20.0, seed=group, trajectory_seed=group, trajectory="strokes",
        people=people,  # type: ignore[arg-type]
        link=LinkProfile(delay_ms=delay_ms),
    )  # fmt: skip
    return run_trial(config).metrics


@pytest.mark.parametrize("group", range(3))
def test_six_people_feel_the_task_resistance_within_two_percent(group: int) -> None:
    people = tuple(sample_cohort(COHORT, n_groups=3, size=6)[group])
    m = _run(group, people, "cvmp", 0.0)
    assert len(m["applied_force_n"]) == 6
    # The paper's 10-N tolerance (2 %), over the steady strokes and over the whole trial.
    assert m["steady_resultant_force_n"] == pytest.approx(R_N, rel=0.02)
    assert m["resultant_force_n"] == pytest.approx(R_N, rel=0.02)
    # Each of the six pushes: the load is shared, not carried by one.
    assert min(m["applied_force_n"]) > 0.25


@pytest.mark.parametrize("group", range(3))
def test_a_room_of_six_with_the_ilmp_is_stable_at_50_ms(group: int) -> None:
    people = tuple(sample_cohort(COHORT, n_groups=3, size=6)[group])
    m = _run(group, people, "ilmp", 50.0)
    # No limit cycle: the resultant stays near the task's resistance, the copies near the truth.
    assert m["resultant_force_n"] < 1.25 * R_N
    assert m["position_error_mm"] < 2.0
