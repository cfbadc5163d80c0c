"""The ILMP's MLP step made outside the 1 kHz loop (devices.agent.partner_plans): the loop that
follows plans renders the same forces as one that observes the packets itself, and never runs
the MLP."""

from __future__ import annotations

import asyncio
import dataclasses
import math
import random
from typing import Any

import numpy as np
import pytest

from devices.agent import messages as m
from devices.agent.config import AgentConfig
from devices.agent.device_spec import DeviceSpec
from devices.agent.haptic_loop import HapticLoop
from devices.agent.loop_trial import start_from_wire
from devices.agent.network import NetworkAgent
from devices.agent.partner_plans import PartnerPlans
from devices.agent.sim_driver import SimDriver
from game import protocol
from game.state import TerminalState
from game.trial_plan import TrialPlan
from haptinet.replay import STALE_AFTER_S, replay_copy
from predictors.base import Channel
from predictors.ilmp import ILMPredictor, TrajectoryWindow
from predictors.registry import make_predictor
from tests.devices.agent.fake_server import ScriptedFrames

MS = 0.001


def _start(users: int = 3, slot: int = 0, predictor: str = "ilmp", t0: float = 20.005) -> Any:
    return protocol.Start(
        trial=1, t0=t0, seconds=3.0, condition="haptic", users=users, slot=slot,
        resistance_n=10.0, predictor=predictor, trajectory="multisine", trajectory_seed=3, x0=0.0,
    )  # fmt: skip


def _packets(start: Any, n: int, sender: int = 1, seed: int = 5) -> list[tuple[float, Any]]:
    """(game time received, packet on game time): a partner near the target, 30-ms old, with a
    lost packet and a reordered pair in the stream."""
    target = TrialPlan.from_start(start).target()
    rng = random.Random(seed)
    out: list[tuple[float, Any]] = []
    for k in range(1, n + 1):
        if k == 17:
            continue  # lost
        g = 0.01 * k
        x = target.position(g) + 0.002 * math.sin(3.0 * g) + rng.gauss(0.0, 1e-4)
        v = target.velocity(g)
        out.append((g + 0.030, TerminalState(sender, k, g, x, v, x - 0.001, v, 2.0 + g, 0)))
    if n > 30:
        out[25], out[26] = out[26], out[25]  # reordered: the older one comes second
    return out


def _ilmp(channel: Channel, start: Any) -> ILMPredictor:
    window = TrajectoryWindow(TrialPlan.from_start(start).target())
    p = make_predictor("ilmp", channel, target=window)
    assert isinstance(p, ILMPredictor)
    return p


@pytest.mark.parametrize("channel", [Channel.PROXY, Channel.BOX])
def test_a_predictor_following_plans_reads_what_the_planner_reads(channel: Channel) -> None:
    start = _start()
    observer, planner, follower = (_ilmp(channel, start) for _ in range(3))
    ticks = 0
    for t_rx, pkt in _packets(start, 60):
        observer.observe(pkt, t_rx)
        plan = planner.plan(pkt, t_rx)
        if plan is not None:
            follower.apply(plan)
        for j in range(10):
            t = t_rx + j * MS
            assert follower.predict(t) == observer.predict(t) == planner.predict(t)
            ticks += 1
    assert ticks > 500 and follower.predictions == 0 and observer.predictions > 30
    # An older plan (a reordered packet's) never moves the follower back.
    before = follower.predict(1.0)
    old = _ilmp(channel, start)
    for t_rx, pkt in _packets(start, 20):
        stale = old.plan(pkt, t_rx)
        assert stale is not None
        follower.apply(stale)
    assert follower.predict(1.0) == before


