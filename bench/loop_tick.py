"""Per-tick CPU of the device agent's 1 kHz loop, in virtual time: the worker of ``bench loop``.

Run as a script in a fresh process, with the source tree to measure first on ``sys.path``
(``bench loop --baseline REV`` runs this same file inside a git worktree of REV), so it imports
nothing from ``bench`` and only what every revision of the loop has had: ``HapticLoop``,
``SimDriver``, the pipe tuples and ``Start``. It prints one JSON object on stdout.

Why one file of ~430 lines: run inside an old revision's tree, it can import no helper module of
its own (that tree's ``bench/`` is the one on ``sys.path``), so the driving loop, the timers and
the instrumentation all live here.

The workload is deterministic: the real :class:`~devices.agent.haptic_loop.HapticLoop` with a
:class:`~devices.agent.sim_driver.SimDriver` and a trial recorder, driven tick by tick on a
virtual clock (as ``tests/devices/agent/test_haptic_loop.py`` does) — a heartbeat and one packet
per partner every 10 ms, each 30 ms old and following the game's target — and every state it
emits goes through a real multiprocessing Pipe (pickle + send) to a reader process.

* ``total_us``: ``time.process_time`` over an un-instrumented run, minus the same driving loop
  with the loop's methods replaced by no-ops (the harness's own cost), per tick.
* ``parts_us``: a second, instrumented run; the components' methods are wrapped, at class level
  and before the trial is built, with ``time.perf_counter_ns`` timers. Each call's time is
  charged to its part and taken off the enclosing part, so parts are exclusive; the wrappers'
  own overhead, measured in place (the CPU the instrumented run took beyond the plain one, per
  wrapped call), comes off too, so that on an undisturbed machine the parts add up to the total.
"""

from __future__ import annotations

import gc
import json
import multiprocessing
import sys
import time
from array import array
from collections.abc import Callable
from dataclasses import dataclass, fields
from multiprocessing.connection import Connection
from typing import Any

#: The measured cases: (name, users, predictor).
CASES: dict[str, tuple[int, str]] = {
    "1user_cvmp": (1, "cvmp"),
    "3users_cvmp": (3, "cvmp"),
    "3users_ilmp": (3, "ilmp"),
}
#: Parts in the order the table prints them; see ``_instrument`` for what each one wraps.
PARTS = (
    "device_io",
    "predictor_reads",
    "predictor_updates",
    "world",
    "safety",
    "terminal_other",
    "logging",
    "pipe",
    "loop_other",
    "sim_person_robot",
)
WARM_TICKS = 300
DELAY_S = 0.030
PACKET_EVERY = 10


def _drain(conn: Connection) -> None:
    """The reader process: empties the pipe every 20 ms and does nothing with the messages.

    It does not wait in ``recv``: a reader blocked on the pipe is woken by every send and, on
    a 2-core machine, often preempts the sender on its own core, which would charge the
    reader's work to the sender's wall-clock "pipe" part. What that wake-up costs the live
    loop shows in its lateness (the live half of ``bench loop``), not in its CPU.
    """
    try:
        while True:
            time.sleep(0.02)
            while conn.poll(0):
                conn.recv()
    except (EOFError, OSError):
        pass


@dataclass
class _Rig:
    core: Any
    msgs: list[list[tuple[Any, ...]]]
    t_start: float
    ticks: int
    #: CPU µs per tick of the ILMP planning the network process does for these packets.
    planning_us: float = 0.0


def _partner_messages(users: int, t0: float, n: int, m: Any, target: Any) -> list[list[Any]]:
    """The messages read before each tick: every 10 ms a heartbeat and one packet per partner."""
    out: list[list[Any]] = []
    seq = 0
    # A tree whose partner message carries the hand energy (wire protocol 2) gets it, as 0.
    energy: tuple[float, ...] = (0.0,) if "e" in getattr(m.Partner, "_fields", ()) else ()
    for k in range(n):
        batch: list[Any] = []
        if k % PACKET_EVERY == 0:
            batch.append((m.HB,))
            seq += 1
            t_now = (k + 1) * 1e-3  # the local time of tick k, on the rig's clock
            g_sent = t_now - DELAY_S - t0
            x = target.position(max(0.0, g_sent))
            v = target.velocity(max(0.0, g_sent))
            for j in range(1, users):
                dx = 0.002 * j  # partners a little apart, as real people are
                f = 2.0 + j
                batch.append((m.PARTNER, j, seq, t_now - DELAY_S, x + dx, v, x, v, f, 0, *energy))
        out.append(batch)
    return out


