"""``haptinet doctor``: is this PC ready to drive a robot terminal? Measure, then a verdict.

What it measures (:class:`Findings`):

* **timer**: like ``cyclictest``, a process of its own with the loop process's real-time request
  (as for a real robot: SCHED_FIFO, mlockall, a core of its own by the rule in
  :mod:`devices.agent.realtime`) sleeps to absolute 1-ms deadlines with the loop's own helpers
  (:mod:`devices.agent.schedule`) and records how late each tick runs: p50, p99, max;
* **loop**: CPU per tick of the real :class:`~devices.agent.haptic_loop.HapticLoop` and
  :class:`~devices.agent.sim_driver.SimDriver`, three of them in one room (haptic, ILMP) in
  virtual time, their states relayed to each other with a 30-ms delay, and the share of the 1-ms
  period that is;
* **rights**: the scheduling grant the timer process got, RLIMIT_RTPRIO, RLIMIT_MEMLOCK, cores;
* **governor** and **clock source** from ``/sys`` ("unknown" where absent, as in most VMs);
* **server** (optional): the round trip of HTTP GETs of ``/api/me`` (it answers without login).

:func:`verdict` is a pure function of the findings and :class:`Thresholds`: "ready" (exit 0),
"ready for simulation only" (exit 1) or "not ready" (exit 2), each reason a sentence saying what
to do.
"""

from __future__ import annotations

import argparse
import gc
import glob
import http.client
import json
import math
import multiprocessing
import os
import resource
import statistics
import sys
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass, field
from multiprocessing.connection import Connection
from typing import Any, Final
from urllib.parse import urlsplit

from devices.agent.realtime import (
    REALTIME_MODES,
    LinuxOs,
    RealtimeGrant,
    RealtimeRequest,
    request_realtime,
)
from devices.agent.schedule import Deadlines, wait_until
from devices.argtypes import cpu_core, positive_float, positive_int, spin_us
from game.params import T_LOC_S

READY: Final = "ready"
SIMULATION_ONLY: Final = "ready for simulation only"
NOT_READY: Final = "not ready"
EXIT_CODES: Final = {READY: 0, SIMULATION_ONLY: 1, NOT_READY: 2}

GOVERNOR_FILES: Final = "/sys/devices/system/cpu/cpu*/cpufreq/scaling_governor"
CLOCKSOURCE_FILE: Final = "/sys/devices/system/clocksource/clocksource0/current_clocksource"


@dataclass(frozen=True)
class Thresholds:
    """What "ready" means. A real robot needs the first group; a simulation the second."""

    #: A late wake delays the force a patient feels; 200 µs is a fifth of the period.
    real_timer_p99_s: float = 200e-6
    #: A real robot's worst wake must stay inside one period.
    real_timer_max_s: float = 1e-3
    #: The loop's CPU share of the period: the rest is for the network process and the OS.
    real_loop_share: float = 0.30
    #: A simulated terminal rides through late wakes (catch-up ticks), within reason.
    sim_timer_p99_s: float = 2e-3
    #: Beyond the loop's 50-tick catch-up, ticks are skipped.
    sim_timer_max_s: float = 50e-3
    sim_loop_share: float = 0.70
    #: The delay compensation is validated up to 100 ms; the round trip beyond it is a bad link.
    server_rtt_median_s: float = 0.100
    bad_governors: tuple[str, ...] = ("powersave",)
    #: Clock sources read in nanoseconds from user space (others cost µs per clock read).
    good_clocksources: tuple[str, ...] = ("tsc", "arch_sys_counter")


@dataclass(frozen=True)
class TimerFindings:
    seconds: float
    #: Ticks run, and ticks skipped by an overrun: together, every deadline of the run.
    ticks: int
    skipped_ticks: int
    overruns: int
    #: Ticks more than one period late.
    late_ticks: int
    p50_us: float
    p99_us: float
    max_us: float
    spin_us: float = 0.0


@dataclass(frozen=True)
class LoopCost:
    users: int
    predictor: str
    #: Ticks measured per terminal.
    ticks: int
    cpu_us_per_tick: float
    #: ``cpu_us_per_tick`` as a share of the period.
    share: float
    period_us: float = T_LOC_S * 1e6