def test_a_replay_given_the_judged_receive_times_renders_a_follower_s_copy_after_a_stall() -> None:
    """The network process plans each packet when it leaves the socket; a 20-ms stall of the
    loop hands the packets read meanwhile over together, later. The guard's trust depends on
    the age it judged, so only a replay told those times (the trial log's rx) is exact."""
    start = _start()
    # A partner jerking the handle (the packets' velocity off by 1 m/s): the guard trips.
    stream = [
        (t, p._replace(proxy_v_m_s=p.proxy_v_m_s + 1.0) if 50 <= p.seq < 56 else p)
        for t, p in _packets(start, 150)
    ]
    packets = [p for _, p in stream]
    judged = [t for t, _ in stream]
    handed = [0.57 if 0.55 <= t < 0.57 else t for t in judged]  # the stall
    ticks = np.arange(1700) * MS
    planner, follower = _ilmp(Channel.PROXY, start), _ilmp(Channel.PROXY, start)
    live = np.full(len(ticks), np.nan)
    order = sorted(range(len(packets)), key=lambda k: handed[k])
    k, last = 0, -math.inf
    for n, t in enumerate(ticks.tolist()):
        while k < len(order) and handed[order[k]] <= t + 1e-9:
            plan = planner.plan(packets[order[k]], judged[order[k]])
            if plan is not None:
                assert plan.t_rx_s == judged[order[k]]  # what the loop logs
                follower.apply(plan)
            last, k = t, k + 1
        p = follower.predict(t)
        if t - last <= STALE_AFTER_S and p is not None:
            live[n] = p[0]
    assert planner.fallbacks > 0
    told = replay_copy(packets, handed, _ilmp(Channel.PROXY, start), ticks, judged_s=judged)
    np.testing.assert_array_equal(told, live)
    untold = replay_copy(packets, handed, _ilmp(Channel.PROXY, start), ticks)
    assert np.sum(~np.isclose(untold, live, rtol=0.0, atol=1e-12, equal_nan=True)) > 0


def _runs(p: object) -> int:
    """How many times the predictor's MLP ran."""
    assert isinstance(p, ILMPredictor)
    return p.predictions


def _wire(start: Any) -> m.StartWire:
    return (m.START, *(getattr(start, f.name) for f in dataclasses.fields(start)))  # type: ignore[return-value]


def _loop(start: Any) -> tuple[HapticLoop, list[m.Msg]]:
    out: list[m.Msg] = []
    driver = SimDriver(DeviceSpec(seed=3, member=0, group=start.users))
    core = HapticLoop(driver, out.append)
    core.handle((m.WELCOME, "plans", start.slot, start.users), 20.0)
    core.handle((m.OFFSET, 0.0), 20.0)
    core.handle((m.LINK, True), 20.0)
    core.handle(_wire(start), 20.0)
    return core, out


def test_a_loop_that_follows_plans_renders_what_a_loop_that_observes_renders() -> None:
    start = _start(t0=20.005)
    planned, planned_out = _loop(start)
    itself, itself_out = _loop(start)
    planners = PartnerPlans(start_from_wire(_wire(start)))
    streams = {j: _packets(start, 150, sender=j, seed=j) for j in (1, 2)}
    arrivals: dict[int, list[Any]] = {}
    for stream in streams.values():
        for g_rx, pkt in stream:
            k = round((g_rx + start.t0 - 20.0) / MS)
            arrivals.setdefault(k, []).append(pkt)
    forces_planned: list[float] = []
    forces_itself: list[float] = []
    for k in range(1, 1700):
        t = 20.0 + k * MS
        for pkt in arrivals.get(k, []):
            wire = pkt._replace(t_sent_s=pkt.t_sent_s + start.t0)  # on the server clock
            # Received at the tick it is handed over: the planner's age is the loop's.
            plans = planners.plans(wire, t, 0.0)
            planned.handle((m.PARTNER, *wire, plans), t)
            itself.handle((m.PARTNER, *wire, None), t)
        planned.tick(t, 0.0)
        itself.tick(t, 0.0)
        for core, forces in ((planned, forces_planned), (itself, forces_itself)):
            term = core.terminal
            forces.append(term.last_command_n if term is not None else math.nan)
    assert planned_out == itself_out  # every published state, bit for bit
    assert forces_planned == forces_itself
    assert max(abs(f) for f in forces_planned) > 0.5  # the partners do pull on this terminal
    term = planned.terminal
    assert term is not None and itself.terminal is not None
    ran_here = [_runs(p) for p in (*term.proxy_predictors, *term.box_predictors)]
    ran_there = [
        _runs(p) for p in (*itself.terminal.proxy_predictors, *itself.terminal.box_predictors)
    ]
    assert ran_here == [0, 0, 0, 0]  # the MLP never ran in the planned loop
    assert min(ran_there) > 100
    assert planners.planned > 250


