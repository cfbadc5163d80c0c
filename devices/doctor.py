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

Here: the command (its options, the run, the report). The findings and the verdict are
:mod:`devices.doctor_findings`, the measurements :mod:`devices.doctor_probes`.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
from dataclasses import asdict
from typing import Any

from devices.agent.realtime import REALTIME_MODES, RealtimeRequest
from devices.argtypes import cpu_core, positive_float, positive_int, spin_us
from devices.doctor_findings import Findings, Verdict, verdict
from devices.doctor_probes import (
    http_base,
    measure_loop_cost,
    measure_server,
    measure_timer,
    read_clocksource,
    read_governor,
    rights_of,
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
