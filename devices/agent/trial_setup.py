"""One trial as a device driver sees it: the terminal's slot and start, and the server's plan.

A leaf module: the driver interface (:mod:`devices.agent.driver`) and every driver
(:mod:`devices.agent.sim_driver`, a real robot's) import it, and it imports no driver.
"""

from __future__ import annotations

from dataclasses import dataclass

from game.trajectory import Trajectory
from game.trial_plan import TrialPlan


@dataclass(frozen=True)
class TrialSetup:
    trial: int
    #: The slot the server assigned this terminal.
    slot: int
    #: Where the handle starts: the target at game time 0, or at the join time of a late join.
    x0_m: float
    #: The terminal's view of the server's trial (:meth:`TrialPlan.from_start`).
    plan: TrialPlan
    #: The game's target (``plan.target()``, built once and shared with the terminal): known
    #: ahead of time, so the simulated person tracks it.
    target: Trajectory

    @property
    def users(self) -> int:
        """The room's size."""
        return self.plan.users
