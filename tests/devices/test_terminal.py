"""The sans-IO terminal step: what it renders, publishes, and does when partners go quiet."""

from __future__ import annotations

import math

import numpy as np
import pytest

from devices.interface import DeviceLimits
from devices.safety import Flag, RemoteFade
from devices.simulated_robot import RobotParams, SimulatedRobot
from devices.terminal import Terminal
from game.conditions import Condition
from game.params import WorldParams
from game.state import TerminalState

QUIET = RobotParams(force_sensor_noise_n=0.0)
FAST = DeviceLimits(max_force_n=60.0, max_force_rate_n_per_s=1e9)


def make(n: int = 3, predictor: str = "cvmp", condition: Condition = Condition.HAPTIC):
    robot = SimulatedRobot(seed=1, params=QUIET, limits=FAST, x0_m=0.01)
    world = WorldParams(resistance_n=0.0)
    return robot, Terminal(0, n, robot, world, condition, predictor)


def partner(j: int, t: float, x: float = 0.0, v: float = 0.0) -> TerminalState:
    return TerminalState(j, 1, t, x, v, x, v, 0.0)


def test_renders_the_reaction_of_the_local_coupling():
    _robot, term = make(n=1, condition=Condition.SOLO)
    term.step(0.0)
    # Proxy (the handle, 1 cm) pulls the box at 0: the handle feels −F_vc(i→o,i).
    f_vc = 800.0 * 0.01
    assert term.world.local_coupling_n == pytest.approx(f_vc, rel=1e-3)
    assert term.last_command_n == pytest.approx(-f_vc, rel=1e-3)


def test_publishes_its_state_every_t_net_with_increasing_seq():
    _robot, term = make()
    packets = [p for k in range(100) if (p := term.step(k * 0.001)) is not None]
    assert len(packets) == 10
    assert [p.seq for p in packets] == list(range(1, 11))
    assert [p.t_sent_s for p in packets] == pytest.approx([k * 0.01 for k in range(10)])
    assert all(p.sender == 0 for p in packets)
    assert packets[-1].proxy_x_m == pytest.approx(0.01, abs=1e-3)


def test_remote_proxies_pull_the_local_box_in_haptic_but_not_in_visual_coop():
    for condition, moves in ((Condition.HAPTIC, True), (Condition.VISUAL, False)):
        _robot, term = make(condition=condition)
        for k in range(200):
            t = k * 0.001
            if k % 10 == 0:
                term.receive(partner(1, t, x=0.1), t)
                term.receive(partner(2, t, x=0.1), t)
            term.step(t)
        assert (term.world.x_m > 0.03) is moves


def test_a_stale_partner_fades_out_and_the_flag_is_raised():
    _robot, term = make()
    for k in range(1000):
        t = k * 0.001
        if k % 10 == 0:
            term.receive(partner(2, t, x=0.05), t)
            if t < 0.4:
                term.receive(partner(1, t, x=0.05), t)
        term.step(t)
        if k == 450:
            assert term.copy_weight[0] > 0.99  # still inside the 100-ms grace
    assert term.copy_weight[0] == 0.0  # faded out completely, 0.25 s after going stale
    assert term.fades[0].fade_outs == 1
    assert term.safety.flags & Flag.STALE_REMOTE
    assert term.copy_weight[1] == pytest.approx(1.0)


def _command_trace(quiet_at_s: float, fade_s: float = 0.25) -> np.ndarray:
    """The motor commands of 1.5 s of haptic play with one partner, a fixed pull at 5 cm that
    falls silent at ``quiet_at_s``, while a scripted arm tracks a 1-Hz sine (the same arm and the
    same robot seed in every run, so two traces differ only by what the partner did)."""
    robot = SimulatedRobot(seed=1, params=QUIET, x0_m=0.01)
    term = Terminal(0, 2, robot, WorldParams(resistance_n=0.0), Condition.HAPTIC, "cvmp")
    term.fades[0] = RemoteFade(fade_s=fade_s)
    commands = []
    for k in range(1500):
        t = k * 0.001
        if k % 10 == 0 and t < quiet_at_s:
            term.receive(partner(1, t, x=0.05), t)
        term.step(t)
        commands.append(term.last_command_n)
        target = 0.01 + 0.02 * math.sin(2 * math.pi * t)
        robot.physics_step(-200.0 * (robot.x_m - target) - 5.0 * robot.v_m_s)
    return np.array(commands)


def test_a_fading_partner_adds_no_force_step_of_its_own():
    # What the partner's silence does to the motor is the difference from the same play with the
    # partner still talking. The motor renders the local coupling, so even a partner cut off
    # within one tick reaches it through the box's mass; faded over 250 ms (docs/design.md §7)
    # its steps are less than half of that cut's, measured here the same way.
    # (The fade also ramps a partner in at the start: each is held against its own talking run.)
    faded = _command_trace(quiet_at_s=0.6) - _command_trace(quiet_at_s=9.0)
    cut = _command_trace(0.6, fade_s=0.001) - _command_trace(9.0, fade_s=0.001)
    assert np.all(faded[:600] == 0.0) and np.all(cut[:600] == 0.0)
    assert np.max(np.abs(faded)) > 0.5 * np.max(np.abs(cut))  # the partner's pull did go
    assert np.max(np.abs(np.diff(faded))) < 0.5 * np.max(np.abs(np.diff(cut)))


def test_stop_disables_the_motor_immediately():
    robot, term = make()
    for k in range(50):
        term.step(k * 0.001)
    term.stop()
    term.step(0.05)
    assert term.last_command_n == 0.0
    assert not robot.enabled
    robot.physics_step(0.0)
    assert robot.motor_force_n == 0.0


def test_own_echo_and_strangers_are_ignored():
    _robot, term = make()
    term.receive(partner(0, 0.0, x=0.2), 0.0)
    term.receive(partner(7, 0.0, x=0.2), 0.0)
    assert term.rejected_packets == 2
    assert all(p.predict(0.0) is None for p in term.proxy_predictors)


def test_index_outside_the_room_is_refused():
    with pytest.raises(ValueError):
        Terminal(3, 3, SimulatedRobot(seed=1), WorldParams())
