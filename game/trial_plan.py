"""What one trial is, before anything runs: :class:`TrialPlan`, and the trial's target.

A plan is pure data (condition, users, resistance, predictor, target, seeds, links). The headless
runner builds its terminals, people and links from one; a networked terminal reads its share of
one from the server's ``start`` (:meth:`TrialPlan.from_start`). Both build the target with
:func:`trial_trajectory`, so the headless and the networked trial follow the same x(t) for the
same (kind, seed, length).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Final

from game.conditions import Condition
from game.latency import LinkProfile
from game.params import WorldParams
from game.protocol import Start
from game.seeds import SeedLayout
from game.trajectory import Trajectory, make_trajectory

#: The target is built this much longer than the trial: the ILMP reads the target ahead of the
#: packet it predicts from, and a multi-sine is scaled to its peak over the whole built length,
#: so it keeps its amplitude past the trial's end too. The margin is in the recorded numbers
#: (a target whose peak lies in it would change with it).
TRAJECTORY_MARGIN_S: Final = 5.0


def trial_trajectory(kind: str, seed: int, seconds: float) -> Trajectory:
    """The target of a ``seconds``-long trial: what every terminal and the referee follow."""
    return make_trajectory(kind, seed, seconds + TRAJECTORY_MARGIN_S)


@dataclass(frozen=True)
class TrialPlan:
    condition: Condition
    users: int
    resistance_n: float
    predictor: str
    seconds: float
    trajectory: str
    seeds: SeedLayout
    #: Every directed link's profile, unless ``pair_links`` names the pair.
    link: LinkProfile = field(default_factory=LinkProfile)
    #: Per-pair links (i, j, profile), both directions, overriding ``link`` — e.g. the paper's
    #: three intercity links A–B, A–C, B–C in one triad.
    pair_links: tuple[tuple[int, int, LinkProfile], ...] = ()
    world: WorldParams = field(default_factory=WorldParams)

    def __post_init__(self) -> None:
        if self.users < 1:
            raise ValueError("users must be ≥ 1")
        if self.condition is Condition.SOLO and self.users != 1:
            raise ValueError("the solo condition has exactly one user")
        if self.resistance_n < 0 or not math.isfinite(self.resistance_n):
            raise ValueError("resistance must be a finite force ≥ 0 N")

    @classmethod
    def from_start(cls, start: Start) -> TrialPlan:
        """One networked terminal's view of the server's trial (its links are the real network)."""
        return cls(
            condition=Condition.parse(start.condition),
            users=start.users,
            resistance_n=start.resistance_n,
            predictor=start.predictor,
            seconds=start.seconds,
            trajectory=start.trajectory,
            seeds=SeedLayout.terminal_view(start.trajectory_seed),
        )

    @property
    def trajectory_seed(self) -> int:
        return self.seeds.trajectory

    def target(self) -> Trajectory:
        return trial_trajectory(self.trajectory, self.seeds.trajectory, self.seconds)

    def world_params(self) -> WorldParams:
        return self.world.with_resistance(self.resistance_n)

    def link_profiles(self) -> dict[tuple[int, int], LinkProfile]:
        """The profile of every directed link i → j."""
        n = self.users
        profiles = {(i, j): self.link for i in range(n) for j in range(n) if i != j}
        for i, j, profile in self.pair_links:
            profiles[(i, j)] = profiles[(j, i)] = profile
        return profiles
