"""A room of relaxed arms started apart and let go: the test harness for the delayed couplings'
stability (tests/test_headless.py: the gain schedule; tests/test_passivity_room.py: the
passivity layer)."""

from __future__ import annotations

from devices.simulated_robot import SimulatedRobot
from devices.terminal import Terminal
from devices.trial_session import Rig, TrialSession
from game.conditions import Condition
from game.latency import Link, LinkProfile
from game.params import WorldParams
from game.state import TerminalState
from game.trajectory import make_trajectory


class PassiveHand:
    """A relaxed arm holding its own rest point on a simulated robot: no intent, only impedance
    (docs/design.md §4). The session's :class:`~devices.trial_session.Plant` for these tests."""

    def __init__(self, robot: SimulatedRobot, rest_m: float) -> None:
        self.robot = robot
        self.rest_m = rest_m

    def advance(self, t_game_s: float, box_x_m: float) -> None:
        r = self.robot
        r.physics_step(-135.0 * (r.x_m - self.rest_m) - 7.0 * r.v_m_s)


def perturbed_room(
    users: int,
    predictor: str,
    profile: LinkProfile,
    channel: str = "gain",
    seed: int = 0,
    seconds: float = 8.0,
) -> tuple[float, float, float]:
    """(max speed in the first 2 s, in the last 2 s, the passivity layer's worst overdraw) of a
    room whose hands (4 cm apart) and replicas (5 cm apart) start apart and are let go."""
    world = WorldParams(resistance_n=4.0)
    target = make_trajectory("multisine", seed, seconds + 5.0)  # the ILMP predicts from it
    robots = [
        SimulatedRobot(seed=seed * 10 + i, hand_mass_kg=1.0, x0_m=0.04 * (i - 1))
        for i in range(users)
    ]
    condition = Condition.HAPTIC if users > 1 else Condition.SOLO
    terms = [
        Terminal(i, users, robots[i], world, condition, predictor, x0_m=-0.05 + 0.05 * i,
                 target=target, channel=channel)
        for i in range(users)
    ]  # fmt: skip
    links = {
        (i, j): Link[TerminalState](profile, seed=seed * 100 + 10 * i + j)
        for i in range(users)
        for j in range(users)
        if i != j
    }
    plants = [PassiveHand(robots[i], 0.04 * (i - 1)) for i in range(users)]
    session = TrialSession.of(Rig(list(terms), list(plants), links))
    speeds = []
    for k in range(round(seconds * 1000)):
        session.step(k * 0.001)
        speeds.append(max(abs(r.v_m_s) for r in robots) + max(abs(t.world.v_m_s) for t in terms))
    worst = max((p.worst_generated_j for t in terms for p in t.ports), default=0.0)
    return max(speeds[:2000]), max(speeds[-2000:]), worst
