"""The per-tick pieces written out for the 1 kHz loop, against their plain forms."""

from __future__ import annotations

import io
import itertools
import math
from array import array

import numpy as np
import pytest

from devices.agent.device_spec import parse_device_spec
from devices.agent.loop_trial import partner_state
from devices.agent.sim_driver import SimDriver
from devices.agent.trial_log import TrialRecorder
from devices.agent.trial_setup import TrialSetup
from devices.interface import DeviceLimits
from devices.people.human import SimulatedHuman
from devices.people.population import sample_group
from devices.safety import Flag, RemoteFade, SafetyLayer, smoothstep
from devices.simulated_robot import SimulatedRobot
from devices.terminal import Terminal
from devices.trial_session import PersonOnRobot, Rig, TrialSession
from game.conditions import Condition
from game.params import WorldParams
from game.protocol import Start
from game.random_blocks import NormalBlock, UniformBlock
from game.state import TerminalState
from game.trajectory import make_trajectory
from game.trial_plan import TrialPlan


def test_remote_fade_is_the_smoothstep_of_a_clamped_ramp():
    fade = RemoteFade(stale_after_s=0.1, fade_s=0.25, dt_s=0.001)
    u = 0.0
    step = 0.001 / 0.25
    fade.mark_received(0.0)
    outs = 0
    live_before = False
    for k in range(1200):
        t = k * 0.001
        if k < 300 or 700 <= k < 900:
            fade.mark_received(t)
        live = t - fade.last_rx_s <= 0.1
        if not live and live_before:
            outs += 1
        u = min(1.0, u + step) if live else max(0.0, u - step)
        live_before = live
        assert fade.update(t) == smoothstep(u), k
    assert fade.fade_outs == outs == 2


def test_safety_flags_are_plain_ints_with_the_flag_bits():
    s = SafetyLayer(DeviceLimits(max_force_n=10.0), dt_s=0.001)
    s.filter(50.0)
    assert type(s.flags) is int
    assert Flag(s.flags) == Flag.CLIPPED | Flag.SLEWED
    s.link_lost()
    s.filter(0.0)
    assert Flag(s.flags) & Flag.LINK_LOST
    s.stop()
    assert s.flags & Flag.STOPPED and s.filter(5.0) == 0.0


def test_the_link_fade_reaches_exactly_zero_and_comes_back_to_exactly_full():
    s = SafetyLayer(DeviceLimits(max_force_rate_n_per_s=1e9), dt_s=0.001, link_fade_s=0.08)
    assert s.filter(8.0) == 8.0
    s.link_lost()
    out = [s.filter(8.0) for _ in range(100)]
    assert out[-1] == 0.0 and all(b <= a for a, b in itertools.pairwise(out))
    s.link_restored()
    back = [s.filter(8.0) for _ in range(100)]
    assert back[-1] == 8.0


def test_recorder_rows_come_back_as_the_documented_columns():
    rec = TrialRecorder(2, {"room": "R", "trial": 3})
    rows = []
    rng = np.random.default_rng(1)
    for k in range(50):
        v = [float(x) for x in rng.normal(size=8)]
        row = (*v, k % 2 == 0, k > 40, (k * 7) % 64, [float(k), 0.5], [0.01 * k, -0.2])
        rec.add(*row)  # type: ignore[arg-type]
        rows.append(row)
    assert len(rec) == 50
    a = rec.arrays()
    names = ["t_game_s", "t_server_s", "lateness_s", "command_n", "handle_force_n", "x_m",
             "v_m_s", "box_x_m"]  # fmt: skip
    for i, name in enumerate(names):
        assert a[name].dtype == np.float64 and a[name].tolist() == [r[i] for r in rows]
    assert a["link_ok"].dtype == np.uint8 and a["link_ok"].tolist() == [int(r[8]) for r in rows]
    assert a["stopped"].dtype == np.uint8 and a["stopped"].tolist() == [int(r[9]) for r in rows]
    assert a["flags"].dtype == np.int32 and a["flags"].tolist() == [r[10] for r in rows]
    assert a["copy_weight"].shape == (50, 2)
    assert a["copy_weight"].tolist() == [r[11] for r in rows]
    assert a["copy_x_m"].shape == (50, 2) and a["copy_x_m"].tolist() == [r[12] for r in rows]
    assert str(a["room"]) == "R" and int(a["trial"]) == 3
    assert a["rx"].shape == (0, 4)  # no partner packet taken yet
    rec.received(-0.004, 2, 17, -0.0047)  # in the countdown, too
    rec.received(0.031, 0, 18, 0.012)  # judged when it left the socket, before a stall
    assert rec.arrays()["rx"].tolist() == [[-0.004, 2.0, 17.0, -0.0047], [0.031, 0.0, 18.0, 0.012]]
    # What np.savez writes and np.load reads back, without pickles.
    buf = io.BytesIO()
    np.savez(buf, **a)  # type: ignore[arg-type]
    buf.seek(0)
    loaded = np.load(buf)
    assert loaded["flags"].tolist() == a["flags"].tolist()


