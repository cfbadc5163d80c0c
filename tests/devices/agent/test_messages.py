"""The pipe's vocabulary (``devices.agent.messages``): each message built by keyword reaches its
receiver field by field, and the pipe still carries the plain tuples it always carried."""

from __future__ import annotations

import asyncio
import multiprocessing
import os
import pickle
import typing
from dataclasses import fields
from multiprocessing.connection import Connection
from typing import Any

import orjson
import pytest

from devices.agent import messages as m
from devices.agent.config import AgentConfig
from devices.agent.device_spec import DeviceSpec
from devices.agent.haptic_loop import HapticLoop
from devices.agent.loop_process import _PipeOut
from devices.agent.network import NetworkAgent
from devices.agent.sim_driver import SimDriver
from game import protocol
from tests.devices.agent.fake_server import ScriptedFrames

TO_LOOP = (m.Hb, m.Welcome, m.Offset, m.Link, m.Start, m.Partner, m.End, m.Stop, m.Quit)
FROM_LOOP = (m.Ready, m.State, m.Stopped, m.Report, m.Ended, m.Summary, m.Status, m.Hardware)


def _tag(cls: type) -> str:
    (tag,) = typing.get_args(typing.get_type_hints(cls)["tag"])
    assert isinstance(tag, str)
    return tag


def test_every_message_is_tagged_first_with_its_own_constant_and_the_unions_hold_them_all() -> None:
    tags = {
        "hb": m.HB, "welcome": m.WELCOME, "offset": m.OFFSET, "link": m.LINK, "start": m.START,
        "partner": m.PARTNER, "end": m.END, "stop": m.STOP, "quit": m.QUIT, "ready": m.READY,
        "state": m.STATE, "stopped": m.STOPPED, "report": m.REPORT, "ended": m.ENDED,
        "summary": m.SUMMARY, "status": m.STATUS, "hardware": m.HARDWARE,
    }  # fmt: skip
    assert all(name == value for name, value in tags.items())
    seen = [_tag(cls) for cls in (*TO_LOOP, *FROM_LOOP)]
    assert sorted(seen) == sorted(tags)  # one class per tag, none twice
    for cls in (*TO_LOOP, *FROM_LOOP):
        assert cls._fields[0] == "tag"
    assert set(typing.get_args(m.ToLoop)) == set(TO_LOOP)
    assert set(typing.get_args(m.FromLoop)) == set(FROM_LOOP)


def test_each_shape_a_receiver_is_typed_with_is_its_classs_fields() -> None:
    def shape(cls: type) -> tuple[object, ...]:
        hints = typing.get_type_hints(cls)
        return tuple(hints[name] for name in cls._fields)  # type: ignore[attr-defined]

    for union, classes in ((m.ToLoopWire, TO_LOOP), (m.FromLoopWire, FROM_LOOP)):
        wires = [typing.get_args(w) for w in typing.get_args(union)]
        assert sorted(map(repr, wires)) == sorted(repr(shape(cls)) for cls in classes)
    assert typing.get_args(m.PartnerWire) == shape(m.Partner)
    assert typing.get_args(m.StartWire) == shape(m.Start)
    assert typing.get_args(m.SummaryWire) == shape(m.Summary)


def test_messages_that_carry_a_wire_message_keep_its_field_order() -> None:
    # The loop rebuilds game.protocol.Start from m.Start, and bench/loop_tick.py (which also runs
    # against older trees) sends a start as the protocol's fields in order.
    assert m.Start._fields[1:] == tuple(f.name for f in fields(protocol.Start))
    # The partner message: the protocol's fields without the server's receive time, then the
    # plans the network process made for it (devices.agent.partner_plans).
    partner = tuple(f.name for f in fields(protocol.Partner))
    assert m.Partner._fields[1:-1] == tuple(n for n in partner if n != "ts")
    assert m.Partner._fields[-1] == "plans"
    assert m.Partner._fields.index("plans") == m.PARTNER_PLANS_AT
    assert m.State._fields[1:] == tuple(f.name for f in fields(protocol.State))
    report = tuple(f.name for f in fields(protocol.Report))
    assert m.Report._fields[1:] == tuple(n for n in report if n != "rtt_ms")


def _pipe() -> tuple[Connection, Connection]:
    rx, tx = multiprocessing.get_context("spawn").Pipe(duplex=False)
    return rx, tx