@dataclass(frozen=True)
class Rights:
    mode: str
    policy: str
    priority: int
    nice: int | None
    memory_locked: bool
    cpu: int | None
    cpus: int
    rlimit_rtprio: int
    #: Bytes; ``None``: unlimited.
    rlimit_memlock: int | None
    #: The operator sentences of what was refused (as the agent would print them).
    refusals: tuple[str, ...] = ()
    grant: str = ""


@dataclass(frozen=True)
class ServerTrip:
    url: str
    requests: int
    median_ms: float | None = None
    max_ms: float | None = None
    error: str | None = None


@dataclass(frozen=True)
class Findings:
    timer: TimerFindings
    loop: LoopCost
    rights: Rights
    governor: str
    clocksource: str
    server: ServerTrip | None = None


@dataclass(frozen=True)
class Verdict:
    level: str
    reasons: tuple[str, ...] = ()
    advice: tuple[str, ...] = field(default=())

    @property
    def exit_code(self) -> int:
        return EXIT_CODES[self.level]

    def text(self) -> str:
        if not self.reasons:
            return self.level
        return f"{self.level}: " + " ".join(self.reasons)


# -- the verdict (pure) -------------------------------------------------------------------------
def verdict(f: Findings, th: Thresholds = Thresholds()) -> Verdict:
    """The verdict on ``f``: what blocks a simulation, what blocks a real robot, advice."""
    sim: list[str] = []
    real: list[str] = []
    advice: list[str] = []
    t, loop, r = f.timer, f.loop, f.rights

    if r.policy != "SCHED_FIFO":
        fifo = [x for x in r.refusals if x.startswith("SCHED_FIFO")]
        how = fifo[0] if fifo else "run the doctor with --realtime auto."
        real.append(
            f"The 1 kHz loop gets no SCHED_FIFO on this PC, which a real robot needs. {how}"
        )
    if not r.memory_locked:
        lock = [x for x in r.refusals if x.startswith("memory not locked")]
        how = lock[0] if lock else "run the doctor with --realtime auto."
        real.append(f"The loop cannot lock its memory (mlockall), which a real robot needs. {how}")

    p99_s, max_s = t.p99_us * 1e-6, t.max_us * 1e-6
    fix_timer = (
        "stop other work on this PC and set the CPU governor to performance"
        if r.policy == "SCHED_FIFO"
        else "grant SCHED_FIFO (above) and stop other work on this PC"
    )
    if p99_s > th.sim_timer_p99_s or max_s > th.sim_timer_max_s:
        sim.append(
            f"Timer wake-ups are late by {t.p99_us:.0f} µs at p99 and {t.max_us:.0f} µs at most "
            f"(even a simulation needs ≤ {th.sim_timer_p99_s * 1e6:.0f} µs and "
            f"≤ {th.sim_timer_max_s * 1e6:.0f} µs): {fix_timer}."
        )
    elif p99_s > th.real_timer_p99_s or max_s > th.real_timer_max_s:
        real.append(
            f"Timer wake-ups are late by {t.p99_us:.0f} µs at p99 and {t.max_us:.0f} µs at most "
            f"(a real robot needs ≤ {th.real_timer_p99_s * 1e6:.0f} µs and "
            f"≤ {th.real_timer_max_s * 1e6:.0f} µs): {fix_timer}; a real robot's agent can also "
            "spin the last 0.5 ms (--spin-us 500), or use a PREEMPT_RT kernel."
        )

    cost = (
        f"One tick of the loop ({loop.users} users, {loop.predictor.upper()}) costs "
        f"{loop.cpu_us_per_tick:.0f} µs of CPU, {loop.share:.0%} of the "
        f"{loop.period_us / 1e3:g}-ms period"
    )
    if loop.share > th.sim_loop_share:
        sim.append(
            f"{cost} (even a simulation needs ≤ {th.sim_loop_share:.0%}): this PC is too slow "
            "for the 1 kHz loop; close other programs or use a faster PC."
        )
    elif loop.share > th.real_loop_share:
        real.append(
            f"{cost} (a real robot needs ≤ {th.real_loop_share:.0%}): close other programs, "
            "set the CPU governor to performance, or use a faster PC."
        )

    governors = [g for g in f.governor.split(",") if g]
    bad = [g for g in governors if g in th.bad_governors]
    if bad:
        real.append(
            f"The CPU frequency governor is {f.governor!r}: the clock slows down between ticks "
            "and wakes late; set it to performance (sudo cpupower frequency-set -g performance)."
        )
    elif f.governor == "unknown":
        advice.append(
            "The CPU frequency governor cannot be read (a VM, or no cpufreq driver): make sure "
            "the host or the BIOS does not slow the CPU down when idle."
        )
    if f.clocksource not in th.good_clocksources:
        advice.append(
            f"The clock source is {f.clocksource!r}, not tsc: each clock read may cost "
            "microseconds; check the BIOS and the kernel's clocksource= option."
        )
    if r.cpus < 2:
        advice.append(
            "This PC has one core for the loop, its network process and the OS: a PC with two "
            "or more cores lets the loop have a core of its own."
        )

    s = f.server
    if s is not None:
        if s.error is not None or s.median_ms is None:
            sim.append(
                f"Cannot reach the server {s.url} ({s.error or 'no answer'}): check the address, "
                "that the server is running, and that the network lets this PC through."
            )
        elif s.median_ms * 1e-3 > th.server_rtt_median_s:
            real.append(
                f"The round trip to {s.url} takes {s.median_ms:.0f} ms (median; ≤ "
                f"{th.server_rtt_median_s * 1e3:.0f} ms needed): use a wired connection or a "
                "server nearer this terminal."
            )

    if sim:
        return Verdict(NOT_READY, tuple(sim + real), tuple(advice))
    if real:
        return Verdict(SIMULATION_ONLY, tuple(real), tuple(advice))
    return Verdict(READY, (), tuple(advice))


