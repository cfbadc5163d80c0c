"""``haptinet bench loop``: what a tick of the device agent's 1 kHz loop costs; how late it runs.

1. **Per-tick CPU, split into its parts** (in-process, virtual time, deterministic): the real
   ``HapticLoop`` + ``SimDriver`` + trial recorder, its states pickled and sent over a real Pipe,
   in three cases (1 user CVMP; 3 users CVMP; 3 users ILMP — haptic, R = 10 N, partner packets
   30 ms old every 10 ms). The measurement is ``bench/loop_tick.py``, run in a fresh process per
   source tree; with ``--baseline REV`` the same script also runs in a git worktree of REV,
   interleaved with the current tree's runs, so "before" and "after" share the machine and the
   hour. The total is ``time.process_time`` of an un-instrumented run; the parts come from a
   second run with ``perf_counter_ns`` timers wrapped around the components' methods (bench
   only: nothing in the production code is instrumented).
2. **Live lateness**: a local ``haptinet serve`` on 127.0.0.1 and three real agent processes
   (simulated people on simulated robots) in a haptic ILMP room on 30-ms links, one trial of
   ``--seconds``; from each agent's 1 kHz log: lateness p50/p99/max, ticks > 1 ms late, ticks
   skipped; and the agent's own run summary from its stderr. Scenarios: (a) idle, (b) a CPU hog
   on every core, (c) one agent's loop and network process confined to one core with a hog (a
   small PC), (d) as (b) with every loop process at SCHED_FIFO 80, set from outside, (e) as (b)
   with the agents asking for real-time themselves (``--realtime auto``). Where the agent has
   ``--realtime``, a-d run it with ``--realtime off``, so that the bench alone decides.

Every process this starts (server, agents, hogs) is bounded in time and killed on the way out.

Here: the command (its checks, the JSON result and the table). Part 1 is
:mod:`bench.loop_cpu` (its worker :mod:`bench.loop_tick`), part 2 :mod:`bench.loop_live` (the
processes it starts and pins: :mod:`bench.loop_procs`).
"""

from __future__ import annotations

import argparse
import asyncio
import os
import signal
import tempfile
import time
from pathlib import Path
from types import FrameType
from typing import Any

from bench.common import machine_info, publish
from bench.loop_cpu import PART_NAMES, TARGET_CPU_RATIO, tick_cpu
from bench.loop_live import LATE_MS, SCENARIOS, TARGET_P99_MS, live


# -- the command --------------------------------------------------------------------------------
def _parse_scenarios(text: str) -> list[str]:
    if text.strip().lower() in ("", "none"):
        return []
    ids = [x.strip().lower() for x in text.split(",") if x.strip()]
    bad = [x for x in ids if x not in SCENARIOS]
    if bad:
        raise SystemExit(
            f"haptinet bench loop: unknown scenario(s) {', '.join(bad)}; choose from "
            f"{','.join(SCENARIOS)} (or none)"
        )
    return ids


def _command(args: argparse.Namespace) -> str:
    parts = [
        "haptinet bench loop",
        f"--seconds {args.seconds:g}",
        f"--scenarios {args.scenarios}",
        f"--ticks {args.ticks}",
        f"--repeats {args.repeats}",
    ]
    if args.baseline:
        parts.append(f"--baseline {args.baseline}")
    return " ".join(parts)


def run(args: argparse.Namespace) -> int:
    if args.seconds <= 0 or args.ticks < 100 or args.repeats < 1:
        raise SystemExit(
            "haptinet bench loop: --seconds must be > 0, --ticks ≥ 100 and --repeats ≥ 1"
        )
    scenarios = _parse_scenarios(args.scenarios)

    def on_term(_signum: int, _frame: FrameType | None) -> None:
        raise SystemExit(143)  # unwinds through the finally blocks that kill what we started

    previous = signal.signal(signal.SIGTERM, on_term)
    t0 = time.time()
    try:
        cpu = tick_cpu(args.ticks, args.repeats, args.baseline)
        with tempfile.TemporaryDirectory(prefix="haptinet-bench-loop-") as tmp:
            lv = asyncio.run(live(args.seconds, scenarios, Path(tmp))) if scenarios else None
    finally:
        signal.signal(signal.SIGTERM, previous)
    machine = machine_info()
    machine["load_avg_at_end"] = [round(x, 2) for x in os.getloadavg()]
    result: dict[str, Any] = {
        "benchmark": "loop",
        "command": _command(args),
        "machine": machine,
        "target": {
            "cpu_ratio_at_most": TARGET_CPU_RATIO,
            "fifo_hog_p99_ms_at_most": TARGET_P99_MS,
            "fifo_hog_skipped_ticks": 0,
        },
        "tick_cpu": cpu,
        "live": lv,
        "wall_s": round(time.time() - t0, 1),
    }
    publish("loop", result, args.out, args.json, None, lambda: _table(result))
    return 0


