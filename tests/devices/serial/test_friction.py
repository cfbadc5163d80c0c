"""The host's compensation of a board's belt friction (devices.serial.friction), alone and in the
serial driver on an emulated board in virtual time.

The emulated board's belt is ``RobotParams``' Coulomb + viscous friction (0.8 N, 0.5 N·s/m), the
calibration the tests load says the same (``driver_kit.calibration``), and the board renders
exactly what it is sent.
"""

from __future__ import annotations

import math
from dataclasses import replace

import pytest

from devices.driver_check import check_setup
from devices.serial import protocol as p
from devices.serial.board import BoardConfig, FaultKnobs
from devices.serial.friction import FrictionCompensation
from devices.simulated_robot import RobotParams
from tests.devices.serial.driver_kit import VirtualRig, calibration, loader

BELT = RobotParams()


def test_the_law_is_a_share_of_smoothed_coulomb_plus_viscous_and_is_capped() -> None:
    comp = FrictionCompensation(coulomb_n=0.8, viscous_n_s_m=0.5, fraction=0.9)
    assert comp.force_n(0.0) == 0.0
    # Well above v_eps (10 mm/s) the Coulomb term is whole: 0.9 · (0.8 + 0.5 · 0.2) = 0.81 N.
    assert comp.force_n(0.2) == pytest.approx(0.9 * (0.8 * math.tanh(20.0) + 0.1), abs=1e-12)
    assert comp.force_n(0.2) == pytest.approx(0.81, abs=1e-6)
    # At v_eps it is tanh(1) of it: smooth through zero, no step at rest.
    assert comp.force_n(0.01) == pytest.approx(0.9 * (0.8 * 0.761594 + 0.005), abs=1e-6)
    assert comp.force_n(-0.2) == -comp.force_n(0.2)
    assert abs(comp.force_n(1e-5)) < 1e-3
    # A wild velocity reading cannot make it a push: 10 N at most.
    assert comp.force_n(1e3) == 10.0 and comp.force_n(-1e3) == -10.0
    assert comp.force_n(math.nan) == 0.0
    assert FrictionCompensation(0.8, 0.5, fraction=0.0).force_n(0.3) == 0.0


@pytest.mark.parametrize("bad", [-0.1, 1.5])
def test_a_share_outside_0_to_1_is_refused(bad: float) -> None:
    with pytest.raises(ValueError, match=r"0\.\.1"):
        FrictionCompensation(0.8, 0.5, fraction=bad)


def _sent(rig: VirtualRig) -> list[float]:
    """Replace the host's command queue by one that also keeps what the driver sent."""
    sent: list[float] = []
    host = rig.driver.host
    queue = host.command

    def command(force_n: float) -> None:
        sent.append(force_n)
        queue(force_n)

    host.command = command  # type: ignore[method-assign]
    return sent


def test_each_command_carries_the_compensation_at_the_velocity_just_read() -> None:
    # A hand pushes the handle along for 0.2 s; the terminal commands 1 N throughout.
    rig = VirtualRig(BoardConfig(knobs=FaultKnobs(pushes=((0.05, 0.2, 3.0),))))
    sent = _sent(rig)
    dev = rig.driver.prepare(check_setup())
    assert dev.enabled and rig.driver.friction is not None
    comp = FrictionCompensation(BELT.belt_coulomb_n, BELT.belt_viscous_n_s_per_m, fraction=0.9)
    velocities: list[float] = []
    for _ in range(400):
        velocities.append(dev.read().velocity_m_s)
        dev.command_force(1.0)
        rig.clock.advance(0.001)
    assert len(sent) == 400
    assert max(abs(v) for v in velocities) > 0.1  # it moved, so the term mattered
    # After the driver's 50-ms fade-in of a fresh board, every command is exactly the terminal's
    # plus the law at the velocity of that tick's reading.
    for v, f in list(zip(velocities, sent, strict=True))[60:]:
        assert f == pytest.approx(1.0 + comp.force_n(v), abs=1e-9)


def _release(fraction: float, friction_scale: float) -> list[tuple[float, float]]:
    """(Position, velocity) of a hand-off handle after a 50-ms push of 1.5 N, the terminal
    commanding zero force, with a calibration that states the belt's friction
    ``friction_scale`` times the truth."""
    cal = calibration()
    cal = replace(
        cal,
        coulomb_n=cal.coulomb_n * friction_scale,
        viscous_n_s_m=cal.viscous_n_s_m * friction_scale,
    )
    rig = VirtualRig(
        BoardConfig(knobs=FaultKnobs(pushes=((0.02, 0.05, 1.5),))),
        spec=f"serial:/dev/virtual,friction={fraction:g}",
        calibration=loader(cal),
    )
    dev = rig.driver.prepare(check_setup())
    out: list[tuple[float, float]] = []
    for _ in range(2000):
        r = dev.read()
        out.append((r.position_m, r.velocity_m_s))
        dev.command_force(0.0)
        rig.clock.advance(0.001)
    return out


def test_a_released_handle_slows_down_even_with_a_calibration_10_percent_high() -> None:
    # The push ends at 0.07 s; v at 0.1 s and 1.0 s after it (well short of the end stop).
    def slowing(run: list[tuple[float, float]]) -> float:
        return run[1070][1] - run[170][1]

    exact = _release(0.9, 1.0)
    assert exact[170][1] > 0.05  # the push set it going
    assert max(abs(v) for _x, v in exact[-300:]) < 0.002  # and the belt stopped it
    assert exact[-1][0] < 0.2  # short of the end stop (0.30 m)
    assert slowing(_release(0.9, 1.1)) < 0.0  # 0.99 of the truth: still a brake
    # The property is the share's doing: compensating all of a 10-%-high friction leaves a net
    # push along the motion, and the same handle speeds up.
    assert slowing(_release(1.0, 1.1)) > 0.0


def test_stop_sends_nothing_more_and_a_stale_board_fades_the_compensation_too() -> None:
    rig = VirtualRig(
        BoardConfig(knobs=FaultKnobs(pushes=((0.02, 0.4, 3.0),), stalls=((0.2, 0.1),)))
    )
    sent = _sent(rig)
    d = rig.driver
    d.host.record = []
    dev = d.prepare(check_setup())
    for _ in range(290):  # into the stall: no state comes from 0.2 s (true time) to 0.3 s
        dev.read()
        dev.command_force(0.0)
        rig.clock.advance(0.001)
    # The handle was moving when the board hung, so the compensation was not zero; the fade
    # (stale after 5 ms, then 50 ms) took it to nothing while no state came, although the
    # last reading still says the handle moves.
    assert all(abs(f) > 0.3 for f in sent[150:195]), sent[150:195]
    assert abs(dev.read().velocity_m_s) > 0.1
    assert all(f == 0.0 for f in sent[265:290]), sent[265:290]
    n = len(sent)
    dev.disable()  # STOP
    for _ in range(100):
        dev.read()
        dev.command_force(5.0)
        rig.clock.advance(0.001)
    assert len(sent) == n  # nothing rendered after STOP, compensation or not
    after = [s for s in d.host.record if s.seq > d.host.record[-1].seq - 50]
    assert all(s.applied_force_n == 0.0 and not s.status & p.ST_ACTIVE for s in after)
