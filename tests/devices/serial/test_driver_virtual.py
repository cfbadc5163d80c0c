"""The serial driver on the emulated board in virtual time: a fault in the middle of a run.

The pty tests (``test_driver.py``) cover the port and its timing; here the board is pushed at a
known board time, which only virtual time makes exact.
"""

from __future__ import annotations

from devices.driver_check import check_setup
from devices.safety import Flag
from devices.serial import protocol as p
from devices.serial.board import BoardConfig, FaultKnobs
from tests.devices.serial.driver_kit import VirtualRig


def test_an_over_force_mid_run_latches_and_the_motor_stays_off_after_the_push() -> None:
    # Someone leans on the handle with 175 N for 20 ms, 0.3 s into the run (past 150 N).
    rig = VirtualRig(BoardConfig(knobs=FaultKnobs(pushes=((0.3, 0.02, 175.0),))))
    d = rig.driver
    d.host.record = []
    dev = d.prepare(check_setup())
    assert dev.enabled
    on: list[bool] = []
    flags: list[int] = []
    for k in range(1000):
        dev.read()
        dev.command_force(1.0 if (k // 20) % 2 else -1.0)
        on.append(dev.enabled)
        flags.append(d.device_flags())
        rig.clock.advance(0.001)
    states = d.host.record
    first = next(i for i, s in enumerate(states) if s.faults)
    assert states[first].faults & p.F_OVER_FORCE
    before, after = states[:first], states[first:]
    assert any(s.status & p.ST_ACTIVE and s.applied_force_n != 0.0 for s in before)
    # From the fault on (the push over after 20 ms), nothing is rendered and nothing re-enables.
    assert len(after) > 500
    assert all(s.applied_force_n == 0.0 and not s.status & p.ST_ACTIVE for s in after)
    assert all(s.faults & p.F_OVER_FORCE for s in after)
    k_fault = on.index(False, on.index(True))
    assert not any(on[k_fault:]) and all(f & Flag.FAULT for f in flags[k_fault:])
    assert sum("latched a fault (over-force" in w for w in rig.warnings) == 1
    d.shutdown()
    assert not dev.enabled


def test_a_trial_prepared_while_the_cable_is_out_starts_off_and_comes_on_with_the_board() -> None:
    rig = VirtualRig(BoardConfig(knobs=FaultKnobs(unplugs=((0.3, 0.3),))))
    d = rig.driver
    dev = d.prepare(check_setup())
    assert dev.enabled

    def tick(k: int) -> bool:
        dev.read()
        dev.command_force(0.0)
        rig.clock.advance(0.001)
        return dev.enabled

    on = [tick(k) for k in range(400)]  # the cable goes at 0.3 s
    assert not on[-1] and d.port is None
    # The next trial's start does not wait for the cable (the loop must keep ticking)...
    t_before = rig.clock()
    dev = d.prepare(check_setup(trial=2))
    assert rig.clock() == t_before and not dev.enabled and d.armed
    # ...and the motor comes on by itself once the board is back (at 0.6 s) and has passed the
    # gate again.
    later = [tick(k) for k in range(600)]
    back = later.index(True)
    assert all(later[back:]) and d.counts()["sessions"] == 2
    assert rig.clock() - t_before > 0.19  # not before the cable was back


def test_home_at_the_min_stop_after_power_up_then_the_motor_comes_on_off_the_stop() -> None:
    # Powered up with the carriage on its −x stop (the switch closes 1 mm before it), never
    # homed; 0.5 s in, a hand moves the handle off the stop.
    config = BoardConfig(x0_m=-0.2995, knobs=FaultKnobs(pushes=((0.5, 0.1, 4.0), (0.6, 0.1, -4.0))))
    rig = VirtualRig(config, spec="serial:/dev/virtual,home", homed=False)
    d = rig.driver
    d.host.record = []
    dev = d.prepare(check_setup())
    assert not dev.enabled  # on the stop: Enable would latch END_STOP at once
    positions: list[float] = []
    on: list[bool] = []
    for _ in range(1000):
        positions.append(dev.read().position_m)
        dev.command_force(0.0)
        on.append(dev.enabled)
        rig.clock.advance(0.001)
    states = d.host.record
    # Homed there: the stop reads −travel/2 (the carriage 0.5 mm short of it, as the switch is).
    assert abs(positions[0] - (-0.30)) < 0.001
    assert all(s.status & p.ST_HOMED for s in states[5:])
    assert not any(s.faults for s in states)  # no END_STOP: never enabled on the stop
    assert any("rests on an end stop" in w for w in rig.warnings)
    # Once off the stop the motor comes on, and the position follows the handle from −0.30 m.
    first_on = on.index(True)
    assert all(on[first_on:]) and positions[-1] > positions[0] + 0.005
    off_stop = [s for s in states if not s.status & p.ST_AT_MIN_STOP]
    assert off_stop and all(s.status & p.ST_ACTIVE for s in states if s.seq > off_stop[0].seq + 20)


def test_home_refuses_when_the_stops_switch_says_the_carriage_is_elsewhere() -> None:
    rig = VirtualRig(spec="serial:/dev/virtual,home", homed=False)
    try:
        rig.driver.prepare(check_setup())
    except ValueError as exc:
        assert "the stop's switch is open" in str(exc) and "never enabled" in str(exc)
    else:
        raise AssertionError("a board not on its stop was homed there")
    assert p.Enable().encode() not in b"".join(bytes(port.written) for port in rig.ports)