def test_a_solo_recorder_has_an_empty_weight_column_and_an_empty_one_has_no_rows():
    rec = TrialRecorder(0, {})
    assert len(rec) == 0 and rec.arrays()["t_game_s"].shape == (0,)
    rec.add(0.0, 1.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, True, False, 0, [], [])
    a = rec.arrays()
    assert a["copy_weight"].shape == (1, 0) and a["copy_x_m"].shape == (1, 0)
    assert a["t_server_s"].tolist() == [1.0]


def test_a_recorder_row_holds_the_doubles_a_list_of_its_values_would():
    # The row is packed with struct; array.fromlist of the same values is the plain form.
    rec = TrialRecorder(2, {})
    plain = array("d")
    rng = np.random.default_rng(7)
    odd = [-0.0, math.inf, -math.inf, math.nan, 5e-324, 1e308]  # zero's sign, subnormal, ...
    for k in range(40):
        v = [float(x) for x in rng.normal(size=8)]
        v[k % 8] = odd[k % len(odd)]
        cw, cx = [float(k), 0.5], [-0.01 * k, float(rng.normal())]
        row = (*v, k % 2 == 0, k > 30, (k * 5) % 64)
        rec.add(*row, cw, cx)  # type: ignore[arg-type]
        plain.fromlist([*row, *cw, *cx])
    assert rec._rows.tobytes() == plain.tobytes()


@pytest.mark.parametrize("kind", ["multisine", "strokes"])
def test_a_targets_position_and_velocity_in_one_call_are_its_two_calls_bit_for_bit(kind):
    target = make_trajectory(kind, seed=11, duration_s=25.0)
    times = [-0.5, 0.0, *np.linspace(-0.01, 30.0, 20_011).tolist()]
    for t in times:
        assert target.position_velocity(t) == (target.position(t), target.velocity(t)), t  # type: ignore[attr-defined]


def test_a_person_follows_a_target_without_the_combined_call_exactly_as_with_it():
    target = make_trajectory("multisine", seed=3, duration_s=10.0)

    class TwoCalls:  # only the TargetLike protocol: position and velocity
        def position(self, t_s: float) -> float:
            return target.position(t_s)

        def velocity(self, t_s: float) -> float:
            return target.velocity(t_s)

    people = sample_group(5, size=2)
    for person in people:
        a = SimulatedHuman(person, 9, target)
        b = SimulatedHuman(person, 9, TwoCalls())
        x = v = 0.0
        for k in range(3000):
            t = k * 1e-3
            fa = a.step(t, x, v, 0.9 * x)
            assert fa == b.step(t, x, v, 0.9 * x), k
            v += fa * 1e-3
            x += v * 1e-3


