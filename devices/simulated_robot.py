"""A simulated robot terminal: the plant a real HaptiNet terminal would be, measured as it would be.

Low moving mass on a timing belt (belt friction, compensated by the firmware with identified,
slightly wrong parameters), a force-limited motor, a quantised encoder with the velocity
estimated from it (difference + first-order low-pass, as a real terminal does), and a noisy
handle force sensor. The predictors downstream only ever see these measured states.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from devices.interface import DeviceLimits, DeviceReading
from game.random_blocks import NormalBlock

_tuple_new = tuple.__new__


@dataclass(frozen=True)
class RobotParams:
    #: Carriage + handle (paper: a low-inertia timing-belt design).
    moving_mass_kg: float = 0.5
    #: Belt/guide friction: Coulomb + viscous, smoothed over ``belt_v_eps_m_s``.
    belt_coulomb_n: float = 0.8
    belt_viscous_n_s_per_m: float = 0.5
    belt_v_eps_m_s: float = 0.01
    #: The firmware compensates the belt friction with identified parameters; this is the
    #: relative identification error (drawn per robot, ± this bound).
    friction_comp_error: float = 0.02
    #: The share of the belt friction compensated: 1 for the firmware's own compensation, 0 for
    #: a board that renders exactly what it is sent (devices.serial.board), 0.9 for such a
    #: board whose host adds back 0.9 of the calibrated friction (devices.serial.friction).
    friction_comp_fraction: float = 1.0
    #: Encoder: 4096-line quadrature on a 20 mm pulley ≈ 3.8 µm per count.
    encoder_resolution_m: float = 3.8e-6
    #: Velocity estimate: backward difference of the encoder, first-order low-pass.
    velocity_cutoff_hz: float = 80.0
    #: Handle force sensor noise (SD) and its low-pass.
    force_sensor_noise_n: float = 0.05
    #: Hardware end stops of the carriage (beyond the usable travel).
    stop_k_n_per_m: float = 50000.0
    stop_b_n_s_per_m: float = 200.0


class SimulatedRobot:
    """Implements :class:`devices.interface.HapticDevice`; ``physics_step`` advances the plant."""

    def __init__(
        self,
        seed: int,
        params: RobotParams | None = None,
        limits: DeviceLimits | None = None,
        hand_mass_kg: float = 0.0,
        x0_m: float = 0.0,
        dt_s: float = 0.001,
    ) -> None:
        self.params = params or RobotParams()
        self._limits = limits or DeviceLimits()
        self.hand_mass_kg = hand_mass_kg
        self.dt_s = dt_s
        self._rng = np.random.default_rng(seed)
        p = self.params
        err = float(self._rng.uniform(-p.friction_comp_error, p.friction_comp_error))
        share = p.friction_comp_fraction * (1.0 + err)
        self._comp_coulomb_n = p.belt_coulomb_n * share
        self._comp_viscous = p.belt_viscous_n_s_per_m * share
        tau = 1.0 / (2.0 * math.pi * p.velocity_cutoff_hz)
        self._v_alpha = dt_s / (tau + dt_s)
        self.x_m = x0_m
        self.v_m_s = 0.0
        self.a_m_s2 = 0.0
        self._enc_x = self._quantise(x0_m)
        self._v_est = 0.0
        self._sensor_n = 0.0
        self._command_n = 0.0
        self._motor_n = 0.0
        self._enabled = True
        self._t_s = 0.0
        self._noise = NormalBlock(self._rng)
        # Per-tick constants, read as plain attributes (the same numbers).
        self._fmax = self._limits.max_force_n
        self._travel = self._limits.travel_half_m
        self._enc_res = p.encoder_resolution_m

    # -- HapticDevice -------------------------------------------------------------------------
    @property
    def limits(self) -> DeviceLimits:
        return self._limits

    @property
    def enabled(self) -> bool:
        return self._enabled

    def read(self) -> DeviceReading:
        # The same tuple as DeviceReading(...), without the NamedTuple's Python-level __new__
        # (two thirds of the cost of a read that runs every 1 ms tick).
        return _tuple_new(DeviceReading, (self._t_s, self._enc_x, self._v_est, self._sensor_n))

    def command_force(self, force_n: float) -> None:
        self._command_n = force_n if self._enabled else 0.0

    def enable(self) -> None:
        self._enabled = True

    def disable(self) -> None:
        self._enabled = False
        self._command_n = 0.0

    # -- the plant ----------------------------------------------------------------------------
    @property
    def motor_force_n(self) -> float:
        """The force the motor actually produced last step (after compensation and saturation)."""
        return self._motor_n

    def physics_step(self, arm_force_n: float) -> None:
        """Advance the carriage (with the hand on it) by one step under the arm's force."""
        p = self.params
        dt = self.dt_s
        v = self.v_m_s
        if self._enabled:
            # Firmware friction compensation from the *estimated* velocity, as a real drive does.
            ve = self._v_est
            comp = self._comp_coulomb_n * math.tanh(ve / p.belt_v_eps_m_s) + self._comp_viscous * ve
            motor = self._command_n + comp
            fmax = self._fmax
            if motor > fmax:
                motor = fmax
            elif motor < -fmax:
                motor = -fmax
        else:
            motor = 0.0
        belt = -p.belt_coulomb_n * math.tanh(v / p.belt_v_eps_m_s) - p.belt_viscous_n_s_per_m * v
        x = self.x_m
        lim = self._travel
        stop = 0.0
        if x > lim:
            stop = -p.stop_k_n_per_m * (x - lim) - p.stop_b_n_s_per_m * v
        elif x < -lim:
            stop = -p.stop_k_n_per_m * (x + lim) - p.stop_b_n_s_per_m * v
        a = (arm_force_n + motor + belt + stop) / (p.moving_mass_kg + self.hand_mass_kg)
        v += a * dt
        x += v * dt
        self.a_m_s2 = a
        self.v_m_s = v
        self.x_m = x
        self._motor_n = motor
        self._t_s += dt
        # Measurement: the sensor sits between hand and carriage, so it reads what drives the
        # carriage's own mass against motor, belt and stops (m_r·a = F_s + F_motor + F_belt).
        noise = self._noise.next() * p.force_sensor_noise_n
        self._sensor_n = p.moving_mass_kg * a - motor - belt - stop + noise
        # The encoder count (_quantise, written out: this runs every 1 ms tick).
        r = self._enc_res
        enc = math.floor(x / r) * r
        self._v_est += self._v_alpha * ((enc - self._enc_x) / dt - self._v_est)
        self._enc_x = enc

    def _quantise(self, x: float) -> float:
        r = self.params.encoder_resolution_m
        return math.floor(x / r) * r
