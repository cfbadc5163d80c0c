"""``haptinet doctor``'s findings and its verdict on them: pure, so tests construct findings.

:func:`verdict` is a pure function of the :class:`Findings` and :class:`Thresholds`: "ready"
(exit 0), "ready for simulation only" (exit 1) or "not ready" (exit 2), each reason a sentence
saying what to do. The measurements that fill the findings are :mod:`devices.doctor_probes`.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Final

from game.params import T_LOC_S

READY: Final = "ready"
SIMULATION_ONLY: Final = "ready for simulation only"
NOT_READY: Final = "not ready"
EXIT_CODES: Final = {READY: 0, SIMULATION_ONLY: 1, NOT_READY: 2}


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