# -- measurements ---------------------------------------------------------------------------
def _timer_child(conn: Connection, seconds: float, request: RealtimeRequest, spin_s: float) -> None:
    grant = request_realtime(request, LinuxOs())
    gc.collect()
    gc.disable()  # as in the loop process: no collection inside the measurement
    n = max(1, round(seconds / T_LOC_S))
    lateness: list[float] = []
    clock = time.monotonic
    sched = Deadlines(clock() + 0.01, T_LOC_S)
    while sched.next_k < n:
        ticks = sched.due(clock())
        if not ticks:
            wait_until(sched.next_deadline_s, spin_s, clock)
            continue
        now = clock()
        for k in ticks:
            if k < n:
                lateness.append(now - sched.deadline_s(k))
    skipped = sched.skipped_ticks
    conn.send((grant, lateness, sched.overruns, skipped))
    conn.close()


def measure_timer(
    seconds: float, request: RealtimeRequest, spin_s: float = 0.0
) -> tuple[TimerFindings, RealtimeGrant]:
    """Timer wake-up lateness in a process of its own with ``request``'s real-time grant."""
    ctx = multiprocessing.get_context("spawn")
    parent, child = ctx.Pipe(duplex=False)
    proc = ctx.Process(
        target=_timer_child, args=(child, seconds, request, spin_s), name="haptinet-doctor-timer"
    )
    proc.start()
    child.close()
    try:
        if not parent.poll(seconds + 120.0):
            raise RuntimeError("the timer process did not answer")
        grant, lateness, overruns, skipped = parent.recv()
    finally:
        proc.join(10.0)
        if proc.is_alive():
            proc.kill()
            proc.join()
    values = sorted(max(0.0, x) for x in lateness) or [0.0]
    return (
        TimerFindings(
            seconds=seconds,
            ticks=len(lateness),
            skipped_ticks=int(skipped),
            overruns=int(overruns),
            late_ticks=sum(1 for x in values if x > T_LOC_S),
            p50_us=_pick(values, 0.50) * 1e6,
            p99_us=_pick(values, 0.99) * 1e6,
            max_us=values[-1] * 1e6,
            spin_us=spin_s * 1e6,
        ),
        grant,
    )


def _pick(sorted_values: list[float], q: float) -> float:
    # Nearest rank, as the loop's own lateness statistics.
    n = len(sorted_values)
    return sorted_values[min(n - 1, max(0, math.ceil(q * n) - 1))]