def test_planners_are_made_for_ilmp_rooms_with_partners_only() -> None:
    assert PartnerPlans.wanted(_start(predictor="ilmp"))
    assert PartnerPlans.wanted(_start(predictor=" ILMP "))
    assert not PartnerPlans.wanted(_start(predictor="cvmp"))
    assert not PartnerPlans.wanted(_start(users=1, predictor="ilmp"))
    plans = PartnerPlans(_start(slot=1))
    own_echo = TerminalState(1, 1, 20.1, 0.0, 0.0, 0.0, 0.0, 0.0, 0)
    stranger = own_echo._replace(sender=7)
    assert plans.plans(own_echo, 20.2, 0.0) is None
    assert plans.plans(stranger, 20.2, 0.0) is None
    first = own_echo._replace(sender=2)
    assert plans.plans(first, 20.2, 0.0) is not None
    assert plans.plans(first, 20.21, 0.0) is None  # a duplicate
    assert (plans.planned, plans.unplanned) == (1, 3)
    assert plans.same_trial(_start(slot=1)) and not plans.same_trial(_start(slot=1, t0=25.0))


def test_the_network_process_plans_each_partner_packet_of_an_ilmp_trial() -> None:
    import multiprocessing

    rx, tx = multiprocessing.get_context("fork").Pipe(duplex=False)
    agent = NetworkAgent(AgentConfig(token="t", quiet=True), tx, status=lambda _t: None)
    start = _start(slot=1)
    stream = _packets(start, 34, sender=2)
    frames = [protocol.encode(start)]
    for _g, pkt in stream:
        frames.append(protocol.encode(protocol.Partner(
            slot=2, seq=pkt.seq, t=pkt.t_sent_s + start.t0, x=pkt.proxy_x_m, v=pkt.proxy_v_m_s,
            bx=pkt.box_x_m, bv=pkt.box_v_m_s, f=pkt.handle_force_n, flags=0, ts=0.0,
        )))  # fmt: skip
    echo = protocol.Partner(slot=1, seq=1, t=20.5, x=0, v=0, bx=0, bv=0, f=0, flags=0, ts=0)
    frames.append(protocol.encode(echo))
    frames.append(protocol.encode(protocol.End(trial=1, reason="complete")))
    late = protocol.Partner(slot=2, seq=99, t=21.5, x=0, v=0, bx=0, bv=0, f=0, flags=0, ts=0)
    frames.append(protocol.encode(late))
    n_frames = len(frames)
    ws: Any = ScriptedFrames(frames)
    with pytest.raises(OSError, match="no more frames"):
        asyncio.run(agent._receiver(ws))
    got = [rx.recv() for _ in range(n_frames)]
    partners = [x for x in got if x[0] == m.PARTNER]
    assert len(partners) == len(stream) + 2
    # Not synced yet (no welcome): the age at receipt is taken as 0, so the reference plans each
    # packet as received when it was sent.
    ref = (_ilmp(Channel.PROXY, start), _ilmp(Channel.BOX, start))
    for (_g, pkt), msg in zip(stream, partners, strict=False):
        on_game_time = pkt._replace(t_sent_s=(pkt.t_sent_s + start.t0) - start.t0)  # as it came
        want = tuple(r.plan(on_game_time, on_game_time.t_sent_s) for r in ref)
        if None in want:
            assert msg[m.PARTNER_PLANS_AT] is None  # the reordered older packet: nothing to follow
        else:
            assert msg[m.PARTNER_PLANS_AT] == tuple(tuple(w) for w in want if w is not None)
    assert any(
        msg[m.PARTNER_PLANS_AT] is not None and msg[m.PARTNER_PLANS_AT][0][3] for msg in partners
    )  # a full rollout
    assert partners[-2][m.PARTNER_PLANS_AT] is None  # own echo
    assert partners[-1][m.PARTNER_PLANS_AT] is None  # after the trial's end: no planners
    rx.close()
    tx.close()
