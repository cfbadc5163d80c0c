"""``haptinet doctor``'s measurements: timer wake-ups, the loop's cost, the server, /sys, rights.

Each probe returns a part of :class:`~devices.doctor_findings.Findings`; the timer runs in a
process of its own, with the real-time request a real robot's loop makes.
"""

from __future__ import annotations

import gc
import glob
import http.client
import math
import multiprocessing
import resource
import statistics
import time
from collections.abc import Callable
from multiprocessing.connection import Connection
from typing import Final
from urllib.parse import urlsplit

from devices.agent.realtime import LinuxOs, RealtimeGrant, RealtimeRequest, request_realtime
from devices.agent.schedule import Deadlines, wait_until
from devices.doctor_findings import LoopCost, Rights, ServerTrip, TimerFindings
from game.params import T_LOC_S

GOVERNOR_FILES: Final = "/sys/devices/system/cpu/cpu*/cpufreq/scaling_governor"
CLOCKSOURCE_FILE: Final = "/sys/devices/system/clocksource/clocksource0/current_clocksource"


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
    from devices.agent.loop_trial import start_from_wire
    from devices.agent.partner_plans import PartnerPlans
    from devices.agent.sim_driver import SimDriver
    from game.state import TerminalState

    delay_s = 0.030
    t_base = 100.0
    seconds = (ticks + warm_ticks) * T_LOC_S + 1.0
    inbox: list[list[tuple[float, m.ToLoopWire]]] = [[] for _ in range(users)]
    loops: list[HapticLoop] = []

    clock = [t_base]

    planners: list[PartnerPlans | None] = [None] * users

    def relay_from(slot: int) -> Callable[[m.FromLoop], None]:
        def relay(msg: m.FromLoop) -> None:
            if msg[0] != m.STATE:
                return
            _tag, seq, t, x, v, bx, bv, f, flags, e = msg
            packet = TerminalState(slot, seq, t, x, v, bx, bv, f, flags, e)
            t_rx = clock[0] + delay_s
            for j in range(users):
                if j != slot:
                    # As each agent's network process does: the ILMP's MLP step is made on
                    # arrival (same thread here, so its CPU is in the figure: one PC runs both).
                    planner = planners[j]
                    plans = planner.plans(packet, t_rx, 0.0) if planner is not None else None
                    part: m.PartnerWire = (m.PARTNER, slot, *msg[1:], plans)
                    inbox[j].append((t_rx, part))

        return relay

    for slot in range(users):
        driver = SimDriver(DeviceSpec(seed=1, member=slot, group=users))
        core = HapticLoop(driver, relay_from(slot))
        core.warm_up()
        core.handle((m.WELCOME, "doctor", slot, users), t_base)
        core.handle((m.OFFSET, 0.0), t_base)
        core.handle((m.LINK, True), t_base)
        start: m.StartWire = (
            m.START, 1, t_base + T_LOC_S, seconds, "haptic", users, slot, 10.0, predictor,
            "multisine", 3, 0.0, "gain", False,
        )  # fmt: skip
        core.handle(start, t_base)
        game_start = start_from_wire(start)
        if PartnerPlans.wanted(game_start):
            planners[slot] = PartnerPlans(game_start)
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
