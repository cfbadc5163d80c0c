"""``haptinet bench …``: the benchmarks as commands (figures, never timed assertions)."""

from __future__ import annotations

import argparse
import importlib
from pathlib import Path
from typing import Any, Protocol

from harness.parallel import default_workers

#: ``haptinet bench NAME`` → ``bench/NAME.py`` (its ``add_arguments`` and ``run``).
COHORT_STUDIES: dict[str, str] = {
    "conditions": "Fig. 1C-E: Solo / Visual co-op / Haptic co-op, with statistics",
    "intercity": "Fig. 4D-F: baseline → training → post-test over the three intercity links",
    "clinical": "Fig. 5: patients in Solo and Co-op groups, baseline → training",
    "ablation": "the ILMP as the paper built it beside ours, and each of our additions removed",
    "channel": "beyond the paper: 0-150 ms with jitter and loss, gain schedule vs passivity, n=3/6",
    "physiology": "Fig. 2: EEG engagement and sEMG coherence, Solo vs Co-op, on SYNTHETIC signals",
}


class _Study(Protocol):
    def add_arguments(self, parser: argparse.ArgumentParser) -> None: ...
    def run(self, args: argparse.Namespace) -> int: ...


def _study(name: str) -> _Study:
    module: _Study = importlib.import_module(f"bench.{name}")
    return module


