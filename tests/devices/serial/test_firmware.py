"""The board's firmware and the emulated board, in virtual time: each safety rule, and each knob.

Every rule is also shown broken with the matching violation, so a conformance check built on the
same observations can be seen to fail.
"""

from __future__ import annotations

import itertools
from collections.abc import Callable

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from devices.people.params import HEALTHY_NOMINAL
from devices.serial import protocol as p
from devices.serial.board import BoardConfig, EmulatedBoard, FaultKnobs
from devices.serial.firmware import (
    HOMING_FORCE_LIMIT_N,
    POWER_UP_FORCE_N,
    Firmware,
    Lifecycle,
    Sample,
)
from tests.devices.serial.vhost import VHost, make

V = frozenset


def _hold(force_n: float) -> Callable[[VHost], None]:
    """Each tick, command ``force_n`` (as a host streaming commands would)."""

    def each(h: VHost) -> None:
        h.force(force_n)

    return each


def test_zero_force_and_silence_at_power_up() -> None:
    h = make()
    h.run(300)
    assert h.received == [] and h.board.firmware.applied_n == 0.0
    assert h.board.robot.x_m == 0.0  # no hand, no motor: the carriage has not moved at all
    h.handshake()
    h.run(50)
    assert all(s.applied_force_n == 0.0 and not s.status & p.ST_ACTIVE for s in h.states())

    bad = make(FaultKnobs(violations=V({"force_at_power_up"})))
    bad.handshake()
    bad.run(50)
    assert {s.applied_force_n for s in bad.states()} == {POWER_UP_FORCE_N}
    assert bad.board.robot.x_m > 0.0


@pytest.mark.parametrize("violate", [False, True])
def test_nothing_moves_before_enable(violate: bool) -> None:
    h = make(FaultKnobs(violations=V({"moves_while_inactive"}) if violate else V()))
    h.handshake()
    h.clear()
    h.run(200, _hold(10.0))
    states = h.states()
    assert len(states) == 200
    # Commands are seen (the host can measure the round trip with the motor off)...
    assert states[-1].cmd_seq == h.seq and states[-1].cmd_age_us == 1000
    moved = {s.encoder_count for s in states} != {0}
    if violate:  # ...and a firmware that renders them while inactive is caught by what it shows
        assert moved and states[-1].applied_force_n == 10.0
    else:
        assert not moved and all(s.applied_force_n == 0.0 for s in states)
        assert all(s.status & p.ST_ACTIVE == 0 for s in states)


def _arrival_us(h: VHost) -> int:
    return h.board.board_us(h.t)


