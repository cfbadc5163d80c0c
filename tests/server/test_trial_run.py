"""The trial run's parts on their own: the session plan's phases, and the room metrics of a
solo phase aggregated over its games."""

from __future__ import annotations

from typing import Any, cast

from game import protocol as p
from game.conditions import Condition
from server.config import Phase
from server.referee import Referee
from server.trial_run import SessionPlan, Trial, aggregate_metrics


def test_the_plan_moves_on_after_each_phase_s_complete_trials() -> None:
    plan = SessionPlan(
        (
            Phase("baseline", Condition.SOLO, 1),
            Phase("training", Condition.HAPTIC, 2),
            Phase("post-test", Condition.SOLO, 0),
        )
    )
    walked = []
    for _ in range(6):
        phase = plan.current
        assert phase is not None
        walked.append((phase.name, plan.trial_completed(phase)))
    assert walked == [
        ("baseline", True),
        ("training", False),
        ("training", True),
        ("post-test", False),  # 0 trials: the last phase runs until the therapist stops
        ("post-test", False),
        ("post-test", False),
    ]
    assert (plan.index, plan.complete) == (2, 3)


def test_a_finite_plan_ends() -> None:
    plan = SessionPlan((Phase("training", Condition.HAPTIC, 1),))
    phase = plan.current
    assert phase is not None and plan.trial_completed(phase)
    assert plan.current is None


class _Ref:
    def __init__(self, room: dict[str, Any], user: dict[str, Any]) -> None:
        self._m = (room, [user])

    def metrics(self) -> tuple[dict[str, Any], list[dict[str, Any]]]:
        return self._m


def _trial(referees: list[_Ref], games: list[list[int]]) -> Trial:
    start = cast(list[p.Start], [])
    phase = Phase("baseline", Condition.SOLO, 1)
    refs = cast(list[Referee], referees)
    return Trial(1, phase, start, 0.0, refs, games, [0.0] * len(games))


def test_solo_games_sum_catches_and_average_the_rest() -> None:
    a = _Ref(
        {
            "score": 10.0,
            "caught": 2,
            "dropped": 1,
            "tracking_mae_cm": 1.0,
            "resultant_force_n": 4.0,
        },
        {"applied_force_n": 3.0},
    )
    b = _Ref(
        {
            "score": 20.0,
            "caught": 3,
            "dropped": 0,
            "tracking_mae_cm": None,
            "resultant_force_n": 6.0,
        },
        {"applied_force_n": 5.0},
    )
    room, users = aggregate_metrics(_trial([a, b], [[0], [1]]))
    # Catches add up; a mean needs every game's value (one game without one: no room figure).
    assert room == {
        "score": 15.0,
        "caught": 5,
        "dropped": 1,
        "tracking_mae_cm": None,
        "resultant_force_n": 5.0,
    }
    # Each user has their own game's score and tracking error.
    assert users == [
        {"applied_force_n": 3.0, "score": 10.0, "tracking_mae_cm": 1.0},
        {"applied_force_n": 5.0, "score": 20.0, "tracking_mae_cm": None},
    ]


def test_a_shared_game_s_metrics_are_the_room_s() -> None:
    shared = _Ref({"score": 7.0, "caught": 1, "dropped": 2}, {"applied_force_n": 1.0})
    shared._m = (shared._m[0], [{"applied_force_n": 1.0}, {"applied_force_n": 2.0}])
    room, users = aggregate_metrics(_trial([shared], [[0, 1]]))
    assert room == {"score": 7.0, "caught": 1, "dropped": 2}
    assert users == [{"applied_force_n": 1.0, "score": 7.0}, {"applied_force_n": 2.0, "score": 7.0}]