def _notes(r: dict[str, Any]) -> str:
    out = []
    if r.get("role"):
        out.append(str(r["role"]))
    ls = r.get("loop_sched") or {}
    if "policy" in ls:
        prio = f" {ls['priority']}" if ls["priority"] else ""
        nice = f" nice {ls['nice']}" if ls["nice"] else ""
        out.append(f"loop {ls['policy']}{prio}{nice} on cpus {','.join(map(str, ls['cpus']))}")
    if r.get("loop_cpu_us_per_tick") is not None:
        out.append(f"loop CPU {r['loop_cpu_us_per_tick']:.0f} µs/tick")
    if r.get("sched_fifo"):
        out.append(f"FIFO from outside: {r['sched_fifo']}")
    if r.get("exit_code") != 0:
        out.append(f"exit code {r.get('exit_code')}")
    return "; ".join(out)


def _table(result: dict[str, Any]) -> None:
    cpu = result["tick_cpu"]
    cases = list(cpu["cases"].values())

    def line(label: str, values: list[float], fmt: str = "13.2f") -> None:
        print(f"  {label:30}" + "".join(format(v, fmt) for v in values))

    print(f"per-tick CPU of the 1 kHz loop (µs; {cpu['ticks']} ticks, best of {cpu['repeats']})")
    print(f"  {'':30}" + "".join(f"{c:>13}" for c in cpu["cases"]))
    for key, name in PART_NAMES.items():
        line(name, [r["current"]["parts_us"][key] for r in cases])
    line("sum of parts (instrumented)", [r["current"]["parts_sum_us"] for r in cases])
    line("total (un-instrumented)", [r["current"]["total_us"] for r in cases])
    line("total without the sim", [r["current"]["without_sim_us"] for r in cases])
    line("ILMP planning (network proc.)", [r["current"]["planning_us"] for r in cases])
    line("loop + planning", [r["current"]["with_planning_us"] for r in cases])
    if all("baseline" in r for r in cases):
        rev = cpu["sources"]["baseline"]["rev"]
        line(f"baseline {rev}: total", [r["baseline"]["total_us"] for r in cases])
        line(f"baseline {rev}: without sim", [r["baseline"]["without_sim_us"] for r in cases])
        line("ratio now / baseline", [r["ratio"] for r in cases], "13.3f")
        line("ratio without the sim", [r["ratio_without_sim"] for r in cases], "13.3f")
        line("ratio, loop + planning", [r["ratio_with_planning"] for r in cases], "13.3f")
        print(f"  (target: ratio ≤ {TARGET_CPU_RATIO})")
    lv = result["live"]
    if not lv:
        return
    print(f"\nlive loop lateness, {lv['seconds']:g}-s trial, 3 agents (ms; late: > {LATE_MS:g} ms)")
    cols = ("p50", "p99", "max", "late", "skipped", "ticks")
    print(f"  {'':3}{'agent':>6} " + " ".join(f"{c:>7}" for c in cols) + "  notes")
    for sc in lv["scenarios"]:
        for r in sc["agents"]:
            note = _notes(r)
            if "error" in r:
                print(f"  {sc['id']:3}{r['slot']:6d}  {r['error'][:60]}")
                continue
            print(
                f"  {sc['id']:3}{r['slot']:6d} {r['p50_ms']:7.3f} {r['p99_ms']:7.3f} "
                f"{r['max_ms']:7.3f} {r['late_ticks']:7d} {r['skipped_ticks']:7d} "
                f"{r['ticks']:7d}  {note}"
            )
        if "machine_busy_pct" in sc:
            print(
                f"     machine busy {sc['machine_busy_pct']:.0f} % during the trial, "
                f"{sc['others_busy_pct']:.0f} % of it not ours; hogs: {sc['hogs']}"
            )
        if "target_met" in sc:
            print(
                f"     SCHED_FIFO {sc['sched_fifo']}; target (p99 ≤ {TARGET_P99_MS} ms, no skipped "
                f"tick): {'met' if sc['target_met'] else 'NOT met'}"
            )
    for sid, what in SCENARIOS.items():
        if any(sc["id"] == sid for sc in lv["scenarios"]):
            print(f"  {sid}: {what}")