def test_the_loop_sends_plain_tuples_the_same_bytes_as_before() -> None:
    rx, tx = _pipe()
    out = _PipeOut(tx)
    msg = m.State(m.STATE, seq=7, t=1000.5, x=0.1, v=-0.2, bx=0.05, bv=0.0, f=1.25, flags=4, e=0.5)
    out(msg)
    got = rx.recv()
    assert type(got) is tuple
    assert got == ("state", 7, 1000.5, 0.1, -0.2, 0.05, 0.0, 1.25, 4, 0.5)
    # What went through the pipe is what the hand-written tuple pickles to.
    handmade = ("state", 7, 1000.5, 0.1, -0.2, 0.05, 0.0, 1.25, 4, 0.5)
    assert pickle.dumps(tuple(msg)) == pickle.dumps(handmade)
    assert len(pickle.dumps(tuple(msg))) < len(pickle.dumps(msg))  # a NamedTuple names its class
    rx.close()
    tx.close()


def test_the_loops_frames_are_the_bytes_connection_send_writes() -> None:
    # _PipeOut pickles and frames a message itself: the bytes must be Connection.send's, so
    # that the network process's recv reads them (here: every message kind, and a long one).
    msgs = [
        m.Ready(m.READY, pid=41),
        m.State(m.STATE, seq=7, t=1000.5, x=0.1, v=-0.2, bx=0.05, bv=0.0, f=1.25, flags=4, e=0.5),
        m.Stopped(m.STOPPED, t=3.25),
        m.Report(m.REPORT, 0.1, 0.5, 2.0, 3, -1.0, 16, True),
        m.Ended(m.ENDED, trial=2, reason="complete"),
        m.Summary(m.SUMMARY, 0.1, 0.2, 3.0, 60_000, 4, 1, 2, "real-time: SCHED_FIFO 80"),
        m.Status(m.STATUS, "ü" * 20_000, warning=True),
        m.Hardware(m.HARDWARE, "haptinet-1d", "SN7", "1.2.0", "2026-01-01"),
    ]
    rx, tx = _pipe()
    ref_rx, ref_tx = _pipe()
    out = _PipeOut(tx)
    for msg in msgs:
        out(msg)
        ref_tx.send(tuple(msg))
        frame, ref = b"", b""
        while len(ref) < 4 or len(ref) < 4 + int.from_bytes(ref[:4], "big"):
            ref += os.read(ref_rx.fileno(), 1 << 16)
        while len(frame) < len(ref):
            frame += os.read(rx.fileno(), 1 << 16)
        assert frame == ref, msg[0]
    out(msgs[1])
    assert rx.recv() == tuple(msgs[1]) and out.dropped == 0 and not out.broken
    tx.close()
    out(msgs[1])  # a closed pipe: nothing written, the sender is broken from now on
    assert out.broken
    for c in (rx, ref_rx, ref_tx):
        c.close()


def off_the_pipe(msg: tuple[Any, ...]) -> Any:
    """A message as a receiver gets it: the plain tuple the sender's pipe carried."""
    return tuple(msg)


def _agent(conn: Connection) -> NetworkAgent:
    return NetworkAgent(AgentConfig(token="t", quiet=True), conn, status=lambda _t: None)


def test_the_network_process_sends_plain_tuples_to_the_loop() -> None:
    rx, tx = _pipe()
    agent = _agent(tx)
    agent._welcome(
        protocol.Welcome(protocol=1, room="R1", role="terminal", slot=2, users=3, t=5000.0), t3=10.0
    )
    got = [rx.recv() for _ in range(3)]
    assert all(type(x) is tuple for x in got)
    assert got == [("welcome", "R1", 2, 3), ("offset", 4990.0), ("link", True)]
    rx.close()
    tx.close()