@pytest.mark.parametrize(("period_us", "periods"), [(1000, 5), (2000, 3), (500, 7)])
def test_watchdog_trips_after_its_periods_and_cuts_at_once(period_us: int, periods: int) -> None:
    h = make()
    h.handshake()
    h.send(p.Configure(60.0, 2000.0, period_us, periods))
    assert h.last_ack() == p.Ack(p.T_CONFIGURE, p.ACK_OK, 0)
    assert h.enable().result == p.ACK_OK
    h.run(10, _hold(4.0))
    last_cmd_us = _arrival_us(h)
    h.force(4.0)
    h.clear()
    h.run(periods * period_us // 1000 + 5)
    states = h.states()
    i = next(i for i, s in enumerate(states) if s.status & p.ST_WATCHDOG)
    trip = states[i]
    assert periods * period_us < trip.time_us - last_cmd_us <= periods * period_us + 1000
    assert trip.applied_force_n == 0.0 and states[i - 1].applied_force_n == 4.0
    assert trip.status & p.ST_ACTIVE  # a cut, not a fault: the next command resumes...
    h.clear()
    h.run(3, _hold(4.0))
    assert [s.applied_force_n for s in h.states()] == [2.0, 4.0, 4.0]  # ...through the slew limit
    assert not h.states()[-1].status & p.ST_WATCHDOG


def test_a_firmware_without_watchdog_keeps_pushing() -> None:
    h = make(FaultKnobs(violations=V({"watchdog_disabled"})))
    h.handshake()
    h.enable()
    h.run(5, _hold(4.0))
    h.clear()
    h.run(100)
    assert all(s.applied_force_n == 4.0 for s in h.states())


@pytest.mark.parametrize("drift_ppm", [0.0, 50_000.0])
def test_slew_and_force_limits_hold_in_the_boards_own_time(drift_ppm: float) -> None:
    h = make(FaultKnobs(clock_drift_ppm=drift_ppm))
    h.handshake()
    h.enable()
    h.clear()
    h.run(25, _hold(40.0))
    states = h.states()
    # 2000 N/s × 1 ms of *board* time per tick, whatever the drift: 2 N a state, 20 to 40 N.
    assert [s.applied_force_n for s in states[:21]] == [2.0 * (i + 1) for i in range(20)] + [40.0]
    assert all(b.time_us - a.time_us == 1000 for a, b in itertools.pairwise(states))
    assert all(s.status & p.ST_SLEW_LIMITED for s in states[:19])
    assert not states[-1].status & p.ST_SLEW_LIMITED
    true_s = h.board.tick_time_s(h.k) - h.board.tick_time_s(h.k - 25)
    assert true_s == pytest.approx(0.025 / (1.0 + drift_ppm * 1e-6))
    h.clear()
    h.run(15, _hold(100.0))
    assert max(s.applied_force_n for s in h.states()) == 60.0
    assert h.states()[-1].status & p.ST_FORCE_CLIPPED
    # Lower limits by Configure (while inactive only).
    h.send(p.Configure(20.0, 500.0, 1000, 5))
    assert h.last_ack().result == p.ACK_BAD_STATE
    h.send(p.Disable(), p.Configure(20.0, 500.0, 1000, 5))
    assert h.last_ack().result == p.ACK_OK
    h.send(p.Configure(61.0, 500.0, 1000, 5))  # above the hardware's limit
    assert h.last_ack() == p.Ack(p.T_CONFIGURE, p.ACK_BAD_VALUE, 1)
    h.enable()
    h.clear()
    h.run(45, _hold(-100.0))
    forces = [s.applied_force_n for s in h.states()]
    assert forces[:3] == [-0.5, -1.0, -1.5] and min(forces) == -20.0


@pytest.mark.parametrize("rule", ["no_slew_limit", "no_force_limit"])
def test_a_firmware_that_forgets_a_limit_shows_it(rule: str) -> None:
    h = make(FaultKnobs(violations=V({rule})))
    h.handshake()
    h.send(p.Configure(10.0, 2000.0, 1000, 5))
    h.enable()
    h.clear()
    h.run(12, _hold(20.0))
    forces = [s.applied_force_n for s in h.states()]
    if rule == "no_slew_limit":
        assert forces[0] == 10.0  # at once, clipped to the limit
    else:
        assert forces[:2] == [2.0, 4.0] and forces[-1] == 20.0  # slewed, never clipped


PUSH = FaultKnobs(pushes=((0.100, 0.005, 160.0),))  # 160 N × gain 1.03 + 1.5 N > 150 N


@pytest.mark.parametrize("latched", [True, False])
def test_over_force_latches_until_an_explicit_clear(latched: bool) -> None:
    knobs = (
        PUSH if latched else FaultKnobs(pushes=PUSH.pushes, violations=V({"faults_not_latched"}))
    )
    h = make(knobs, x0_m=-0.25)  # far enough from the +x stop to coast to rest after the push
    h.handshake()
    h.enable()
    h.run(100, _hold(0.0))  # to t = 0.1 s: the push starts
    h.run(2, _hold(0.0))
    if not latched:
        h.run(500, _hold(0.0))
        assert h.states()[-1].faults == 0  # forgotten without a clear: what check must catch
        return
    assert h.states()[-1].faults == p.F_OVER_FORCE
    assert not h.states()[-1].status & p.ST_ACTIVE
    h.send(p.ClearFaults())  # the push is still on: the condition persists
    assert h.last_ack() == p.Ack(p.T_CLEAR_FAULTS, p.ACK_FAULT, p.F_OVER_FORCE)
    h.clear()
    h.run(500, _hold(5.0))
    assert all(s.faults == p.F_OVER_FORCE and s.applied_force_n == 0.0 for s in h.states())
    assert h.enable() == p.Ack(p.T_ENABLE, p.ACK_FAULT, p.F_OVER_FORCE)
    h.send(p.ClearFaults())
    assert h.last_ack() == p.Ack(p.T_CLEAR_FAULTS, p.ACK_OK, 0)
    assert h.enable().result == p.ACK_OK
    h.run(2)
    assert h.states()[-1].faults == 0 and h.states()[-1].status & p.ST_ACTIVE


def test_encoder_jump_latches_and_cuts_the_force() -> None:
    h = make(FaultKnobs(encoder_glitch=(0.050, 5000)))
    h.handshake()
    h.enable()
    h.run(60, _hold(1.0))
    s = h.states()[-1]
    assert s.faults == p.F_ENCODER_JUMP and s.applied_force_n == 0.0


def test_end_stop_is_a_fault_except_in_homing_mode() -> None:
    h = make()
    h.handshake()
    h.enable()
    h.run(600, _hold(10.0))
    last = h.states()[-1]
    assert last.faults == p.F_END_STOP and last.applied_force_n == 0.0
    assert any(s.status & p.ST_AT_MAX_STOP for s in h.states())
    h.send(p.ClearFaults())
    assert h.enable(p.EN_HOMING).result == p.ACK_OK
    h.clear()
    h.run(300, _hold(-30.0))  # homing toward −x, asking more than homing allows
    states = h.states()
    assert max(abs(s.applied_force_n) for s in states) == HOMING_FORCE_LIMIT_N
    assert states[-1].status & p.ST_AT_MIN_STOP and states[-1].faults == 0
    # Resting on the −x stop: the count there is the true travel's half (0.30 m) from power-up.
    cpm = h.board.config.true_counts_per_m
    assert states[-1].encoder_count == pytest.approx(-0.30 * cpm, abs=0.002 * cpm)


def test_home_sets_the_count_and_tare_zeroes_the_sensor() -> None:
    h = make()
    h.handshake()
    h.run(100)
    before = h.states()[-64:]
    mean = sum(s.handle_force_n for s in before) / len(before)
    assert mean == pytest.approx(h.board.config.sensor_offset_n, abs=0.05)
    h.send(p.Home(1000), p.Tare())
    assert [a.result for a in h.acks()[-2:]] == [p.ACK_OK, p.ACK_OK]
    h.clear()
    h.run(100)
    after = h.states()
    assert {s.encoder_count for s in after} == {1000}
    assert abs(sum(s.handle_force_n for s in after) / len(after)) < 0.03
    assert after[-1].status & p.ST_HOMED and after[-1].status & p.ST_TARED
    h.enable()
    h.send(p.Home(0))
    status_now = p.ST_CONFIGURED | p.ST_ACTIVE | p.ST_HOMED | p.ST_TARED
    assert h.last_ack() == p.Ack(p.T_HOME, p.ACK_BAD_STATE, status_now)


@pytest.mark.parametrize("violate", [False, True])
def test_unplug_zeroes_the_force_and_needs_a_new_handshake(violate: bool) -> None:
    knobs = FaultKnobs(
        unplugs=((0.100, 0.050),), violations=V({"keeps_force_on_unplug"}) if violate else V()
    )
    h = make(knobs)
    h.handshake()
    h.enable()
    h.run(99, _hold(5.0))
    assert h.board.firmware.applied_n == 5.0
    h.clear()
    h.run(100, _hold(5.0))  # 50 ms out, 50 ms back in: commands still come
    if violate:
        assert h.board.firmware.applied_n == 5.0
        return
    assert h.received == [] and h.board.firmware.applied_n == 0.0
    h.handshake()
    h.run(5, _hold(5.0))
    assert all(s.applied_force_n == 0.0 and not s.status & p.ST_ACTIVE for s in h.states())


def test_version_mismatch_is_refused_both_ways() -> None:
    h = make()
    h.send(p.Hello(9))
    info, ack = h.received
    assert isinstance(info, p.Info) and info.protocol_version == p.PROTOCOL_VERSION
    assert ack == p.Ack(p.T_HELLO, p.ACK_VERSION, p.PROTOCOL_VERSION)
    h.send(p.Enable())
    h.run(50, _hold(5.0))
    assert len(h.received) == 2 and h.board.robot.x_m == 0.0  # unconfigured: deaf and still

    old = make(FaultKnobs(violations=V({"wrong_protocol_version"})))
    old.send(p.Hello(p.PROTOCOL_VERSION))
    assert old.received[0].protocol_version == 2  # type: ignore[union-attr]


def test_bad_crc_board_sends_nothing_a_host_accepts() -> None:
    h = make(FaultKnobs(violations=V({"bad_crc"})))
    h.send(p.Hello(p.PROTOCOL_VERSION))
    h.run(100)
    assert h.received == [] and h.decoder.stats.bad_crc == 101


def test_a_stall_stops_the_states_and_delays_the_commands() -> None:
    h = make(FaultKnobs(stalls=((0.100, 0.050),)))
    h.handshake()
    h.run(98)
    h.clear()
    h.run(30)  # into the stall
    sent = h.force(0.0)
    h.run(40)
    states = h.states()
    steps = [b.time_us - a.time_us for a, b in itertools.pairwise(states)]
    assert sorted(set(steps)) == [1000, 51000] and steps.count(51000) == 1
    assert h.decoder.stats.state_gaps == 0  # a stall is not a loss: the sequence goes on
    first_after = states[steps.index(51000) + 1]
    assert first_after.cmd_seq == sent  # held during the stall, seen when it ended


def test_the_clock_drifts_as_configured() -> None:
    board = EmulatedBoard(BoardConfig(knobs=FaultKnobs(clock_drift_ppm=50_000.0)))
    h = VHost(board)
    h.handshake()
    board.advance(2.0)
    h._collect()
    states = h.states()
    assert len(states) == pytest.approx(2100, abs=1)  # 2 s of true time at a 5 % fast clock
    assert states[-1].time_us == pytest.approx(2.1e6, abs=1000)


def test_loss_and_corruption_rates_and_no_garbage_through() -> None:
    lossy = make(FaultKnobs(frame_loss_rate=0.1))
    lossy.handshake()
    lossy.run(3000)
    st = lossy.decoder.stats
    assert 0.07 < st.state_gaps / (st.state_gaps + len(lossy.states())) < 0.13

    noisy = make(FaultKnobs(corrupt_rate=0.01))
    while not any(isinstance(m, p.Info) for m in noisy.received):
        noisy.send(p.Hello(p.PROTOCOL_VERSION))  # a host repeats its Hello on a noisy line
        noisy.run(5)
    noisy.decoder.stats = p.DecoderStats()
    noisy.clear()
    noisy.run(3000)
    states = noisy.states()
    # 39-byte frames at 1 % a byte: about a third are hit, and every one is caught.
    assert 0.25 < noisy.decoder.stats.corrupt / 3000 < 0.40
    assert all(b.seq > a.seq for a, b in itertools.pairwise(states))
    assert all(s.applied_force_n == 0.0 and s.faults == 0 for s in states)


def test_deterministic_by_seed() -> None:
    def run(seed: int) -> bytes:
        knobs = FaultKnobs(corrupt_rate=0.01, frame_loss_rate=0.05)
        b = EmulatedBoard(BoardConfig(seed=seed, person=HEALTHY_NOMINAL, knobs=knobs))
        b.receive(0.0, p.Hello(1).encode())
        b.advance(0.5)
        return b.take_output()

    assert run(3) == run(3)
    assert run(3) != run(4)


def test_unknown_violation_is_refused_with_the_known_ones() -> None:
    with pytest.raises(ValueError, match="watchdog_disabled"):
        Firmware(violations=V({"no_watchdog"}))


# -- whatever the host sends, the firmware's safety invariants hold ------------------------------
OTHER_MSGS = st.one_of(
    st.builds(p.ForceCommand, st.integers(1, 2**32 - 1), st.floats(width=32)),  # NaN, inf too
    st.builds(p.Enable, st.sampled_from([0, p.EN_HOMING])),
    st.builds(p.Disable),
    st.builds(
        p.Configure,
        st.floats(-10.0, 80.0, width=32),
        st.floats(-10.0, 3000.0, width=32),
        st.integers(0, 200_000),
        st.integers(0, 255),
    ),
    st.builds(p.Home, st.integers(-(2**31), 2**31 - 1)),
    st.builds(p.Tare),
    st.builds(p.ClearFaults),
    st.builds(p.Hello, st.sampled_from([1, 1, 1, 2])),
)
_one_in = st.integers(0, 199)  # 0: now and then a fault's condition, else within range
SAMPLES = st.builds(
    lambda c, glitch, raw, big, lo, hi: Sample(
        c + (50_000 if glitch == 0 else 0), raw * (3 if big == 0 else 1), lo == 0, hi == 0
    ),
    st.integers(-200, 200),
    _one_in,
    st.integers(-15_000, 15_000),
    _one_in,
    _one_in,
    _one_in,
)
# A step: a force command (most ticks) and now and then another message, then a tick.
STEPS = st.tuples(
    st.one_of(st.none(), st.floats(-100.0, 100.0, width=32), st.floats(-100.0, 100.0, width=32)),
    st.one_of(st.just([]), st.just([]), st.lists(OTHER_MSGS, min_size=1, max_size=1)),
    SAMPLES,
)
# Mostly within range (so the motor gets to run), sometimes a fault's condition.
_rarely = st.sampled_from([False] * 15 + [True])
SAMPLES = st.builds(
    Sample,
    st.one_of(st.integers(-200, 200), st.integers(-200_000, 200_000)),
    st.one_of(st.integers(-20_000, 20_000), st.integers(-40_000, 40_000)),
    _rarely,
    _rarely,
)


@settings(max_examples=100)
@given(
    st.booleans(),
    st.lists(STEPS, min_size=10, max_size=80),
)
def test_no_host_input_breaks_the_safety_invariants(
    start_active: bool, script: list[tuple[float | None, list[p.HostMessage], Sample]]
) -> None:
    fw = Firmware()
    ident = fw.identity
    if start_active:
        fw.receive(p.Hello(p.PROTOCOL_VERSION), 0)
        fw.receive(p.Enable(), 0)
    prev = 0.0
    for k, (force_n, msgs, sample) in enumerate(script, start=1):
        if force_n is not None:
            fw.receive(p.ForceCommand(k, force_n), k * 1000 - 600)
        for m in msgs:
            fw.receive(m, k * 1000 - 500)
        active_before = fw.lifecycle is Lifecycle.ACTIVE
        force, state = fw.tick(k * 1000, sample)
        assert force == fw.applied_n
        assert abs(force) <= min(fw.force_limit_n, ident.force_limit_n)
        if fw.lifecycle is not Lifecycle.ACTIVE:
            assert force == 0.0  # inactive, unconfigured or faulted: nothing rendered
        elif force != 0.0:
            # Moving away from the previous force only through the slew limit (cuts go to 0).
            assert abs(force - prev) <= fw.slew_limit_n_per_s * 1e-3 + 1e-9
        assert (state is None) == (fw.lifecycle is Lifecycle.UNCONFIGURED)
        if state is not None:
            assert state.applied_force_n == pytest.approx(force, rel=1e-6, abs=1e-6)
            assert bool(state.status & p.ST_ACTIVE) == (fw.lifecycle is Lifecycle.ACTIVE)
        if fw.faults and active_before:
            assert fw.lifecycle is not Lifecycle.ACTIVE
        prev = force
