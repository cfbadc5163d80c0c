"""What the agent's 1 kHz loop needs from a terminal's hardware, real or simulated.

The :class:`~devices.terminal.Terminal` talks to a :class:`~devices.interface.HapticDevice`
(read, command force, enable/disable). Around it the loop needs a little more: a device placed and
armed for each trial, the world outside the loop moved on by one tick (for the simulation: the
simulated person's arm and the robot's plant; a real robot's physics happens by itself), zero force
between trials, and motors off for good at exit. A real-robot driver implements the same four
methods, passes :func:`devices.driver_check.check_driver`, and slots in through
:func:`make_driver`. Drivers import :class:`TrialSetup` from its own leaf module
(:mod:`devices.agent.trial_setup`), so that no driver imports this module back.
"""

from __future__ import annotations

from typing import Protocol

from devices.agent.device_spec import DeviceSpec
from devices.agent.trial_setup import TrialSetup
from devices.interface import HapticDevice, HardwareId

__all__ = ["DeviceDriver", "TrialSetup", "device_flags", "hardware_of", "make_driver"]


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


class ReportsFlags(Protocol):
    def device_flags(self) -> int:
        """:class:`~devices.safety.Flag` bits from the hardware's side (a board's fault, its lost
        port or stale states), for the loop's report beside the terminal's safety flags."""


class DescribesHardware(Protocol):
    def hardware(self) -> HardwareId | None:
        """Which hardware this is, once known (a real board: after its handshake)."""


def hardware_of(driver: DeviceDriver) -> HardwareId | None:
    """The driver's :class:`~devices.interface.HardwareId`, if it can say (None: not yet)."""
    fn = getattr(driver, "hardware", None)
    return fn() if callable(fn) else None


def device_flags(driver: DeviceDriver) -> int:
    """The driver's own safety flags (0 for a driver that has none, like the simulated one)."""
    fn = getattr(driver, "device_flags", None)
    return int(fn()) if callable(fn) else 0


def make_driver(spec: DeviceSpec) -> DeviceDriver:
    if spec.kind == "sim":
        from devices.agent.sim_driver import SimDriver

        return SimDriver(spec)
    if spec.kind == "serial":
        # Imported only for a real robot: the simulated agents never load pyserial.
        from devices.serial.driver import SerialDriver

        return SerialDriver(spec)
    raise ValueError(f"unknown device kind {spec.kind!r}: 'sim' or 'serial'")