def measure_loop_cost(
    ticks: int = 3000, users: int = 3, predictor: str = "ilmp", warm_ticks: int = 200
) -> LoopCost:
    """CPU per tick of ``users`` real HapticLoops + SimDrivers in one room, in virtual time.

    Each loop's published states reach the others 30 ms later, as partner packets over a link
    would; the first ``warm_ticks`` (the trial's first allocations) are not measured.
    """
    from devices.agent import messages as m
    from devices.agent.device_spec import DeviceSpec
    from devices.agent.haptic_loop import HapticLoop
    from devices.agent.sim_driver import SimDriver

    delay_s = 0.030
    t_base = 100.0
    seconds = (ticks + warm_ticks) * T_LOC_S + 1.0
    inbox: list[list[tuple[float, m.ToLoopWire]]] = [[] for _ in range(users)]
    loops: list[HapticLoop] = []

    clock = [t_base]

    def relay_from(slot: int) -> Callable[[m.FromLoop], None]:
        def relay(msg: m.FromLoop) -> None:
            if msg[0] != m.STATE:
                return
            part: m.PartnerWire = (m.PARTNER, slot, *msg[1:])
            for j in range(users):
                if j != slot:
                    inbox[j].append((clock[0] + delay_s, part))

        return relay

    for slot in range(users):
        driver = SimDriver(DeviceSpec(seed=1, member=slot, group=users))
        core = HapticLoop(driver, relay_from(slot))
        core.warm_up()
        core.handle((m.WELCOME, "doctor", slot, users), t_base)
        core.handle((m.OFFSET, 0.0), t_base)
        core.handle((m.LINK, True), t_base)
        start = (1, t_base + T_LOC_S, seconds, "haptic", users, slot, 10.0, predictor)
        core.handle((m.START, *start, "multisine", 3, 0.0), t_base)
        loops.append(core)

    def run(k0: int, n: int) -> None:
        for k in range(k0, k0 + n):
            t = t_base + k * T_LOC_S
            clock[0] = t
            for j, core in enumerate(loops):
                box = inbox[j]
                while box and box[0][0] <= t:
                    core.handle(box.pop(0)[1], t)
                if k % 25 == 0:
                    core.handle((m.HB,), t)
                core.tick(t, 0.0)

    enabled = gc.isenabled()
    gc.collect()
    gc.disable()
    try:
        run(1, warm_ticks)
        cpu0 = time.process_time()
        run(1 + warm_ticks, ticks)
        cpu_s = time.process_time() - cpu0
    finally:
        if enabled:
            gc.enable()
    per_tick_s = cpu_s / (ticks * users)
    return LoopCost(users, predictor, ticks, per_tick_s * 1e6, per_tick_s / T_LOC_S)


def http_base(url: str) -> tuple[str, str, int]:
    """(scheme, host, port) of a server given as http(s):// or ws(s):// (a path is ignored)."""
    text = url.strip()
    if "://" not in text:
        text = "http://" + text
    parts = urlsplit(text)
    scheme = {"ws": "http", "wss": "https"}.get(parts.scheme.lower(), parts.scheme.lower())
    if scheme not in ("http", "https") or not parts.hostname:
        raise ValueError(f"server must be http(s):// or ws(s)://host:port, got {url!r}")
    port = parts.port or (443 if scheme == "https" else 80)
    return scheme, parts.hostname, port


def measure_server(url: str, requests: int = 20, timeout_s: float = 3.0) -> ServerTrip:
    """Median and max round trip of ``requests`` GETs of /api/me on one kept-alive connection."""
    try:
        scheme, host, port = http_base(url)
    except ValueError as exc:
        return ServerTrip(url, 0, error=str(exc))
    cls = http.client.HTTPSConnection if scheme == "https" else http.client.HTTPConnection
    conn = cls(host, port, timeout=timeout_s)
    trips: list[float] = []
    try:
        for i in range(requests + 1):
            t0 = time.perf_counter()
            conn.request("GET", "/api/me", headers={"User-Agent": "haptinet-doctor"})
            resp = conn.getresponse()
            resp.read()
            dt = time.perf_counter() - t0
            if resp.status >= 400:
                return ServerTrip(url, len(trips), error=f"HTTP {resp.status} from /api/me")
            if i:  # the first includes the TCP (and TLS) handshake
                trips.append(dt)
    except (OSError, http.client.HTTPException) as exc:
        return ServerTrip(url, len(trips), error=str(exc) or type(exc).__name__)
    finally:
        conn.close()
    return ServerTrip(url, len(trips), statistics.median(trips) * 1e3, max(trips) * 1e3)


