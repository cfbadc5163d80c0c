"""The agent loop's parts on their own: the clock offset's jumps and slew, and the warm-up."""

from __future__ import annotations

from pathlib import Path

import pytest

from devices.agent import messages as m
from devices.agent.device_spec import DeviceSpec
from devices.agent.driver import TrialSetup
from devices.agent.haptic_loop import HapticLoop
from devices.agent.loop_clock import LoopClock
from devices.agent.loop_state import INITIAL
from devices.agent.loop_warm_up import WARM_TICKS, warm_up
from devices.agent.sim_driver import SimDriver
from devices.interface import HapticDevice
from game.params import T_LOC_S


def test_the_first_estimate_jumps_even_while_a_trial_renders() -> None:
    clock = LoopClock(slew_per_tick_s=1e-5, jump_s=0.005)
    clock.estimate(0.001, rendering=True)
    assert clock.applied_s == 0.001 and clock.target_s == 0.001


def test_a_small_correction_while_rendering_is_slewed_one_step_a_tick_and_stops_on_it() -> None:
    clock = LoopClock(slew_per_tick_s=1e-5, jump_s=0.005)
    clock.estimate(10.0, rendering=False)
    clock.estimate(10.0 - 35e-6, rendering=True)  # 3.5 steps below
    assert clock.applied_s == 10.0
    seen = []
    for _ in range(5):
        clock.slew()
        seen.append(clock.applied_s)
    assert seen[:3] == pytest.approx([10.0 - 1e-5, 10.0 - 2e-5, 10.0 - 3e-5], abs=1e-12)
    # The last, partial step lands on the estimate, and the applied offset stays there.
    assert seen[3:] == pytest.approx([10.0 - 35e-6] * 2, abs=1e-12)


def test_corrections_jump_when_no_trial_renders_or_when_they_are_large() -> None:
    clock = LoopClock(slew_per_tick_s=1e-5, jump_s=0.005)
    clock.estimate(1.0, rendering=False)
    clock.estimate(1.004, rendering=False)  # the lobby or the countdown: a jump
    assert clock.applied_s == 1.004
    clock.estimate(1.0101, rendering=True)  # 6.1 ms > 5 ms: a new server, a jump
    assert clock.applied_s == 1.0101
    clock.estimate(1.0141, rendering=True)  # 4 ms: slewed
    assert clock.applied_s == 1.0101 and clock.target_s == 1.0141


class _RefusingDriver:
    """A driver the warm-up must leave alone: it may be a real robot."""

    def __init__(self) -> None:
        self.calls: list[str] = []

    def prepare(self, setup: TrialSetup) -> HapticDevice:
        self.calls.append("prepare")
        raise AssertionError("the warm-up prepared the agent's own device")

    def advance(self, t_game_s: float, box_x_m: float) -> None:
        self.calls.append("advance")

    def hold(self) -> None:
        self.calls.append("hold")

    def shutdown(self) -> None:
        self.calls.append("shutdown")


def test_the_loops_warm_up_leaves_its_driver_its_state_and_its_pipe_alone(tmp_path: Path) -> None:
    driver = _RefusingDriver()
    out: list[m.FromLoop] = []
    core = HapticLoop(driver, out.append, log_dir=tmp_path)
    core.warm_up()
    assert driver.calls == []
    assert out == []
    assert core.state is INITIAL and core.trial is None and core.trials_ended == 0
    core.shutdown()
    assert list(tmp_path.iterdir()) == []  # the throwaway trial's log is never saved


def test_the_warm_up_steps_a_trial_through_the_trial_path_on_a_robot_of_its_own() -> None:
    tr = warm_up(T_LOC_S, record=True)
    term = tr.terminal
    # The terminal publishes every 10 ticks (100 Hz), from its first tick.
    assert term.seq == WARM_TICKS // 10
    # A partner packet every 10 ticks, the last one at tick 20.
    assert term.fades[0].last_rx_s == pytest.approx(20 * T_LOC_S)
    assert tr.recorder is not None and len(tr.recorder) == WARM_TICKS
    plant = tr.session.rig.plants[0]
    assert isinstance(plant, SimDriver)
    assert plant.robot is not None and not plant.robot.enabled  # its robot is off afterwards
    assert warm_up(T_LOC_S, record=False).recorder is None


def test_a_loop_on_a_simulated_robot_runs_a_trial_after_its_warm_up() -> None:
    out: list[m.FromLoop] = []
    core = HapticLoop(SimDriver(DeviceSpec(group=1)), out.append)
    core.warm_up()
    core.handle((m.OFFSET, 0.0), 10.0)
    core.handle((m.LINK, True), 10.0)
    core.handle(
        (m.START, 1, 10.0, 1.0, "solo", 1, 0, 10.0, "cvmp", "multisine", 3, 0.0, "gain", False),
        10.0,
    )
    for k in range(1, 101):
        core.handle((m.HB,), 10.0 + k * T_LOC_S)
        core.tick(10.0 + k * T_LOC_S, 0.0)
    states = [x for x in out if x[0] == m.STATE]
    assert [s[1] for s in states] == list(range(1, 11))  # seq 1..10: 100 ticks at 100 Hz
