"""Host-side compensation of a board's belt friction, from its calibration. Pure.

A HaptiNet board renders exactly the force it is commanded (``docs/device-protocol.md``); its
timing belt and guides oppose the motion with Coulomb + viscous friction, which the calibration
identifies (:class:`~devices.serial.calibration.Calibration`: ``coulomb_n``, ``viscous_n_s_m``).
Left alone, a patient pushes that friction on top of the game's resistance R (in virtual time it
raised a 3-user room's resultant force from 9.4 to 11.6 N at R = 10 N). The host adds it back to
every trial command, the way the simulated robot's firmware does (``devices.simulated_robot``):

    F_comp(v) = c · (C · tanh(v / v_ε) + b · v),   clipped to ± ``max_n``

with v the board's own velocity estimate. Three choices keep it safe on a person's arm:

* **tanh, not sign** (v_ε = 10 mm/s, the simulated belt's own smoothing): a sign law chatters
  at rest, where the velocity estimate dithers around zero.
* **Under-compensation** (c = 0.9 by default: ``serial:PATH,friction=C``, its default
  ``devices.agent.device_spec.DEFAULT_FRICTION``): a
  calibration that over-estimates the friction by a few percent would otherwise leave a net force
  *along* the motion, and a hand-off handle would creep toward an end stop. With c < 1 the
  residual always opposes the motion (for a fit within 10 % of the truth).
* **A cap** (``max_n`` = 10 N, several times a belt's friction): a bad velocity reading cannot
  turn the compensation into a push.

It is applied only to a trial's commands, before the driver's stale-data fade (so a lost board
fades it too), never between trials or while the motor is off (``devices.serial.driver``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Final

#: Smoothing velocity of the Coulomb term (the simulated belt's ``belt_v_eps_m_s``).
V_EPS_M_S: Final = 0.01
#: Largest compensation force (N).
MAX_COMP_N: Final = 10.0


@dataclass(frozen=True)
class FrictionCompensation:
    coulomb_n: float
    viscous_n_s_m: float
    #: Share of the calibrated friction compensated, 0..1.
    fraction: float
    v_eps_m_s: float = V_EPS_M_S
    max_n: float = MAX_COMP_N

    def __post_init__(self) -> None:
        if not 0.0 <= self.fraction <= 1.0:
            raise ValueError(
                f"friction compensation must be 0..1 of the calibrated, got {self.fraction}"
            )
        if self.coulomb_n < 0.0 or self.viscous_n_s_m < 0.0:
            raise ValueError("friction terms are never negative")

    def force_n(self, v_m_s: float) -> float:
        """The force (N, along +x) that cancels ``fraction`` of the belt's friction at ``v_m_s``."""
        if not math.isfinite(v_m_s):
            return 0.0
        f = self.fraction * (
            self.coulomb_n * math.tanh(v_m_s / self.v_eps_m_s) + self.viscous_n_s_m * v_m_s
        )
        cap = self.max_n
        return cap if f > cap else -cap if f < -cap else f