def read_governor(pattern: str = GOVERNOR_FILES) -> str:
    """The CPU frequency governors in use, comma-separated (``unknown`` if none can be read)."""
    found: set[str] = set()
    for path in glob.glob(pattern):
        try:
            with open(path, encoding="ascii") as f:
                found.add(f.read().strip())
        except OSError:
            continue
    return ",".join(sorted(g for g in found if g)) or "unknown"


def read_clocksource(path: str = CLOCKSOURCE_FILE) -> str:
    try:
        with open(path, encoding="ascii") as f:
            return f.read().strip() or "unknown"
    except OSError:
        return "unknown"


def rights_of(grant: RealtimeGrant) -> Rights:
    rtprio, _ = resource.getrlimit(resource.RLIMIT_RTPRIO)
    memlock, _ = resource.getrlimit(resource.RLIMIT_MEMLOCK)
    return Rights(
        mode=grant.mode,
        policy=grant.policy,
        priority=grant.priority,
        nice=grant.nice,
        memory_locked=grant.memory_locked,
        cpu=grant.cpu,
        cpus=grant.cpus,
        rlimit_rtprio=99 if rtprio == resource.RLIM_INFINITY else int(rtprio),
        rlimit_memlock=None if memlock == resource.RLIM_INFINITY else int(memlock),
        refusals=tuple(r.message for r in grant.refusals),
        grant=grant.describe(),
    )


# -- the command ------------------------------------------------------------------------------
DESCRIPTION = """\
A readiness check to run on a terminal PC before connecting a patient. It measures timer wake-up
latency like cyclictest (with the same real-time request as the agent's 1 kHz loop for a real
robot), the loop's CPU cost per tick on this PC (3 simulated users, ILMP, in virtual time), the
scheduling rights it got (SCHED_FIFO, RLIMIT_RTPRIO, mlockall, RLIMIT_MEMLOCK, cores), the CPU
frequency governor and the clock source, and optionally the round trip to a server; then it
gives a verdict, each reason saying what to do.
"""

EPILOG = """\
thresholds: a real robot needs SCHED_FIFO and locked memory, timer lateness p99 ≤ 200 µs and
max ≤ 1 ms, a loop costing ≤ 30 % of the 1-ms period, a governor other than powersave, and a
server round trip ≤ 100 ms; a simulation needs p99 ≤ 2 ms, max ≤ 50 ms, a loop ≤ 70 % and a
reachable server. A clock source other than tsc is reported as advice.

examples:
  haptinet doctor                                   # 30 s of timer measurements, then a verdict
  haptinet doctor --server http://clinic-server:8080 --json

exit codes: 0 ready; 1 ready for simulation only; 2 not ready (or bad arguments)
"""


def configure_parser(p: argparse.ArgumentParser) -> None:
    p.description = DESCRIPTION
    p.epilog = EPILOG
    p.formatter_class = argparse.RawDescriptionHelpFormatter
    p.add_argument(
        "--seconds",
        type=positive_float,
        default=30.0,
        metavar="S",
        help="how long to measure timer wake-ups (default: 30)",
    )
    p.add_argument(
        "--server",
        default=None,
        metavar="URL",
        help="also measure the round trip to this server: http://host:port or ws://host:port",
    )
    p.add_argument(
        "--requests",
        type=positive_int,
        default=20,
        metavar="N",
        help="GETs to the server (default 20)",
    )
    p.add_argument(
        "--loop-ticks",
        type=positive_int,
        default=3000,
        metavar="N",
        help="ticks of the simulated room to measure the loop's cost on (default: 3000)",
    )
    p.add_argument(
        "--realtime",
        choices=REALTIME_MODES,
        default="auto",
        help="auto: measure with the real-time grant a real robot's loop asks for; off: "
        "without it (default: auto)",
    )
    p.add_argument(
        "--cpu", type=cpu_core, default=None, metavar="N", help="pin the timer process to core N"
    )
    p.add_argument(
        "--spin-us",
        type=spin_us,
        default=0.0,
        metavar="US",
        help="busy-spin before each deadline, as the agent's --spin-us (default 0)",
    )
    p.add_argument("--json", action="store_true", help="print the findings and verdict as JSON")


