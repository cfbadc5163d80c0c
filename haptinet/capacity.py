"""What this PC can carry in ``haptinet demo``, and whether the running loops keep their deadlines.

Three parts, the decisions pure so that tests feed them constructed figures:

* :func:`measure` runs the real terminal of the demo (``HapticLoop`` + ``SimDriver``: haptic
  co-op, ILMP, partners' packets at 100 Hz) in virtual time for a ~1–2 k ticks and takes the CPU
  one tick costs here, and what the rest of the machine was using meanwhile (``/proc/stat``).
* :func:`plan_load` turns that into how many agents the demo runs, and what it says about it.
* :class:`LoopWatch` reads the lobby (``Room.status``, the body of ``GET /api/rooms/{id}``) while
  trials run and says, once per trial and terminal, when a report window shows the loop behind.

All the thresholds are the constants below. Why one module of ~425 lines: the three parts
judge the same loop by these shared thresholds and sentences, which are tuned together here.
"""

from __future__ import annotations

import math
import os
import time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any, Final

#: The terminal's loop rate.
RATE_HZ: Final = 1000.0
#: A terminal sends its report every 1000 deadlines (1 s on its clock); ``late_ticks`` counts the
#: ticks of those that ran > 1 ms late plus the ones an overrun skipped, so a window is 1000 ticks.
REPORT_TICKS: Final = 1000

#: Share of the free cores the agents' 1 kHz loop processes may use together. The rest is for
#: what runs beside them: the server (relay, referee, records), each agent's network process
#: (~100 states/s out, ~200 partner packets/s in) and the OS — in a 3-agent demo on a 2-core VM,
#: each loop process took 21 % of a core, each network process 8 % and the server 12 %, so the
#: rest adds ~60 % to the loops. A loop that sleeps to its deadline also needs an idle core at
#: the moment it wakes; past about half the cores, wake-ups queue behind each other and lateness
#: grows long before the CPU is full.
LOOP_BUDGET: Final = 0.5
#: A haptic co-op needs two people; fewer agents than this is not the demo any more.
MIN_AGENTS: Final = 2

#: A report window with more late ticks than this share is behind.
LATE_SHARE_WARN: Final = 0.05
#: ... or with a p99 lateness above this (ms): one tick late by a full period.
P99_WARN_MS: Final = 1.0
#: ... or whose measured link delay exceeds the emulated one by more than this (ms): the relay
#: and the partners' loops add a few ms on a healthy machine; beyond this the partners' states
#: are old because a process on this machine was late, not because the link is.
LINK_EXCESS_WARN_MS: Final = 10.0
#: A trial with at least this share of its judged windows behind makes the demo run one agent
#: fewer (down to :data:`MIN_AGENTS`), unless the operator pinned the number.
STEP_DOWN_SHARE: Final = 0.5

NOT_VALID: Final = "figures from this machine are not valid measurements"
WHAT_IT_MEANS: Final = f"forces are rendered late: {NOT_VALID}"
#: When only the link is late: the relay (server) or a network process did not get the CPU.
LINK_MEANS: Final = (
    f"partners' states arrive later than the emulated link, so the predictor bridges the wrong "
    f"delay (the server or the agents' network processes are short of CPU): {NOT_VALID}"
)


def what_to_do(agents: int) -> str:
    fewer = f", fewer agents (`haptinet demo --agents {agents - 1}`)" if agents > MIN_AGENTS else ""
    return f"run `haptinet doctor`{fewer}, or use a quieter machine"


# -- measuring ----------------------------------------------------------------------------------
@dataclass(frozen=True)
class Capacity:
    """One terminal's cost on this PC and the cores it would run on."""

    #: CPU time one tick of the demo's terminal takes (s).
    tick_cpu_s: float
    #: Wall time per tick over the same run (s); ≥ ``tick_cpu_s`` unless the clock is coarse.
    tick_wall_s: float
    ticks: int
    #: Cores this process may run on (``os.sched_getaffinity``).
    cores: int
    #: What everything else on those cores used during the measurement, in cores (NaN: unknown).
    others_busy_cores: float = math.nan

    @property
    def free_cores(self) -> float:
        busy = self.others_busy_cores
        if not math.isfinite(busy):
            return float(self.cores)
        return max(0.0, self.cores - busy)

    @property
    def loop_core_share(self) -> float:
        """One 1 kHz loop's CPU, as a share of one core."""
        return self.tick_cpu_s * RATE_HZ


def available_cores() -> list[int]:
    try:
        return sorted(os.sched_getaffinity(0))
    except (AttributeError, OSError):
        return list(range(os.cpu_count() or 1))