def test_the_network_process_passes_the_servers_messages_on_field_by_field() -> None:
    rx, tx = _pipe()
    agent = _agent(tx)
    start = protocol.Start(
        trial=4, t0=110.5, seconds=3.0, condition="haptic", users=3, slot=1, resistance_n=20.0,
        predictor="nmp", trajectory="strokes", trajectory_seed=11, x0=0.01, channel="passivity",
        deadband=True,
    )  # fmt: skip
    partner = protocol.Partner(
        slot=2, seq=17, t=110.75, x=0.2, v=0.3, bx=0.4, bv=0.5, f=0.6, flags=16, ts=110.8, e=0.125
    )
    frames = [protocol.encode(x) for x in (start, partner)]
    frames += [protocol.encode(protocol.Stop(reason="therapist"))]
    frames += [protocol.encode(protocol.End(trial=4, reason="aborted"))]
    ws: Any = ScriptedFrames(frames)
    with pytest.raises(OSError, match="no more frames"):
        asyncio.run(agent._receiver(ws))
    got = [rx.recv() for _ in range(4)]
    assert all(type(x) is tuple for x in got)
    assert got == [
        (
            "start",
            4,
            110.5,
            3.0,
            "haptic",
            3,
            1,
            20.0,
            "nmp",
            "strokes",
            11,
            0.01,
            "passivity",
            True,
        ),
        ("partner", 2, 17, 110.75, 0.2, 0.3, 0.4, 0.5, 0.6, 16, 0.125, None),  # NMP: no plans
        ("stop", "therapist"),
        ("end", 4, "aborted"),
    ]
    rx.close()
    tx.close()


def test_the_network_process_reads_each_field_of_the_loops_messages() -> None:
    rx, tx = _pipe()
    agent = _agent(tx)
    frames: asyncio.Queue[bytes] = asyncio.Queue()
    agent._out = frames
    agent._slot = 2
    state = m.State(
        m.STATE, seq=99, t=1000.5, x=0.1, v=-0.2, bx=0.05, bv=0.01, f=1.25, flags=4, e=0.75
    )
    agent._from_loop(off_the_pipe(state))  # as it comes off the pipe
    sent = protocol.decode(frames.get_nowait())
    assert sent == protocol.State(
        seq=1, t=1000.5, x=0.1, v=-0.2, bx=0.05, bv=0.01, f=1.25, flags=4, e=0.75
    )
    # On a version-1 link the same state goes without the energy (a version-1 server would
    # refuse the field).
    agent._version = 1
    agent._from_loop(off_the_pipe(state))
    raw = frames.get_nowait()
    assert b'"e"' not in raw
    assert protocol.decode(raw, version=1) == protocol.State(
        seq=2, t=1000.5, x=0.1, v=-0.2, bx=0.05, bv=0.01, f=1.25, flags=4
    )
    report = m.Report(
        m.REPORT, loop_p50_ms=0.1, loop_p99_ms=0.2, loop_max_ms=0.3, late_ticks=5,
        link_delay_ms=30.0, flags=8, enabled=True,
    )  # fmt: skip
    agent._from_loop(off_the_pipe(report))
    got = orjson.loads(frames.get_nowait())
    assert got == {
        "type": "report", "loop_p50_ms": 0.1, "loop_p99_ms": 0.2, "loop_max_ms": 0.3,
        "late_ticks": 5, "link_delay_ms": 30.0, "rtt_ms": -1.0, "flags": 8, "enabled": True,
    }  # fmt: skip
    agent._from_loop(off_the_pipe(m.Stopped(m.STOPPED, t=1234.5)))
    assert orjson.loads(frames.get_nowait()) == {"type": "stopped", "t": 1234.5}
    hw = m.Hardware(
        m.HARDWARE, device_id="haptinet-linear-v1", serial_number="42", firmware="1.2.0",
        calibrated="2026-12-15",
    )  # fmt: skip
    agent._from_loop(off_the_pipe(hw))
    assert orjson.loads(frames.get_nowait()) == {
        "type": "hardware", "device_id": "haptinet-linear-v1", "serial_number": "42",
        "firmware": "1.2.0", "calibrated": "2026-12-15",
    }  # fmt: skip
    said: list[tuple[str, str]] = []
    agent._status = lambda text: said.append(("status", text))
    agent._error = lambda text: said.append(("error", text))
    agent._from_loop(off_the_pipe(m.Status(m.STATUS, text="hi", warning=True)))
    agent._from_loop(off_the_pipe(m.Status(m.STATUS, text="ok", warning=False)))
    assert said == [("error", "hi"), ("status", "ok")]
    agent._from_loop(off_the_pipe(m.Ready(m.READY, pid=4321)))
    assert agent.loop_pid == 4321
    summary = m.Summary(
        m.SUMMARY, p50_ms=0.01, p99_ms=0.02, max_ms=0.5, ticks=1000, late_ticks=3, overruns=1,
        skipped_ticks=2, realtime="real-time: off",
    )  # fmt: skip
    agent._from_loop(off_the_pipe(summary))
    assert agent.summary == tuple(summary)
    agent.config = AgentConfig(token="t", quiet=True, exit_after_trials=9)
    agent._trial_running = True
    agent._from_loop(off_the_pipe(m.Ended(m.ENDED, trial=3, reason="x")))
    assert agent.trials_ended == 1 and not agent._trial_running
    rx.close()
    tx.close()


