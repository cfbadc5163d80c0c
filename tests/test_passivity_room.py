"""The passivity layer in a room (issue 15): with the paper's gains at 100 and 150 ms one-way,
10 ms jitter and 5 % loss, a perturbed room of relaxed arms settles (with the ILMP: stays
bounded, see below) where the same gains unprotected limit-cycle; and with people in the loop
the books show no port delivering more than it was given beyond a prediction error."""

from __future__ import annotations

import pytest

from devices.headless import TrialConfig, run_trial
from devices.simulated_robot import SimulatedRobot
from devices.terminal import Terminal
from devices.trial_session import Rig, TrialSession
from game.conditions import Condition
from game.latency import Link, LinkProfile
from game.params import WorldParams
from game.state import TerminalState
from game.trajectory import make_trajectory
from tests.test_headless import PassiveHand


def _perturbed_room(
    users: int, predictor: str, delay_ms: float, channel: str, seed: int, seconds: float = 6.0
) -> tuple[float, float, float]:
    """(max speed in the first 2 s, in the last 2 s, worst generated energy) of a room whose
    hands and replicas start apart and are let go (as tests/test_headless.py, on a lossy,
    jittery link)."""
    world = WorldParams(resistance_n=4.0)
    target = make_trajectory("multisine", seed, seconds + 5.0)
    robots = [
        SimulatedRobot(seed=seed * 10 + i, hand_mass_kg=1.0, x0_m=0.04 * (i - 1))
        for i in range(users)
    ]
    terms = [
        Terminal(i, users, robots[i], world, Condition.HAPTIC, predictor, x0_m=-0.05 + 0.05 * i,
                 target=target, channel=channel)
        for i in range(users)
    ]  # fmt: skip
    profile = LinkProfile(delay_ms=delay_ms, jitter_ms=10.0, loss=0.05)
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


@pytest.mark.parametrize("delay_ms", [100.0, 150.0])
@pytest.mark.parametrize("predictor", ["nmp", "cvmp", "ilmp"])
def test_relaxed_arms_settle_under_the_passivity_layer(predictor: str, delay_ms: float) -> None:
    # With the ILMP a residual stays: its box model predicts partners who follow the target,
    # which relaxed arms do not, and the replica sync (eq. 3, on the gain schedule) acts on that
    # prediction. It stays bounded, well under the perturbation; NMP and CVMP come to rest.
    settled = 0.15 if predictor == "ilmp" else 0.05
    for seed in range(20):
        users = 2 + seed % 2
        early, late, worst = _perturbed_room(users, predictor, delay_ms, "passivity", seed)
        assert early > 0.01, seed  # the perturbation did move things
        assert late < settled * early, (seed, early, late)
        assert worst < 1e-6, (seed, worst)


def test_the_same_gains_unprotected_limit_cycle() -> None:
    # What the layer is for: CVMP at the paper's gains and 100 ms, nothing in between.
    early, late, _ = _perturbed_room(2, "cvmp", 100.0, "none", 0)
    assert late > 0.5 * early and late > 1.0  # metres per second, and not dying out


@pytest.mark.parametrize("delay_ms", [100.0, 150.0])
@pytest.mark.parametrize("predictor", ["nmp", "cvmp", "ilmp"])
def test_with_people_in_the_loop_no_port_delivers_more_than_it_was_given(
    predictor: str, delay_ms: float
) -> None:
    # The people put energy in (they are not passive); the observer's books say whether the
    # channel added any of its own: the worst overdraw stays a rounding-sized prediction error.
    link = LinkProfile(delay_ms=delay_ms, jitter_ms=10.0, loss=0.05)
    config = TrialConfig(users=3, predictor=predictor, link=link, seconds=10.0, seed=5,
                         channel="passivity")  # fmt: skip
    p = run_trial(config).metrics["passivity"]
    assert p["delivered_j"] > 1.0  # the partners' terms did act
    assert p["worst_generated_j"] < 0.01 * p["delivered_j"], p
