"""What the agent's 1 kHz loop needs from a terminal's hardware, real or simulated.

The :class:`~devices.terminal.Terminal` talks to a :class:`~devices.interface.HapticDevice`
(read, command force, enable/disable). Around it the loop needs a little more: a device placed and
armed for each trial, the world outside the loop moved on by one tick (for the simulation: the
simulated person's arm and the robot's plant; a real robot's physics happens by itself), zero force
between trials, and motors off for good at exit. A real-robot driver implements the same four
methods and slots in through :func:`make_driver`.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol

from devices.agent.device_spec import DeviceSpec
from devices.interface import HapticDevice
from game.trajectory import Trajectory


@dataclass(frozen=True)
class TrialSetup:
    trial: int
    #: The slot the server assigned this terminal, and the room's size.
    slot: int
    users: int
    #: Where the handle starts: the target at game time 0, or at the join time of a late join.
    x0_m: float
    #: The game's target, known ahead of time (the simulated person tracks it).
    target: Trajectory


class DeviceDriver(Protocol):
    def prepare(self, setup: TrialSetup) -> HapticDevice:
        """The device for this trial, armed (enabled, zero force). May raise ValueError."""

    def advance(self, t_game_s: float, box_x_m: float) -> None:
        """After the terminal's step: let the world outside the loop move one tick.

        ``box_x_m`` is the local box replica, what the person sees on screen.
        """

    def hold(self) -> None:
        """No trial is stepping (countdown, between trials): command zero force."""

    def shutdown(self) -> None:
        """Motors off for good (exit, parent gone)."""


def make_driver(spec: DeviceSpec) -> DeviceDriver:
    if spec.kind == "sim":
        from devices.agent.sim_driver import SimDriver

        return SimDriver(spec)
    raise ValueError(f"unknown device kind {spec.kind!r}: only 'sim' exists in this release")