@pytest.mark.parametrize("block", [1, 3, 4096])
def test_number_blocks_serve_the_generators_own_sequence_across_block_ends(block):
    normals = NormalBlock(np.random.default_rng(4), block)
    uniforms = UniformBlock(np.random.default_rng(4), block)
    n = 2 * block + 5
    want_n = np.random.default_rng(4).standard_normal(((n + block - 1) // block) * block)
    want_u = np.random.default_rng(4).random(((n + block - 1) // block) * block)
    # Drawn a block at a time, each block when the last one is used up.
    assert [normals.next() for _ in range(n)] == want_n[:n].tolist()
    assert [uniforms.next() for _ in range(n)] == want_u[:n].tolist()


def test_a_block_is_drawn_only_when_its_first_number_is_asked_for():
    rng = np.random.default_rng(8)
    normals = NormalBlock(rng, 16)
    # The generator is shared (the robot draws its friction error from it first): nothing may
    # be taken from it before the first number.
    first = float(np.random.default_rng(8).standard_normal())
    assert float(rng.standard_normal()) == first
    assert normals.next() == np.random.default_rng(8).standard_normal(17)[1]


def test_the_sim_driver_moves_the_person_and_robot_as_the_headless_plant_does():
    spec = parse_device_spec("sim:seed=4,member=1,group=3")
    start = Start(
        trial=2, t0=0.0, seconds=3.0, condition="haptic", users=3, slot=1, resistance_n=10.0,
        predictor="cvmp", trajectory="multisine", trajectory_seed=5, x0=0.01,
    )  # fmt: skip
    plan = TrialPlan.from_start(start)
    driver, twin = SimDriver(spec), SimDriver(spec)
    setup = TrialSetup(2, 1, 0.01, plan, plan.target())
    robot = driver.prepare(setup)
    twin.prepare(setup)
    assert twin.robot is not None and twin.human is not None
    plant = PersonOnRobot(twin.robot, twin.human)
    for k in range(2000):
        t = k * 1e-3
        force = 3.0 * math.sin(7.0 * t)
        robot.command_force(force)
        twin.robot.command_force(force)
        driver.advance(t, 0.02 * math.cos(t))
        plant.advance(t, 0.02 * math.cos(t))
        assert robot.read() == twin.robot.read(), k


def test_a_one_terminal_session_steps_as_the_general_loop_does():
    # TrialSession.step's path for one terminal without links against the order written out:
    # the terminal steps, then its plant moves with the box just stepped; published every T_net.
    world = WorldParams()
    target = make_trajectory("multisine", seed=2, duration_s=5.0)
    person = sample_group(3, size=1)[0]

    def rig() -> tuple[Terminal, PersonOnRobot]:
        robot = SimulatedRobot(5, hand_mass_kg=person.hand_mass_kg)
        term = Terminal(0, 1, robot, world, Condition.SOLO, "cvmp", target=target)
        return term, PersonOnRobot(robot, SimulatedHuman(person, 6, target))

    term, plant = rig()
    session = TrialSession.of(Rig([term], [plant]))
    twin, twin_plant = rig()
    for k in range(1500):
        t = k * 1e-3
        got = session.step(t)
        want = twin.step(t)
        twin_plant.advance(t, twin.world.x_m)
        assert got == [want], k
        assert (k % 10 == 0) == (want is not None), k
        assert term.device.read() == twin.device.read() and term.world.x_m == twin.world.x_m


def test_partner_and_published_states_are_the_namedtuples_their_fields_make():
    # Both are built with tuple.__new__ (no NamedTuple __new__ call): every field, in order.
    msg = ("partner", 2, 17, 1000.25, 0.01, -0.2, 0.012, -0.19, 3.5, 16, 0.75, None)
    got = partner_state(msg, 990.0)  # type: ignore[arg-type]
    want = TerminalState(sender=2, seq=17, t_sent_s=1000.25 - 990.0, proxy_x_m=0.01,
                         proxy_v_m_s=-0.2, box_x_m=0.012, box_v_m_s=-0.19, handle_force_n=3.5,
                         flags=16, energy_in_j=0.75)  # fmt: skip
    assert type(got) is TerminalState and got == want and len(got) == len(TerminalState._fields)
    robot = SimulatedRobot(3)
    term = Terminal(1, 2, robot, WorldParams(), Condition.HAPTIC, "cvmp")
    state = term.step(0.0)
    assert state is not None and type(state) is TerminalState
    r = term.last_reading
    assert state == TerminalState(
        sender=1, seq=1, t_sent_s=0.0, proxy_x_m=r.position_m, proxy_v_m_s=r.velocity_m_s,
        box_x_m=term.world.x_m, box_v_m_s=term.world.v_m_s, handle_force_n=r.handle_force_n,
        flags=term.safety.flags, energy_in_j=term.hand.reported_j,
    )  # fmt: skip