def _rig(users: int, predictor: str, ticks: int, pipe_out: Callable[[Any], None], log_dir: str,
         trial: int = 1) -> _Rig:  # fmt: skip
    from pathlib import Path

    from devices.agent import messages as m
    from devices.agent.device_spec import parse_device_spec
    from devices.agent.haptic_loop import HapticLoop
    from devices.agent.sim_driver import SimDriver
    from game.protocol import Start

    spec = parse_device_spec(f"sim:seed=3,member=0,group={users}")
    core = HapticLoop(
        SimDriver(spec), pipe_out, lambda _t: None, lambda _t: None,
        log_dir=Path(log_dir), device_text=spec.describe(),
    )  # fmt: skip
    core.warm_up()
    t = 20.0
    core.handle((m.WELCOME, "bench", 0, users), t)
    core.handle((m.OFFSET, 0.0), t)
    core.handle((m.LINK, True), t)
    n = WARM_TICKS + ticks
    s = Start(
        trial=trial, t0=t + 0.002, seconds=n * 1e-3 + 1.0,
        condition="haptic" if users > 1 else "solo", users=users, slot=0, resistance_n=10.0,
        predictor=predictor, trajectory="multisine", trajectory_seed=3, x0=0.0,
    )  # fmt: skip
    start: Any = (m.START, *(getattr(s, f.name) for f in fields(s)))  # each revision's own Start
    core.handle(start, t)
    # The partners follow the trial's target.
    try:
        from game import trial_plan

        target = trial_plan.trial_trajectory("multisine", 3, s.seconds)
    except ImportError:  # a revision before game.trial_plan: the target as its loop built it
        from game.trajectory import make_trajectory

        target = make_trajectory("multisine", 3, s.seconds + 5.0)
    msgs = _partner_messages(users, s.t0 - t, n, m, target)
    # Server clock = local (offset 0): partner tuples carry local times shifted by t.
    shifted = [
        [(x[0], x[1], x[2], x[3] + t, *x[4:]) if x[0] == m.PARTNER else x for x in batch]
        for batch in msgs
    ]
    planning_us = _plan(shifted, s, t, m) / len(shifted)
    return _Rig(core, shifted, t, ticks, planning_us)


def _plan(batches: list[list[Any]], s: Any, t: float, m: Any) -> float:
    """Attach to each partner message what this tree's network process would: the ILMP's
    plans (a tree with ``devices.agent.partner_plans``), None for another predictor, nothing
    for a tree whose partner message has no such field. Returns the planning's CPU (µs), which
    is the network process's, not the loop's: ``planning_us`` in the result."""
    if "plans" not in getattr(getattr(m, "Partner", None), "_fields", ()):
        return 0.0
    from devices.agent.partner_plans import PartnerPlans
    from game.state import TerminalState

    planner = PartnerPlans(s) if PartnerPlans.wanted(s) else None
    cpu = 0.0
    for k, batch in enumerate(batches):
        t_k = t + (k + 1) * 1e-3  # when _drive hands this batch over
        for i, x in enumerate(batch):
            if x[0] != m.PARTNER:
                continue
            plans = None
            if planner is not None:
                packet = TerminalState(*x[1:10])
                c0 = time.process_time()
                plans = planner.plans(packet, t_k, 0.0)
                cpu += time.process_time() - c0
            batch[i] = (*x, plans)
    return cpu * 1e6


def _drive(rig: _Rig, first: int, last: int, handle: Callable[..., None] | None = None,
           tick: Callable[..., None] | None = None) -> None:  # fmt: skip
    core = rig.core
    handle = handle or core.handle
    tick = tick or core.tick
    msgs = rig.msgs
    t0 = rig.t_start
    for k in range(first, last):
        t = t0 + (k + 1) * 1e-3
        for msg in msgs[k]:
            handle(msg, t)
        tick(t, 0.0)


def _settle() -> None:
    # As the loop process does after its warm-up: what lives now is frozen out of the collector.
    gc.collect()
    if hasattr(gc, "freeze"):
        gc.freeze()


def total_us(
    case: str, ticks: int, pipe_out: Callable[[Any], None], log_dir: str
) -> tuple[float, float, float]:
    """CPU µs per tick of (the loop, the harness's own driving loop, the network process's
    ILMP planning for the loop's partner packets)."""
    users, predictor = CASES[case]
    rig = _rig(users, predictor, ticks, pipe_out, log_dir)
    _drive(rig, 0, WARM_TICKS)
    _settle()
    c0 = time.process_time()
    _drive(rig, WARM_TICKS, WARM_TICKS + ticks)
    c1 = time.process_time()

    def nothing(*_a: Any) -> None:
        return None

    c2 = time.process_time()
    _drive(rig, WARM_TICKS, WARM_TICKS + ticks, nothing, nothing)
    c3 = time.process_time()
    return ((c1 - c0) - (c3 - c2)) / ticks * 1e6, (c3 - c2) / ticks * 1e6, rig.planning_us


