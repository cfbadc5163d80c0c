"""The serial driver passes :func:`devices.driver_check.check_driver` on the emulated board.

The check compares two runs of one script reading for reading, so it runs where that is
meaningful: the real driver, codec and firmware on :class:`~devices.serial.board.EmulatedBoard`
in virtual time (a fresh, homed board per trial, as a therapist places the handle), where the
same commands give the same states. The pty process runs in real time and is tested for what it
adds (the port, its timing, its faults) in ``test_driver.py``.
"""

from __future__ import annotations

from devices.agent.trial_setup import TrialSetup
from devices.driver_check import check_driver
from devices.interface import HapticDevice
from devices.serial.board import BoardConfig
from tests.devices.serial.driver_kit import VirtualRig, homed_board


class BenchDriver:
    """The serial driver with the bench's hand: each prepare places the handle on a fresh board."""

    def __init__(self, rig: VirtualRig) -> None:
        self.rig = rig
        self.driver = rig.driver

    def prepare(self, setup: TrialSetup) -> HapticDevice:
        self.driver.shutdown()
        # The host's ticks fall mid-way between the board's (its homing ended at 2 ms), so float
        # rounding of the clock never decides which tick a command reaches.
        self.rig.origin_s = self.rig.clock.t_s - 0.0025
        self.rig.board = homed_board(
            BoardConfig(x0_m=setup.x0_m, seed=self.rig.config.seed), setup.x0_m
        )
        return self.driver.prepare(setup)

    def advance(self, t_game_s: float, box_x_m: float) -> None:
        self.rig.clock.advance(0.001)
        self.driver.advance(t_game_s, box_x_m)

    def hold(self) -> None:
        self.driver.hold()

    def shutdown(self) -> None:
        self.driver.shutdown()


def test_the_serial_driver_passes_every_check_on_the_emulated_board() -> None:
    # The check holds the command path to the loop's promises (``hold()`` once is zero force;
    # a disabled device moves as if no command came); the host's friction compensation is a
    # velocity-dependent term on top that needs a command every tick, so it is off here and
    # tested on its own (test_friction.py).
    rig = VirtualRig(spec="serial:/dev/virtual,friction=0")
    bench = BenchDriver(rig)
    check_driver(bench)
    # It was the board that was driven: states came back and commands went out, every session.
    counts = rig.driver.counts()
    assert counts["states"] > 4000 and counts["commands_sent"] > 4000
    assert counts["frames_corrupt"] == 0 and counts["states_lost"] == 0
    assert rig.driver.refusal is None
