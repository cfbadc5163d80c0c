"""The ``HapticDevice`` interface every robot terminal driver honours (docs/design.md §4)."""

from __future__ import annotations

from dataclasses import dataclass
from typing import NamedTuple, Protocol, runtime_checkable


@dataclass(frozen=True)
class DeviceLimits:
    """What the hardware can safely do. The safety layer enforces these on every command."""

    travel_half_m: float = 0.30
    max_force_n: float = 60.0
    max_force_rate_n_per_s: float = 2000.0


class HardwareId(NamedTuple):
    """Which hardware a terminal renders its forces on, for the trial's records."""

    #: The board's model (``Info.device_id``), or ``"sim"`` for the simulated terminal.
    device_id: str
    #: Its serial number ("" when it has none).
    serial_number: str
    #: Its firmware version (``major.minor.patch``), or what the simulation is.
    firmware: str
    #: The ISO date of the calibration the driver loaded ("" when it drives none).
    calibrated: str


class DeviceReading(NamedTuple):
    """One sample as a real terminal measures it: encoder position, estimated velocity, force.

    A ``NamedTuple``: one is made every 1 ms tick, and a frozen dataclass costs several times more.
    """

    t_s: float
    position_m: float
    velocity_m_s: float
    #: Force the user applies to the handle, from the handle's force sensor (+ toward +x).
    handle_force_n: float


@runtime_checkable
class HapticDevice(Protocol):
    """A 1-DOF linear haptic robot."""

    @property
    def limits(self) -> DeviceLimits: ...

    @property
    def enabled(self) -> bool: ...

    def read(self) -> DeviceReading: ...

    def command_force(self, force_n: float) -> None:
        """Set the force the motor renders on the handle (+ toward +x). Ignored when disabled."""

    def enable(self) -> None: ...

    def disable(self) -> None:
        """Motor off: zero torque at once."""
