"""The simulated robot measures like a real terminal: encoder, velocity estimate, force sensor."""

from __future__ import annotations

import math

import pytest

from devices.interface import DeviceLimits, HapticDevice
from devices.simulated_robot import RobotParams, SimulatedRobot


def test_it_honours_the_haptic_device_contract():
    # What the terminal relies on, by behaviour (an isinstance check on a runtime-checkable
    # Protocol only compares method names): commands reach the motor while enabled, never while
    # disabled, and never beyond the device's force limit.
    robot = SimulatedRobot(seed=1)
    device: HapticDevice = robot  # what the terminal holds
    reading = device.read()
    assert all(
        math.isfinite(v)
        for v in (reading.t_s, reading.position_m, reading.velocity_m_s, reading.handle_force_n)
    )
    device.command_force(5.0)
    robot.physics_step(0.0)
    assert device.enabled and robot.motor_force_n == pytest.approx(5.0, abs=1.0)
    robot.command_force(10 * robot.limits.max_force_n)
    robot.physics_step(0.0)
    assert abs(robot.motor_force_n) <= robot.limits.max_force_n
    robot.disable()
    robot.command_force(5.0)
    robot.physics_step(0.0)
    assert not robot.enabled and robot.motor_force_n == 0.0


def test_position_is_quantised_by_the_encoder_and_velocity_is_estimated():
    p = RobotParams(encoder_resolution_m=1e-4)
    robot = SimulatedRobot(seed=1, params=p)
    for _ in range(300):
        robot.physics_step(2.0)
    r = robot.read()
    assert r.position_m / 1e-4 == pytest.approx(round(r.position_m / 1e-4), abs=1e-6)
    assert 0.0 <= robot.x_m - r.position_m < 1e-4
    # With the default fine encoder the filtered estimate lags an accelerating carriage by
    # about the filter's time constant (2 ms at 80 Hz), as a real terminal's does.
    robot = SimulatedRobot(seed=1)
    for _ in range(300):
        robot.physics_step(2.0)
    r = robot.read()
    lag_s = (robot.v_m_s - r.velocity_m_s) / robot.a_m_s2
    assert 0.001 < lag_s < 0.004


def test_sensor_reads_the_arm_force_minus_the_hands_inertia():
    p = RobotParams(force_sensor_noise_n=0.0, belt_coulomb_n=0.0, belt_viscous_n_s_per_m=0.0)
    robot = SimulatedRobot(seed=1, params=p, hand_mass_kg=1.0)
    robot.command_force(-3.0)
    robot.physics_step(9.0)
    a = (9.0 - 3.0) / 1.5
    assert robot.a_m_s2 == pytest.approx(a)
    assert robot.read().handle_force_n == pytest.approx(9.0 - 1.0 * a)


def test_firmware_compensates_belt_friction_to_within_its_identification_error():
    p = RobotParams(force_sensor_noise_n=0.0)
    robot = SimulatedRobot(seed=3, params=p)
    # Pull at constant 0.2 m/s: hold the carriage speed with a feedback arm force.
    forces = []
    for _ in range(1200):  # 0.24 m of travel: stays clear of the end stop
        f = 50.0 * (0.2 - robot.v_m_s)
        robot.physics_step(f)
        forces.append(robot.read().handle_force_n)
    residual = sum(forces[-500:]) / 500
    uncompensated = p.belt_coulomb_n + p.belt_viscous_n_s_per_m * 0.2
    assert abs(residual) <= p.friction_comp_error * uncompensated + 1e-3
    assert abs(residual) < 0.1 * uncompensated


def test_motor_saturates_and_disable_means_zero_force():
    robot = SimulatedRobot(seed=1, limits=DeviceLimits(max_force_n=30.0))
    robot.command_force(500.0)
    robot.physics_step(0.0)
    assert robot.motor_force_n <= 30.0 + 1e-9
    robot.disable()
    robot.command_force(20.0)
    robot.physics_step(0.0)
    assert robot.motor_force_n == 0.0
    assert not robot.enabled


def test_hardware_end_stop_holds_the_carriage():
    robot = SimulatedRobot(seed=1)
    for _ in range(3000):
        robot.physics_step(40.0)
    assert robot.x_m < robot.limits.travel_half_m + 0.01
    assert math.isfinite(robot.v_m_s)