def add_bench_parser(sub: Any) -> None:
    p = sub.add_parser(
        "bench",
        help="reproduce the paper's figures and measure speed; writes bench/results/*.json",
        description="Benchmarks. Each prints its table, writes bench/results/<name>.json "
        "(and PNG plots where the paper has a figure).",
    )
    bsub = p.add_subparsers(dest="bench", metavar="BENCHMARK", required=True)

    def common(q: argparse.ArgumentParser) -> None:
        q.add_argument("--json", action="store_true", help="print the result JSON to stdout")
        q.add_argument(
            "--out", type=Path, default=None, help="results directory (default: bench/results)"
        )
        q.add_argument("--workers", type=int, default=default_workers(), help="worker processes")
        q.add_argument("--seed", type=int, default=2026, help="cohort seed")
        q.add_argument("--groups", type=int, default=10, help="simulated triads (default: 10)")
        q.add_argument("--seconds", type=float, default=20.0, help="trial length (default: 20)")
        q.add_argument("--no-plot", action="store_true", help="skip the PNG")

    c = bsub.add_parser("consistency", help="Fig. 1B: resultant force with 1, 2, 3 users")
    common(c)
    c.add_argument(
        "--resistances", default="4,10,20", help="resistance levels in N (default: 4,10,20)"
    )
    c.add_argument(
        "--predictor",
        default="cvmp",
        help="compensation on the 0-ms links (default: cvmp — at 100 Hz, NMP's sample-and-hold "
        "alone lags partners by 5 ms on average, which shows up as extra force)",
    )
    c.set_defaults(func=_run_consistency)

    # The cohort studies (Fig. 1C-E, 4D-F, 5): each module adds its own options
    # (``add_arguments``) to the common ones and runs with ``run(args)``.
    for name, text in COHORT_STUDIES.items():
        q = bsub.add_parser(name, help=text)
        common(q)
        _study(name).add_arguments(q)
        q.set_defaults(func=lambda a, n=name: _study(n).run(a))

    lat = bsub.add_parser("latency", help="Fig. 3D-F: predictors vs delay")
    common(lat)
    lat.add_argument(
        "--predictors", default="nmp,cvmp,ilmp", help="comma list (default: nmp,cvmp,ilmp)"
    )
    lat.add_argument(
        "--extra",
        default="intercity,100",
        help="extra conditions: intercity (the paper's 3 links), 100 (stress), or none",
    )
    lat.add_argument("--population-seed", type=int, default=None, help="cohort (default: --seed)")
    lat.add_argument("--trajectory-seed", type=int, default=None, help="targets (default: --seed)")
    lat.add_argument("--delays-ms", default="0,10,30,50", help="comma list (default: 0,10,30,50)")
    lat.add_argument("--resistance", type=float, default=10.0, help="N (default: 10)")
    lat.add_argument("--model", type=Path, default=None, help="ILMP model (default: shipped)")
    lat.add_argument(
        "--velocity-cutoff-hz",
        type=float,
        default=None,
        help="the robots' velocity-estimate low-pass (default: 80 Hz)",
    )
    lat.add_argument(
        "--jitter-ms", type=float, default=0.0, help="add jitter (SD) to every link (default: 0)"
    )
    lat.set_defaults(func=_run_latency)

    s = bsub.add_parser("speed", help="CPU per terminal tick; virtual-time speed-up")
    s.add_argument("--json", action="store_true")
    s.add_argument("--out", type=Path, default=None)
    s.add_argument("--repeat", type=int, default=3, help="timing repeats (best is kept)")
    s.set_defaults(func=_run_speed)

    r = bsub.add_parser(
        "relay",
        help="latency the server adds to a relayed packet; agents' 1 kHz loop lateness",
        description="Starts a server process on loopback, scripted terminals and real agents; "
        "writes bench/results/relay.json.",
    )
    r.add_argument("--json", action="store_true")
    r.add_argument("--out", type=Path, default=None)
    r.add_argument("--terminals", default="3,30", help="scripted terminal counts (default 3,30)")
    r.add_argument("--seconds", type=float, default=10.0, help="per measurement (default 10)")
    r.set_defaults(func=_run_relay)

    lp = bsub.add_parser(
        "loop",
        help="the device agent's 1 kHz loop: per-tick CPU by part; live lateness under load",
        description="(1) Per-tick CPU of the agent's loop (HapticLoop + simulated robot + "
        "recorder + pipe) in virtual time, split into its parts, for 1 user CVMP, 3 users CVMP "
        "and 3 users ILMP; with --baseline, the same measurement of another git revision in the "
        "same run. (2) Live lateness: a local server (127.0.0.1) and 3 real agents in a haptic "
        "ILMP room on 30-ms links, one trial per scenario: a idle; b a CPU hog on every core; "
        "c agent 0's loop and network process confined to one core with a hog (a small PC); "
        "d as b with the loop processes at SCHED_FIFO, set by the bench (needs root or rtprio); "
        "e as b with the agents' own --realtime auto; f a real terminal's settings on agent 0 "
        "(--realtime auto --spin-us 500 --cpu 1), its partners at normal priority, a hog per "
        "core. Hogs and agents are bounded in time and "
        "killed at the end. Writes bench/results/loop.json.",
    )
    lp.add_argument("--json", action="store_true", help="print the result JSON to stdout")
    lp.add_argument("--out", type=Path, default=None, help="results dir (default bench/results)")
    lp.add_argument(
        "--seconds", type=float, default=60.0, help="trial length per scenario (default 60)"
    )
    lp.add_argument(
        "--scenarios",
        default="a,b,c,d",
        help="comma list of a,b,c,d,e,f, or none for the CPU part only (default a,b,c,d)",
    )
    lp.add_argument(
        "--baseline",
        default=None,
        metavar="REV",
        help="also measure the per-tick CPU of git revision REV (checked out in a temporary "
        "worktree, removed afterwards), e.g. the commit before an optimisation",
    )
    lp.add_argument(
        "--ticks", type=int, default=5000, help="ticks per CPU measurement (default 5000)"
    )
    lp.add_argument(
        "--repeats", type=int, default=3, help="CPU measurement repeats per tree (best kept; 3)"
    )
    lp.set_defaults(func=_run_loop)

    dv = bsub.add_parser(
        "device",
        help="the serial driver: host CPU per frame; round trip command → applied force",
        description="(1) Host-side CPU per tick of the serial driver's read + command (decode, "
        "session state machine, encode + write), in virtual time over a replayed emulated board "
        "and live against the pty emulator process (`haptinet device emulate`), split into "
        "parts. (2) Round trip from the host's send of command k to the first state carrying "
        "it (host clock), and the board's own age of k then (board clock), in the 1 kHz loop "
        "and polled; p50/p99/max with lost and corrupt frames; a second scenario with "
        "--corrupt. Loopback (pty) only; the emulator processes are ended at the end. About "
        "25 s with the defaults. Writes bench/results/device.json.",
    )
    dv.add_argument("--json", action="store_true", help="print the result JSON to stdout")
    dv.add_argument("--out", type=Path, default=None, help="results dir (default bench/results)")
    dv.add_argument(
        "--seconds", type=float, default=5.0, help="1 kHz ticks per live scenario (default 5 s)"
    )
    dv.add_argument(
        "--corrupt",
        type=float,
        default=0.01,
        metavar="P",
        help="second live scenario: this share of bytes corrupted each way (0.01; 0: none)",
    )
    dv.add_argument("--ticks", type=int, default=3000, help="virtual-time ticks (default 3000)")
    dv.add_argument("--repeats", type=int, default=3, help="virtual-time repeats (best kept; 3)")
    dv.add_argument(
        "--pings", type=int, default=150, help="polled round trips per scenario (default 150)"
    )
    dv.add_argument("--seed", type=int, default=1, help="the emulated board's seed (1)")
    dv.add_argument(
        "--realtime",
        choices=("fifo", "off"),
        default="fifo",
        help="fifo: the emulator (a board has its own processor) and the driver's loop at "
        "SCHED_FIFO when this user may (root or rtprio; what was granted is in the JSON); "
        "off: both at normal priority, starved by whatever else runs (default fifo)",
    )
    dv.set_defaults(func=_run_device)


