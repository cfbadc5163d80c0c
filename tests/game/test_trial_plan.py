"""The trial plan: its target, its seed layouts (as recorded) and its links."""

from __future__ import annotations

import numpy as np
import pytest

from game.conditions import Condition
from game.latency import LinkProfile
from game.protocol import Start
from game.seeds import (
    SeedLayout,
    device_human_seed,
    device_robot_seed,
    room_link_seed,
    room_trajectory_seed,
)
from game.trajectory import make_trajectory
from game.trial_plan import TRAJECTORY_MARGIN_S, TrialPlan, trial_trajectory


def plan(**kw: object) -> TrialPlan:
    args: dict[str, object] = dict(
        condition=Condition.HAPTIC,
        users=3,
        resistance_n=10.0,
        predictor="cvmp",
        seconds=20.0,
        trajectory="multisine",
        seeds=SeedLayout.root(1, 3),
    )
    args.update(kw)
    return TrialPlan(**args)  # type: ignore[arg-type]


@pytest.mark.parametrize("kind", ["multisine", "strokes"])
def test_the_target_is_built_five_seconds_longer_than_the_trial(kind: str) -> None:
    p = plan(trajectory=kind, seeds=SeedLayout.terminal_view(11), seconds=12.0)
    t = np.arange(0.0, 17.0, 0.01)
    built = p.target()
    by_hand = make_trajectory(kind, 11, 17.0)
    assert [built.position(x) for x in t] == [by_hand.position(x) for x in t]
    assert TRAJECTORY_MARGIN_S == 5.0
    assert trial_trajectory(kind, 11, 12.0).position(3.3) == by_hand.position(3.3)


def test_the_margin_keeps_a_multisine_target_within_its_amplitude_past_the_trial() -> None:
    # A multi-sine is scaled to its peak over the built length: where that peak lies in the
    # margin, a target built on the trial alone would leave its amplitude after the end.
    t = np.arange(0.0, 17.0, 0.002)
    changed = 0
    for seed in range(20):
        built = trial_trajectory("multisine", seed, 12.0)
        assert max(abs(built.position(x)) for x in t) <= 0.20 + 1e-9
        short = make_trajectory("multisine", seed, 12.0)
        changed += short.position(3.0) != built.position(3.0)
    assert changed > 0


def test_the_root_layout_is_the_recorded_seed_sequence_convention() -> None:
    # Restated from the layout's definition: SeedSequence(S).spawn(4 + 4n), first state words.
    seed, n = 42, 3
    c = [int(ch.generate_state(1)[0]) for ch in np.random.SeedSequence(seed).spawn(4 + 4 * n)]
    layout = SeedLayout.root(seed, n)
    assert layout.population == c[0] % 2**31
    assert layout.trajectory == c[1] % 2**31
    assert layout.robot == (c[2], c[6], c[10])
    assert layout.human == (c[3], c[7], c[11])
    assert layout.catch_field == c[5]
    assert layout.link(2, 0) == c[12] ^ 0
    assert layout.link(0, 2) == c[4] ^ (2 * 7919)
    assert {(i, j) for i, j, _ in layout.links} == {(i, j) for i in range(3) for j in range(3)} - {
        (0, 0),
        (1, 1),
        (2, 2),
    }


def test_pinned_seeds_stay_pinned_and_the_rest_follow_the_root() -> None:
    free = SeedLayout.root(5, 2)
    pinned = SeedLayout.root(5, 2, population_seed=77, trajectory_seed=88)
    assert (pinned.population, pinned.trajectory) == (77, 88)
    assert (pinned.robot, pinned.human, pinned.links) == (free.robot, free.human, free.links)
    assert SeedLayout.root(6, 2).robot != free.robot


def test_the_room_layout_is_the_servers_and_the_agents_convention() -> None:
    layout = SeedLayout.room_trial(room_seed=100, trial=3, users=2, link_seed=7)
    assert layout.trajectory == 102 == room_trajectory_seed(100, 3)
    assert layout.catch_field == 102
    assert layout.link(1, 0) == 7010 == room_link_seed(7, 1, 0)
    assert layout.robot == () and layout.population is None
    words = np.random.SeedSequence([9, 2]).generate_state(1)[0]
    assert device_robot_seed(9, 2) == int(words)
    assert device_human_seed(9, 2, 4) == int(np.random.SeedSequence([9, 2, 5]).generate_state(1)[0])
    assert device_human_seed(9, 2, 4) != device_human_seed(9, 2, 5)
    with pytest.raises(KeyError, match="no link 0→0"):
        layout.link(0, 0)


def test_pair_links_override_both_directions_of_their_pair_only() -> None:
    slow = LinkProfile(delay_ms=40.0)
    p = plan(link=LinkProfile(delay_ms=10.0), pair_links=((0, 2, slow),))
    profiles = p.link_profiles()
    assert profiles[(0, 2)] == profiles[(2, 0)] == slow
    assert profiles[(0, 1)].delay_ms == profiles[(2, 1)].delay_ms == 10.0
    assert len(profiles) == 6


def test_a_start_becomes_the_terminals_view_of_the_plan() -> None:
    s = Start(4, 1000.0, 8.0, "visual", 2, 1, 20.0, "nmp", "strokes", 31, 0.01)
    p = TrialPlan.from_start(s)
    assert (p.condition, p.users, p.resistance_n, p.predictor) == (Condition.VISUAL, 2, 20.0, "nmp")
    assert p.trajectory_seed == 31 and p.seeds.catch_field == 31
    assert p.world_params().resistance_n == 20.0
    assert p.target().position(2.0) == make_trajectory("strokes", 31, 13.0).position(2.0)


@pytest.mark.parametrize(
    ("kw", "message"),
    [
        ({"users": 0, "seeds": SeedLayout.terminal_view(1)}, "users must be ≥ 1"),
        ({"condition": Condition.SOLO}, "exactly one user"),
        ({"resistance_n": -1.0}, "finite force"),
        ({"resistance_n": float("nan")}, "finite force"),
    ],
)
def test_an_impossible_plan_is_refused(kw: dict[str, object], message: str) -> None:
    with pytest.raises(ValueError, match=message):
        plan(**kw)
    with pytest.raises(ValueError, match="users must be ≥ 1"):
        SeedLayout.root(1, 0)
