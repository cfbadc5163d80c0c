"""The loop process: :class:`~devices.agent.haptic_loop.HapticLoop` at 1 kHz on the wall clock.

Its own process (multiprocessing, start method "spawn"), because a 1 kHz thread beside the
asyncio network code fights the GIL: measured, its p99 lateness was ≈ 0.9 ms and WebSocket round
trips were 5× slower. Each wake it reads every waiting message from the pipe (a ``select.poll``),
then runs every due tick to its absolute deadline (:mod:`devices.agent.schedule`).

Before it says ``ready`` it asks the OS for real-time scheduling, locked memory and (by the
rule in :mod:`devices.agent.realtime`) a core; each refusal goes to the operator once as a
warning, the grant once as a status line and again at the end of the run's summary. A real robot
refused SCHED_FIFO or locked memory is not driven at all (exit 3) unless the operator allowed it.
The automatic garbage collector is off; :class:`~devices.agent.realtime.GcPolicy` collects after
the ticks of a wake, between trials and while idle.

Exits, motors off in every case: ``quit`` from the network process or SIGINT/SIGTERM (logs
flushed, exit 0); end of file on the pipe — the network process died — (exit 1); a real robot
without the real-time rights it needs (exit 3, before the driver is made: motors never enabled).
"""

from __future__ import annotations

import contextlib
import gc
import os
import pickle
import select
import signal
import struct
import sys
import time
from dataclasses import dataclass
from multiprocessing.connection import Connection
from pathlib import Path
from types import FrameType
from typing import Final

from devices.agent import messages as m
from devices.agent.device_spec import DeviceSpec
from devices.agent.driver import make_driver
from devices.agent.haptic_loop import HapticLoop
from devices.agent.realtime import (
    EXIT_NO_REALTIME,
    GcPolicy,
    LinuxOs,
    RealtimeGrant,
    RealtimeRequest,
    device_refusal,
    request_realtime,
    start_gc_policy,
)
from devices.agent.schedule import Deadlines, wait_until
from game.params import T_LOC_S

#: Messages read per wake at most, so a flood cannot starve the ticks.
MAX_MESSAGES_PER_WAKE = 256
#: The length before each pickled message on the pipe, as ``multiprocessing.Connection`` frames
#: it (``_PipeOut``).
_FRAME_LENGTH: Final = struct.Struct("!i")


@dataclass(frozen=True)
class LoopConfig:
    device: DeviceSpec
    #: Busy-spin this long before each deadline (0: sleep only; see ``--spin-us``).
    spin_s: float = 0.0
    log_dir: str | None = None
    period_s: float = T_LOC_S
    max_catch_up: int = 50
    #: ``auto``: ask for SCHED_FIFO and locked memory; ``off``: ask for nothing (``--realtime``).
    realtime: str = "auto"
    #: Pin the loop to this core (``--cpu``); ``None``: the rule in :mod:`~devices.agent.realtime`.
    cpu: int | None = None
    #: Drive a real robot even without SCHED_FIFO or locked memory (``--allow-no-realtime``).
    allow_no_realtime: bool = False


class _PipeOut:
    """Sends to the network process without ever blocking the loop.

    A hung network process stops reading; a blocking send would then freeze the 1 kHz loop with
    the last force on the motor. So a message is sent only when the socket is writable (for a unix
    socket that means a quarter of its buffer is free, far more than one tuple) and is otherwise
    dropped and counted; the heartbeat watchdog fades the motor out meanwhile.

    What goes on the wire is what ``Connection.send`` writes, byte for byte (the receiver reads it
    with ``Connection.recv``): the message pickled, behind its length as a 4-byte big-endian int
    (multiprocessing's frame for anything under 2 GiB). Both halves are done here because
    ``send`` costs several times the work: its ForkingPickler copies copyreg's dispatch table on
    every call (for the reducers of sockets and the like, which a tuple of numbers and strings
    never needs: 3 µs against 0.4 µs for the same bytes), and ``send_bytes`` goes through five
    Python calls of checks and slicing before its ``os.write``.
    """

    def __init__(self, conn: Connection) -> None:
        self.conn = conn
        self._fd = conn.fileno()
        self._poll = select.poll()
        self._poll.register(self._fd, select.POLLOUT)
        self.dropped = 0
        self.broken = False

    def __call__(self, msg: m.FromLoop) -> None:
        if self.broken:
            return
        try:
            if self.conn.closed:
                raise OSError("the pipe to the network process is closed")
            if self._poll.poll(0):
                # As a plain tuple: the same bytes, at a plain tuple's pickling cost (messages).
                data = pickle.dumps(tuple(msg))
                frame = _FRAME_LENGTH.pack(len(data)) + data
                fd = self._fd
                sent = os.write(fd, frame)
                while sent < len(frame):  # as Connection._send: a write may take only part
                    sent += os.write(fd, frame[sent:])
            else:
                self.dropped += 1
        except (OSError, ValueError):
            self.broken = True