def add_loadtest_parser(sub: Any) -> None:
    """``haptinet loadtest`` (a top-level command: it is a capacity test, not a paper figure)."""
    q = sub.add_parser(
        "loadtest",
        help="capacity of one server process: many light terminals at 100 Hz on loopback",
        description="Starts a server process on loopback, rooms through the API, light packet "
        "generators (worker processes) and optionally real simulated agents; measures the latency "
        "the server adds to each relayed packet, drops, server CPU and the referee tick. Writes "
        "bench/results/load.json and load.png. Bounded in time; loopback only.",
    )
    q.add_argument("--terminals", type=int, default=60, help="light terminals (default 60)")
    q.add_argument(
        "--sweep", default=None, help="comma list of terminal counts, e.g. 60,150,300,450,600"
    )
    q.add_argument("--users-per-room", type=int, default=3, help="room size K (default 3)")
    q.add_argument("--seconds", type=float, default=10.0, help="measured seconds per point (10)")
    q.add_argument("--warmup", type=float, default=1.0, help="unmeasured seconds first (1)")
    q.add_argument("--workers", type=int, default=2, help="load-generator processes (2)")
    q.add_argument(
        "--trial-seconds",
        type=float,
        default=None,
        metavar="S",
        help="a soak: trials of S seconds one after the other (1 s rest) instead of one trial "
        "outlasting the run; states are sent inside trials only. E.g. --seconds 600 "
        "--trial-seconds 30 for the 10-minute memory check",
    )
    q.add_argument(
        "--full-physics",
        type=int,
        default=0,
        metavar="M",
        help="also M rooms of real `haptinet agent` processes; their force error is checked",
    )
    q.add_argument(
        "--no-pin",
        action="store_true",
        help="do not pin the server to core 0 and the generator to the other cores",
    )
    q.add_argument(
        "--baseline",
        default=None,
        metavar="REV",
        help="also measure the server of revision REV (a git worktree, removed afterwards) at "
        "every count, alternating with this tree's: before and after from one run, since this "
        "machine's speed varies from day to day (light terminals only; REV must have "
        "`loadtest --json`)",
    )
    q.add_argument("--json", action="store_true", help="print the result JSON to stdout")
    q.add_argument("--out", type=Path, default=None, help="results dir (default bench/results)")
    q.add_argument("--no-write", action="store_true", help="write no load.json / load.png")
    q.set_defaults(func=_run_loadtest)


def _run_loadtest(args: argparse.Namespace) -> int:
    from bench.loadtest import run

    return run(args)


def _run_consistency(args: argparse.Namespace) -> int:
    from bench.consistency import run

    return run(args)


def _run_device(args: argparse.Namespace) -> int:
    from bench.device import run

    return run(args)


def _run_latency(args: argparse.Namespace) -> int:
    from bench.latency import run

    return run(args)


def _run_loop(args: argparse.Namespace) -> int:
    from bench.loop import run

    return run(args)


def _run_relay(args: argparse.Namespace) -> int:
    from bench.relay import run

    return run(args)


def _run_speed(args: argparse.Namespace) -> int:
    from bench.speed import run

    return run(args)