def _cpu_ticks(cores: Sequence[int]) -> tuple[int, int] | None:
    """(busy, total) clock ticks of ``cores`` from /proc/stat; None where there is none."""
    want = {f"cpu{c}" for c in cores}
    busy = total = 0
    try:
        with open("/proc/stat") as f:
            for line in f:
                parts = line.split()
                if parts and parts[0] in want:
                    # user nice system idle iowait irq softirq steal (guest is inside user)
                    v = [int(x) for x in parts[1:9]]
                    v += [0] * (8 - len(v))
                    busy += v[0] + v[1] + v[2] + v[5] + v[6] + v[7]
                    total += sum(v)
    except (OSError, ValueError):
        return None
    return (busy, total) if total else None


def _demo_loop(seed: int) -> tuple[Any, Any]:
    """The demo's terminal (slot 0 of a 3-user haptic co-op with the ILMP) on a virtual clock."""
    from devices.agent import messages as m
    from devices.agent.device_spec import DeviceSpec
    from devices.agent.haptic_loop import HapticLoop
    from devices.agent.sim_driver import SimDriver

    out: list[Any] = []
    spec = DeviceSpec(seed=seed)
    core = HapticLoop(SimDriver(spec), out.append, device_text=spec.describe())
    core.handle((m.WELCOME, "capacity", 0, 3), 0.0)
    core.handle((m.OFFSET, 0.0), 0.0)
    core.handle((m.LINK, True), 0.0)
    return core, out


def measure(ticks: int = 1500, warmup_ticks: int = 200, seed: int = 1) -> Capacity:
    """Run the demo's terminal for ``warmup_ticks`` + ``ticks`` in virtual time; CPU per tick.

    Everything a tick of the real loop does is here except the pipe to the network process
    (messages go to a list): partners' packets every 10 ticks from two partners 34.5/40.1 ms away,
    a heartbeat every 25 ticks, the ILMP (its per-packet MLP step too, which an agent's
    network process makes), the safety layer, the simulated person and robot.
    """
    from devices.agent import messages as m
    from devices.agent.loop_trial import start_from_wire
    from devices.agent.partner_plans import PartnerPlans
    from game.state import TerminalState

    core, out = _demo_loop(seed)
    period = 1.0 / RATE_HZ
    total = warmup_ticks + ticks
    t_start = 1.0
    t0 = t_start + 0.01  # a short countdown, then the trial renders for every measured tick
    start: m.StartWire = (
        m.START, 1, t0, (total + 100) * period, "haptic", 3, 0, 10.0, "ilmp", "multisine",
        seed, 0.0, "gain", False,
    )  # fmt: skip
    core.handle(start, t_start)
    planner = PartnerPlans(start_from_wire(start))
    ages = {1: 0.0345, 2: 0.0401}
    cores = available_cores()
    cpu_a = wall_a = 0.0
    stat_a: tuple[int, int] | None = None
    for k in range(total + 10):
        if k == 10 + warmup_ticks:
            cpu_a, wall_a = time.thread_time(), time.perf_counter()
            stat_a = _cpu_ticks(cores)
        t = t_start + k * period
        if k % 25 == 0:
            core.handle((m.HB,), t)
        if k % 10 == 0:
            for slot, age in ages.items():
                # The ILMP's MLP step, as the network process makes it on arrival (in this
                # thread, so its CPU counts: the demo's agents share this machine).
                packet = TerminalState(slot, k, t - age, 0.0, 0.0, 0.0, 0.0, 0.0, 0)
                plans = planner.plans(packet, t, 0.0)
                core.handle((m.PARTNER, *packet, plans), t)
        core.tick(t, 0.0)
        if len(out) > 4096:
            out.clear()
    cpu = time.thread_time() - cpu_a
    wall = time.perf_counter() - wall_a
    stat_b = _cpu_ticks(cores)
    if core.terminal is None or core.trial is None:
        raise RuntimeError("the capacity run's trial ended early: the estimate would be wrong")
    others = math.nan
    if stat_a is not None and stat_b is not None and wall > 0.0:
        busy_cores = (stat_b[0] - stat_a[0]) / os.sysconf("SC_CLK_TCK") / wall
        others = max(0.0, busy_cores - cpu / wall)
    return Capacity(cpu / ticks, wall / ticks, ticks, len(cores), others)


# -- deciding the load --------------------------------------------------------------------------
@dataclass(frozen=True)
class LoadPlan:
    agents: int
    wanted: int
    #: The loops' CPU with ``agents``, as a share of the free cores.
    loop_share: float
    #: Whether ``agents`` loops fit in :data:`LOOP_BUDGET` of the free cores.
    fits: bool
    #: What the demo prints about it, in order.
    lines: tuple[str, ...]