def _loop() -> tuple[HapticLoop, list[m.FromLoop]]:
    out: list[m.FromLoop] = []
    core = HapticLoop(SimDriver(DeviceSpec(group=3)), out.append)
    return core, out


def test_the_loop_reads_each_field_of_the_network_processs_messages() -> None:
    core, out = _loop()
    core.handle(m.Welcome(m.WELCOME, room="R7", slot=1, users=3), 10.0)
    assert core.room == "R7"
    core.handle(m.Offset(m.OFFSET, offset_s=100.0), 10.0)
    assert core.offset_s == 100.0
    core.handle(m.Link(m.LINK, ok=True), 10.0)
    assert core.link_ok
    start = m.Start(
        m.START, trial=4, t0=110.5, seconds=3.0, condition="haptic", users=3, slot=1,
        resistance_n=20.0, predictor="nmp", trajectory="strokes", trajectory_seed=11, x0=0.01,
        channel="passivity", deadband=True,
    )  # fmt: skip
    core.handle(off_the_pipe(start), 10.0)  # as it comes off the pipe
    assert core.trial == protocol.Start(
        trial=4, t0=110.5, seconds=3.0, condition="haptic", users=3, slot=1, resistance_n=20.0,
        predictor="nmp", trajectory="strokes", trajectory_seed=11, x0=0.01, channel="passivity",
        deadband=True,
    )  # fmt: skip
    partner = m.Partner(
        m.PARTNER, slot=2, seq=17, t=110.75, x=0.2, v=0.3, bx=0.4, bv=0.5, f=0.6, flags=16, e=0.125,
        plans=((0.25, 0.2, 0.3, [0.2, 0.203], [0.31], 1.0), (0.25, 0.4, 0.5, [0.4], [], 0.9)),
    )  # fmt: skip
    core.handle(off_the_pipe(partner), 10.1)
    tr = core._trial
    assert tr is not None
    (t_rx, pkt, plans), *_rest = tr.pending
    assert t_rx == 10.1
    assert plans == ((0.25, 0.2, 0.3, [0.2, 0.203], [0.31], 1.0), (0.25, 0.4, 0.5, [0.4], [], 0.9))
    assert (pkt.sender, pkt.seq, pkt.proxy_x_m, pkt.proxy_v_m_s) == (2, 17, 0.2, 0.3)
    assert (pkt.box_x_m, pkt.box_v_m_s, pkt.handle_force_n, pkt.flags) == (0.4, 0.5, 0.6, 16)
    assert pkt.energy_in_j == 0.125
    assert pkt.t_sent_s == pytest.approx(0.25)  # server time 110.75 on game time (t0 110.5)
    core.handle(m.Stop(m.STOP, reason="therapist"), 10.2)
    assert [x for x in out if x[0] == m.STOPPED] == [(m.STOPPED, pytest.approx(110.2))]
    core.handle(m.End(m.END, trial=3, reason="other"), 10.3)  # another trial: ignored
    assert core.trial is not None
    core.handle(m.End(m.END, trial=4, reason="aborted"), 10.3)
    assert [x for x in out if x[0] == m.ENDED] == [(m.ENDED, 4, "aborted")]
    assert core.trial is None


def test_a_message_of_an_unknown_tag_is_ignored_by_both_receivers() -> None:
    core, out = _loop()
    core.handle(off_the_pipe(("from-a-newer-agent", 1)), 10.0)
    assert out == [] and core.trial is None and not core.link_ok
    rx, tx = _pipe()
    agent = _agent(tx)
    frames: asyncio.Queue[bytes] = asyncio.Queue()
    agent._out = frames
    agent._from_loop(off_the_pipe(("from-a-newer-loop", 2.0)))
    assert frames.empty() and agent.summary is None and agent.loop_pid is None
    rx.close()
    tx.close()