def loop_main(conn: Connection, config: LoopConfig) -> None:
    """The loop process's entry point (the target of the spawned process)."""
    stop_signal: list[int] = []

    def on_signal(signum: int, _frame: FrameType | None) -> None:
        stop_signal.append(signum)

    signal.signal(signal.SIGINT, on_signal)
    signal.signal(signal.SIGTERM, on_signal)

    out = _PipeOut(conn)
    grant = _realtime(config, out)
    driver = make_driver(config.device)
    core = HapticLoop(
        driver,
        out,
        lambda text: out(m.Status(m.STATUS, text, False)),
        lambda text: out(m.Status(m.STATUS, text, True)),
        log_dir=Path(config.log_dir) if config.log_dir else None,
        device_text=config.device.describe(),
        period_s=config.period_s,
    )
    code = 0
    reason = "error"  # unless _run returns: an exception is on its way out
    try:
        core.warm_up()
        # Everything alive now (modules, numpy, pymunk) lives for the whole run: frozen out of
        # the collector's generations, a full collection walks only what the trials allocate.
        gc_policy = start_gc_policy()
        out(m.Ready(m.READY, os.getpid()))
        reason = _run(conn, core, config, stop_signal, gc_policy)
        code = 1 if reason == "parent_gone" else 0
    except BaseException:
        code = 1
        raise
    finally:
        # The trial log's end_reason: "exit" (asked to stop), "parent_gone" or "error".
        core.shutdown(reason)
        run = core.stats.run()
        out(
            m.Summary(
                m.SUMMARY,
                run.p50_s * 1e3,
                run.p99_s * 1e3,
                run.max_s * 1e3,
                run.ticks,
                run.late_ticks,
                run.overruns,
                run.skipped_ticks,
                grant.describe(),
            )
        )
        with contextlib.suppress(OSError):
            conn.close()
    sys.exit(code)


def _realtime(config: LoopConfig, out: _PipeOut) -> RealtimeGrant:
    """Ask for real-time; say once what was refused and what was granted; refuse a real robot."""
    real_device = config.device.kind != "sim"
    grant = request_realtime(RealtimeRequest(config.realtime, real_device, config.cpu), LinuxOs())
    for refusal in grant.refusals:
        out(m.Status(m.STATUS, refusal.message, True))
    out(m.Status(m.STATUS, grant.describe(), False))
    why = device_refusal(grant, real_device, config.device.describe(), config.allow_no_realtime)
    if why is not None:
        out(m.Status(m.STATUS, why, True))
        with contextlib.suppress(OSError):
            out.conn.close()
        sys.exit(EXIT_NO_REALTIME)
    return grant


def _run(
    conn: Connection,
    core: HapticLoop,
    config: LoopConfig,
    stop_signal: list[int],
    gc_policy: GcPolicy,
) -> str:
    clock = time.monotonic
    decide = gc_policy.decide
    get_count = gc.get_count
    collect = gc.collect
    # One poll object for the whole run: ``Connection.poll(0)`` builds a selector on every call,
    # which cost more than the tick itself on a slow PC. A pipe message has no buffering of its
    # own in the connection, so the file descriptor being readable is the same question.
    readable = select.poll()
    readable.register(conn.fileno(), select.POLLIN)
    poll = readable.poll
    recv = conn.recv
    handle = core.handle
    tick = core.tick
    spin_s = config.spin_s
    sched = Deadlines(clock(), config.period_s, config.max_catch_up)
    while True:
        if stop_signal:
            return "exit"
        ticks = sched.due(clock())
        if not ticks:
            wait_until(sched.next_deadline_s, spin_s, clock)
            continue
        if sched.last_skipped:
            core.skipped(sched.last_skipped)
        try:
            for _ in range(MAX_MESSAGES_PER_WAKE):
                if not poll(0):
                    break
                msg: m.ToLoopWire = recv()  # a plain tuple laid out as its class (messages)
                if msg[0] == m.QUIT:
                    return "exit"
                handle(msg, clock())
        except (EOFError, OSError):
            # The network process is gone: nobody can stop us or tell us about the link.
            print("haptinet-agent: network process gone: motors off", file=sys.stderr, flush=True)
            return "parent_gone"
        deadline = sched.deadline_s
        for k in ticks:
            t_k = deadline(k)
            tick(t_k, clock() - t_k)
        # After the ticks, in the slack before the next deadline: never inside a tick.
        gen = decide(clock(), core.trial is not None, core.trials_ended, get_count())
        if gen is not None:
            collect(gen)