def loops_share(cap: Capacity, agents: int) -> float:
    free = cap.free_cores
    need = agents * cap.loop_core_share
    return need / free if free > 0 else math.inf


def plan_load(cap: Capacity, wanted: int = 3, forced: bool = False) -> LoadPlan:
    """How many agents to run. ``forced``: the operator named the number; keep it, but say so."""
    share = loops_share(cap, wanted)
    busy = cap.others_busy_cores
    if math.isfinite(busy) and busy >= 0.05:
        cores = (
            f"the {cap.free_cores:.1f} core(s) left of {cap.cores} (others are using {busy:.1f})"
        )
    else:
        cores = f"{cap.cores} core(s)"
    head = (
        f"this PC: one terminal tick costs {cap.tick_cpu_s * 1e6:.0f} µs of CPU; "
        f"{wanted} agents need ~{share * 100:.0f} % of {cores}"
    )
    lines = [head]
    agents = wanted
    if not forced and share > LOOP_BUDGET:
        fitting = [
            n for n in range(wanted - 1, MIN_AGENTS - 1, -1) if loops_share(cap, n) <= LOOP_BUDGET
        ]
        agents = fitting[0] if fitting else max(MIN_AGENTS, min(wanted, MIN_AGENTS))
    share_n = loops_share(cap, agents)
    fits = share_n <= LOOP_BUDGET and cap.loop_core_share < 1.0
    budget = f"{LOOP_BUDGET * 100:.0f} %"
    if agents < wanted:
        lines.append(
            f"too much for this PC (loops may use {budget}): running {agents} agents in a "
            f"{agents}-user room (~{share_n * 100:.0f} %) instead of {wanted}; the ILMP and the "
            f"links are unchanged (`--agents {wanted}` runs {wanted} anyway)"
        )
    if cap.loop_core_share >= 1.0:
        lines.append(
            f"one tick takes longer than the 1-ms period here: no terminal can keep 1 kHz on this "
            f"PC; the demo runs, but {WHAT_IT_MEANS}"
        )
    elif not fits:
        lines.append(
            f"this PC cannot carry {agents} agents at 1 kHz (~{share_n * 100:.0f} % of the free "
            f"cores, {budget} is the limit): the demo runs, but expect late ticks; {WHAT_IT_MEANS}"
        )
    lines.append(
        f"load: {agents} agent(s), loops sleep to each deadline (no spin), no 3D view "
        "unless you open one; whether the deadlines hold is watched while trials run"
    )
    return LoadPlan(agents, wanted, share_n, fits, tuple(lines))


# -- watching the loops -------------------------------------------------------------------------
@dataclass(frozen=True)
class Window:
    """One report window of one terminal, as the lobby shows it."""

    late_ticks: int
    p99_ms: float
    link_delay_ms: float | None
    #: The emulated one-way delay of the terminal's links (mean over its partners), ms.
    emulated_ms: float | None
    ticks: int = REPORT_TICKS

    @property
    def late_share(self) -> float:
        return min(1.0, self.late_ticks / self.ticks) if self.ticks > 0 else 0.0

    @property
    def loop_behind(self) -> bool:
        return self.late_share > LATE_SHARE_WARN or self.p99_ms > P99_WARN_MS

    @property
    def link_excess_ms(self) -> float | None:
        if self.link_delay_ms is None or self.emulated_ms is None:
            return None
        return self.link_delay_ms - self.emulated_ms


def behind(w: Window) -> list[str]:
    """Why this window shows the loop behind (empty: it kept up)."""
    why: list[str] = []
    if w.late_share > LATE_SHARE_WARN:
        why.append(
            f"{w.late_share * 100:.0f} % of ticks late (limit {LATE_SHARE_WARN * 100:.0f} %)"
        )
    if w.p99_ms > P99_WARN_MS:
        why.append(f"lateness p99 {w.p99_ms:.1f} ms (limit {P99_WARN_MS:g} ms)")
    excess = w.link_excess_ms
    if excess is not None and excess > LINK_EXCESS_WARN_MS:
        assert w.link_delay_ms is not None and w.emulated_ms is not None
        why.append(
            f"partners' states {w.link_delay_ms:.0f} ms old on a {w.emulated_ms:.1f}-ms link"
        )
    return why


@dataclass
class Tally:
    """One terminal's judged report windows (for a trial or the whole run)."""

    windows: int = 0
    behind: int = 0
    late_ticks: int = 0
    ticks: int = 0
    worst_p99_ms: float = 0.0
    delays_ms: list[float] = field(default_factory=list)

    def add(self, w: Window, was_behind: bool) -> None:
        self.windows += 1
        self.behind += was_behind
        self.late_ticks += w.late_ticks
        self.ticks += w.ticks
        self.worst_p99_ms = max(self.worst_p99_ms, w.p99_ms)
        if w.link_delay_ms is not None:
            self.delays_ms.append(w.link_delay_ms)

    @property
    def late_share(self) -> float:
        return min(1.0, self.late_ticks / self.ticks) if self.ticks else 0.0

    @property
    def mean_delay_ms(self) -> float | None:
        return sum(self.delays_ms) / len(self.delays_ms) if self.delays_ms else None


