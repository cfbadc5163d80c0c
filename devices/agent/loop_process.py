"""The loop process: :class:`~devices.agent.haptic_loop.HapticLoop` at 1 kHz on the wall clock.

Its own process (multiprocessing, start method "spawn"), because a 1 kHz thread beside the
asyncio network code fights the GIL: measured, its p99 lateness was ≈ 0.9 ms and WebSocket round
trips were 5× slower. Each wake it reads every waiting message from the pipe (``conn.poll(0)``),
then runs every due tick to its absolute deadline (:mod:`devices.agent.schedule`).

Exits, motors off in every case: ``quit`` from the network process or SIGINT/SIGTERM (logs
flushed, exit 0); end of file on the pipe — the network process died — (exit 1).
"""

from __future__ import annotations

import contextlib
import gc
import os
import select
import signal
import sys
import time
from dataclasses import dataclass
from multiprocessing.connection import Connection
from pathlib import Path
from types import FrameType

from devices.agent import messages as m
from devices.agent.device_spec import DeviceSpec
from devices.agent.driver import make_driver
from devices.agent.haptic_loop import HapticLoop
from devices.agent.schedule import Deadlines, wait_until
from game.params import T_LOC_S

#: Messages read per wake at most, so a flood cannot starve the ticks.
MAX_MESSAGES_PER_WAKE = 256


@dataclass(frozen=True)
class LoopConfig:
    device: DeviceSpec
    #: Busy-spin this long before each deadline (0: sleep only; see ``--spin-us``).
    spin_s: float = 0.0
    log_dir: str | None = None
    period_s: float = T_LOC_S
    max_catch_up: int = 50


class _PipeOut:
    """Sends to the network process without ever blocking the loop.

    A hung network process stops reading; a blocking send would then freeze the 1 kHz loop with
    the last force on the motor. So a message is sent only when the socket is writable (for a unix
    socket that means a quarter of its buffer is free, far more than one tuple) and is otherwise
    dropped and counted; the heartbeat watchdog fades the motor out meanwhile.
    """

    def __init__(self, conn: Connection) -> None:
        self._conn = conn
        self._poll = select.poll()
        self._poll.register(conn.fileno(), select.POLLOUT)
        self.dropped = 0
        self.broken = False

    def __call__(self, msg: m.Msg) -> None:
        if self.broken:
            return
        try:
            if self._poll.poll(0):
                self._conn.send(msg)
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
    driver = make_driver(config.device)
    core = HapticLoop(
        driver,
        out,
        lambda text: out((m.STATUS, text, False)),
        lambda text: out((m.STATUS, text, True)),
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
        gc.collect()
        gc.freeze()
        out((m.READY, os.getpid()))
        reason = _run(conn, core, config, stop_signal)
        code = 1 if reason == "parent_gone" else 0
    except BaseException:
        code = 1
        raise
    finally:
        # The trial log's end_reason: "exit" (asked to stop), "parent_gone" or "error".
        core.shutdown(reason)
        run = core.stats.run()
        out(
            (
                m.SUMMARY,
                run.p50_s * 1e3,
                run.p99_s * 1e3,
                run.max_s * 1e3,
                run.ticks,
                run.late_ticks,
                run.overruns,
                run.skipped_ticks,
            )
        )
        with contextlib.suppress(OSError):
            conn.close()
    sys.exit(code)


def _run(conn: Connection, core: HapticLoop, config: LoopConfig, stop_signal: list[int]) -> str:
    clock = time.monotonic
    poll = conn.poll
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
                msg = recv()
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