def run_doctor(
    seconds: float,
    server: str | None = None,
    requests: int = 20,
    loop_ticks: int = 3000,
    realtime: str = "auto",
    cpu: int | None = None,
    spin_us: float = 0.0,
    progress: Any = None,
) -> Findings:
    say = progress or (lambda _text: None)
    request = RealtimeRequest(realtime, real_device=True, cpu=cpu)
    say(f"timer wake-ups: {seconds:g} s of 1-ms deadlines ...")
    timer, grant = measure_timer(seconds, request, spin_us * 1e-6)
    say(f"the loop's cost: {loop_ticks} ticks of a 3-user ILMP room in virtual time ...")
    loop = measure_loop_cost(loop_ticks)
    trip = None
    if server is not None:
        say(f"round trip to {server} ...")
        trip = measure_server(server, requests)
    return Findings(timer, loop, rights_of(grant), read_governor(), read_clocksource(), trip)


def as_json(f: Findings, v: Verdict) -> dict[str, Any]:
    return {
        "verdict": v.level,
        "exit_code": v.exit_code,
        "reasons": list(v.reasons),
        "advice": list(v.advice),
        "findings": asdict(f),
    }


def format_report(f: Findings, v: Verdict) -> str:
    t, loop, r = f.timer, f.loop, f.rights
    memlock = "unlimited" if r.rlimit_memlock is None else f"{r.rlimit_memlock / 2**20:.0f} MiB"
    lines = [
        f"timer:      lateness p50 {t.p50_us:.0f} µs, p99 {t.p99_us:.0f} µs, max {t.max_us:.0f} µs"
        f" over {t.ticks} ticks ({t.late_ticks} over 1 ms, {t.skipped_ticks} skipped)",
        f"loop:       {loop.cpu_us_per_tick:.0f} µs CPU per tick ({loop.users} users, "
        f"{loop.predictor.upper()}), {loop.share:.0%} of the period",
        f"rights:     {r.grant}; RLIMIT_RTPRIO {r.rlimit_rtprio}, RLIMIT_MEMLOCK {memlock}",
        f"governor:   {f.governor}",
        f"clock:      {f.clocksource}",
    ]
    s = f.server
    if s is not None:
        if s.error is not None:
            lines.append(f"server:     {s.url}: {s.error}")
        else:
            lines.append(
                f"server:     {s.url}: round trip median {s.median_ms:.1f} ms, "
                f"max {s.max_ms:.1f} ms over {s.requests} GETs"
            )
    lines += [f"advice:     {a}" for a in v.advice]
    lines.append("")
    lines.append(f"verdict: {v.level}")
    lines += [f"  - {reason}" for reason in v.reasons]
    return "\n".join(lines)


def main(args: argparse.Namespace) -> int:
    if args.server is not None:
        try:
            http_base(args.server)
        except ValueError as exc:
            print(f"haptinet doctor: error: {exc}", file=sys.stderr)
            return 2
    usable = os.sched_getaffinity(0) if hasattr(os, "sched_getaffinity") else set()
    if args.cpu is not None and usable and args.cpu not in usable:
        cores = ", ".join(str(c) for c in sorted(usable))
        print(f"haptinet doctor: error: --cpu {args.cpu}: usable cores: {cores}", file=sys.stderr)
        return 2

    def progress(text: str) -> None:
        print(f"haptinet doctor: {text}", file=sys.stderr, flush=True)

    findings = run_doctor(
        args.seconds,
        args.server,
        args.requests,
        args.loop_ticks,
        args.realtime,
        args.cpu,
        args.spin_us,
        progress,
    )
    v = verdict(findings)
    if args.json:
        print(json.dumps(as_json(findings, v), indent=2))
    else:
        print(format_report(findings, v))
    return v.exit_code