class LoopWatch:
    """Feeds on the lobby (``Room.status``); warns once per trial and terminal when behind.

    Only windows wholly inside a trial's rendering are judged: the countdown is when a trial is
    built (the first ILMP load included), with the motor held at zero, and its stall is no force
    rendered late.
    """

    def __init__(self, emulated_ms: Sequence[float | None], report_s: float = 1.0) -> None:
        #: One entry per terminal: its links' emulated one-way delay (ms).
        self.emulated_ms = list(emulated_ms)
        self.report_s = report_s
        self._seen: dict[int, float] = {}
        self._warned: set[tuple[int, int]] = set()
        self.trials: dict[int, list[Tally]] = {}
        self.run = [Tally() for _ in emulated_ms]

    def feed(self, status: Mapping[str, Any], now_s: float) -> list[str]:
        """One look at the lobby at server time ``now_s``; returns the warning lines to print."""
        trial = status.get("trial")
        if not trial:
            return []
        number = int(trial["number"])
        t0 = None
        lines: list[str] = []
        for term in status.get("terminals", []):
            slot = int(term["slot"])
            rep = term.get("report") or {}
            t_s = rep.get("t_s")
            if t_s is None or self._seen.get(slot) == t_s or slot >= len(self.run):
                continue
            self._seen[slot] = t_s
            if t0 is None:
                # game_t_s = now − t0 on the server clock; the report's t_s is on that clock too.
                t0 = now_s - float(trial["game_t_s"])
            if t_s - self.report_s < t0:
                continue
            w = Window(
                int(rep.get("late_ticks") or 0),
                float(rep.get("loop_p99_ms") or 0.0),
                rep.get("link_delay_ms"),
                self.emulated_ms[slot],
            )
            why = behind(w)
            tallies = self.trials.setdefault(number, [Tally() for _ in self.run])
            tallies[slot].add(w, bool(why))
            self.run[slot].add(w, bool(why))
            if why and (number, slot) not in self._warned:
                self._warned.add((number, slot))
                lines.append(warning_line(number, slot, w, len(self.run)))
        return lines

    def trial_tallies(self, number: int) -> list[Tally]:
        return self.trials.get(number, [Tally() for _ in self.run])


def step_down(tallies: Sequence[Tally], agents: int) -> bool:
    """Whether a trial's windows say the demo should run one agent fewer."""
    windows = sum(t.windows for t in tallies)
    if agents <= MIN_AGENTS or windows == 0:
        return False
    return sum(t.behind for t in tallies) >= STEP_DOWN_SHARE * windows


def warning_line(trial: int, slot: int, w: Window, agents: int) -> str:
    means = WHAT_IT_MEANS if w.loop_behind else LINK_MEANS
    return (
        f"  !! trial {trial}, terminal {slot} falls behind: {'; '.join(behind(w))}.\n"
        f"     {means[0].upper()}{means[1:]}. What to do: {what_to_do(agents)}."
    )


def summary_lines(run: Sequence[Tally], emulated_ms: Sequence[float | None]) -> list[str]:
    """The end of the demo: per terminal, and whether this PC carried the load."""
    lines = [f"loops of {len(run)} agents over the run (report windows during trials):"]
    for slot, (t, emu) in enumerate(zip(run, emulated_ms, strict=True)):
        if not t.windows:
            lines.append(f"  terminal {slot}: no report window during a trial")
            continue
        d = t.mean_delay_ms
        link = f"link {d:.1f} ms" if d is not None else "link —"
        if emu is not None:
            link += f" on {emu:.1f} ms emulated"
        lines.append(
            f"  terminal {slot}: {t.late_share * 100:.1f} % of ticks late, worst p99 "
            f"{t.worst_p99_ms:.2f} ms, {t.behind} of {t.windows} windows behind; {link}"
        )
    windows = sum(t.windows for t in run)
    bad = sum(t.behind for t in run)
    if not windows:
        lines.append("no trial ran long enough to judge the loops")
    elif bad == 0:
        lines.append(f"this PC carried {len(run)} agents at 1 kHz")
    else:
        lines.append(
            f"this PC did NOT carry {len(run)} agents at 1 kHz ({bad} of {windows} windows "
            f"behind): {NOT_VALID}; {what_to_do(len(run))}"
        )
    return lines