class _Timers:
    """Exclusive time per part: each wrapped call's time is taken off the part enclosing it.

    Each call's own time (its span minus its wrapped children's spans) is kept with its number
    of wrapped children; the wrappers' overhead comes off afterwards (:meth:`per_tick_us`). The
    timers read the wall clock, and on a shared machine a preempted call carries someone
    else's milliseconds: a part's figure is the mean of its calls without their slowest 1 %.
    """

    def __init__(self) -> None:
        self.samples: dict[str, array[int]] = {p: array("q") for p in PARTS}
        self.children: dict[str, array[int]] = {p: array("q") for p in PARTS}
        self._child_ns = [0]
        self._child_n = [0]

    def wrap(self, part: str, fn: Callable[..., Any]) -> Callable[..., Any]:
        clock = time.perf_counter_ns
        child_ns, child_n = self._child_ns, self._child_n
        record, record_n = self.samples[part].append, self.children[part].append

        def timed(*args: Any, **kwargs: Any) -> Any:
            child_ns.append(0)
            child_n.append(0)
            t0 = clock()
            try:
                return fn(*args, **kwargs)
            finally:
                dt = clock() - t0
                record(dt - child_ns.pop())
                record_n(child_n.pop())
                child_ns[-1] += dt
                child_n[-1] += 1

        return timed

    def reset(self) -> None:
        for a in (*self.samples.values(), *self.children.values()):
            del a[:]
        self._child_ns[:] = [0]
        self._child_n[:] = [0]

    def calls(self) -> int:
        return sum(len(a) for a in self.samples.values())

    def per_tick_us(
        self, ticks: int, outer_ns: float, inner_ns: float, trim: float = 0.01
    ) -> tuple[dict[str, float], dict[str, float]]:
        """Per part, µs per tick: (trimmed mean × calls, plain mean × calls).

        A call's own time loses ``inner_ns`` (its wrapper's clock readings) and ``outer_ns`` per
        wrapped child (what a child's wrapper adds around the child's own span); clamped at 0.
        """
        trimmed: dict[str, float] = {}
        plain: dict[str, float] = {}
        for p in PARTS:
            own = [
                max(0.0, x - n * outer_ns - inner_ns)
                for x, n in zip(self.samples[p], self.children[p], strict=True)
            ]
            if not own:
                trimmed[p] = plain[p] = 0.0
                continue
            plain[p] = sum(own) / ticks / 1e3
            keep = sorted(own)[: max(1, len(own) - int(len(own) * trim))]
            trimmed[p] = sum(keep) / len(keep) * len(own) / ticks / 1e3
        return trimmed, plain

    def calibrate(self, n: int = 20_000) -> tuple[float, float]:
        """(outer, inner) overhead of a wrapper in ns, from medians of single no-op calls.

        C: an empty pair of clock readings; R: the pair around a bare no-op; W: around a
        wrapped no-op; D: what the wrapper records for it. The no-op costs R − C, so the
        wrapper's reading is ``inner = D − (R − C)`` too long, and the enclosing span grows by
        ``W − R`` per wrapped call, ``inner`` of which is inside the child's own span already.
        """

        def noop() -> None:
            return None

        clock = time.perf_counter_ns
        wrapped = self.wrap("loop_other", noop)
        self.reset()
        empty, raw, outer = array("q"), array("q"), array("q")
        for _ in range(n):
            clock()  # the pair below then starts with a warm clock, as in a wrapper
            t1 = clock()
            noop()
            t2 = clock()
            wrapped()
            t3 = clock()
            t4 = clock()
            empty.append(t4 - t3)
            raw.append(t2 - t1)
            outer.append(t3 - t2)

        def median(a: array[int]) -> int:
            return sorted(a)[len(a) // 2]

        c, r, w, d = median(empty), median(raw), median(outer), median(self.samples["loop_other"])
        self.reset()
        inner = max(0, d - (r - c))
        return float(max(0, w - r - inner)), float(inner)


def _patch(cls: type, name: str, part: str, timers: _Timers, undo: list[Callable[[], None]],
           installed: list[str]) -> None:  # fmt: skip
    if not hasattr(cls, name):
        return
    had = name in cls.__dict__
    orig = cls.__dict__.get(name)
    setattr(cls, name, timers.wrap(part, getattr(cls, name)))
    installed.append(f"{cls.__module__}.{cls.__qualname__}.{name} → {part}")

    def restore() -> None:
        if had:
            setattr(cls, name, orig)
        else:
            delattr(cls, name)

    undo.append(restore)


def _instrument(core: Any, timers: _Timers) -> tuple[list[Callable[[], None]], list[str]]:
    """Wrap the classes a probe trial of this case is made of (found, not assumed)."""
    term = core.terminal
    tr = core._trial
    undo: list[Callable[[], None]] = []
    installed: list[str] = []
    dev = type(term.device)
    _patch(dev, "read", "device_io", timers, undo, installed)
    _patch(dev, "command_force", "device_io", timers, undo, installed)
    for cls in {type(p) for p in [*term.proxy_predictors, *term.box_predictors]}:
        _patch(cls, "predict", "predictor_reads", timers, undo, installed)
        _patch(cls, "observe", "predictor_updates", timers, undo, installed)
    _patch(type(term), "receive", "predictor_updates", timers, undo, installed)
    _patch(type(term.world), "step", "world", timers, undo, installed)
    _patch(type(term.safety), "filter", "safety", timers, undo, installed)
    for cls in {type(f) for f in term.fades}:
        _patch(cls, "update", "safety", timers, undo, installed)
    _patch(type(term), "step", "terminal_other", timers, undo, installed)
    if tr is not None and tr.recorder is not None:
        _patch(type(tr.recorder), "add", "logging", timers, undo, installed)
    _patch(type(core.driver), "advance", "sim_person_robot", timers, undo, installed)
    _patch(type(core), "tick", "loop_other", timers, undo, installed)
    _patch(type(core), "handle", "loop_other", timers, undo, installed)
    return undo, installed


def parts_us(case: str, ticks: int, pipe_out: Callable[[Any], None], log_dir: str,
             total: tuple[float, float, float], timers: _Timers) -> dict[str, Any]:  # fmt: skip
    """The instrumented run. The wrappers' overhead is measured in place: the CPU this run
    took beyond the un-instrumented ``total`` (same harness), per wrapped call; a no-op
    calibration gives the share of it inside a wrapper's own reading."""
    users, predictor = CASES[case]
    outer0, inner = timers.calibrate()
    probe = _rig(users, predictor, 10, pipe_out, log_dir)
    _drive(probe, 0, 5)
    undo, installed = _instrument(probe.core, timers)
    try:
        rig = _rig(users, predictor, ticks, pipe_out, log_dir, trial=2)
        # The emit is an instance's callable: wrapped on this loop only.
        rig.core._emit = timers.wrap("pipe", rig.core._emit)
        _drive(rig, 0, WARM_TICKS)
        _settle()
        timers.reset()
        c0 = time.process_time()
        _drive(rig, WARM_TICKS, WARM_TICKS + ticks)
        cpu_us = (time.process_time() - c0) / ticks * 1e6
        n_calls = timers.calls()
        loop_us, harness_us, _planning = total
        overhead_ns = max(0.0, (cpu_us - harness_us - loop_us) * 1e3 * ticks / n_calls)
        outer = max(0.0, overhead_ns - inner)
        per_tick, plain = timers.per_tick_us(ticks, outer, inner)
        calls = {p: len(timers.samples[p]) / ticks for p in PARTS}
    finally:
        for u in reversed(undo):
            u()
    return {
        "parts_us": per_tick,
        "parts_untrimmed_us": plain,
        "calls_per_tick": calls,
        "instrumented_cpu_us": cpu_us - harness_us,
        "wrapper_overhead_ns": {
            "per_call_in_place": round(overhead_ns),
            "inner": round(inner),
            "outer_noop_calibration": round(outer0),
        },
        "wrapped": installed,
    }


def main(argv: list[str]) -> int:
    opts = json.loads(argv[0]) if argv else {}
    ticks = int(opts.get("ticks", 5000))
    cases = list(opts.get("cases", list(CASES)))
    with_parts = bool(opts.get("parts", True))
    ctx = multiprocessing.get_context("fork")
    rx, tx = ctx.Pipe(duplex=False)
    reader = ctx.Process(target=_drain, args=(rx,), daemon=True)
    reader.start()
    rx.close()
    import tempfile

    import devices

    try:
        from devices.agent.loop_process import _PipeOut

        pipe_out: Callable[[Any], None] = _PipeOut(tx)
    except ImportError:  # an older loop process: a plain send
        pipe_out = tx.send
    timers = _Timers()
    result: dict[str, Any] = {
        "source": str(devices.__file__).rsplit("/devices/", 1)[0],
        "ticks": ticks,
        "cases": {},
    }
    with tempfile.TemporaryDirectory(prefix="haptinet-bench-loop-tick-") as log_dir:
        for case in cases:
            total = total_us(case, ticks, pipe_out, log_dir)
            row: dict[str, Any] = {
                "total_us": total[0],
                "harness_us": total[1],
                "planning_us": total[2],
            }
            if with_parts:
                row.update(parts_us(case, ticks, pipe_out, log_dir, total, timers))
            result["cases"][case] = row
    tx.close()
    reader.join(5.0)
    if reader.is_alive():
        reader.kill()
    sys.stdout.write(json.dumps(result) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
