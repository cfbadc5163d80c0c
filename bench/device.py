"""``haptinet bench device``: what the serial driver costs the host, and its round trip.

1. **Host-side cost per frame**: CPU per tick of the driver's ``read()`` + ``command_force()``
   (decode the states that came, run the session, encode and write one command), in virtual
   time over a replayed :class:`~devices.serial.virtual_port.VirtualPort` session (exact,
   deterministic work; :mod:`bench.device_virtual`) and live against the pty emulator process
   (:mod:`bench.device_live`), split into port read / decode / host / encode / port write.
2. **Round trip command → applied force** as the driver measures it against the emulator: host
   send of command k → first state with ``cmd_seq ≥ k`` (host clock), and the board's own age
   of k in it (board clock), in the 1 kHz loop and polled; p50 / p99 / max, lost and corrupt
   frames. A second scenario repeats it on a line with 1 % of bytes corrupted each way.

Loopback only (a pty); each emulator process is bounded by its own ``--seconds`` and
terminated at the end of its scenario.
"""

from __future__ import annotations

import argparse
import os
import sys
from typing import Any, Final

from bench.common import machine_info, publish
from bench.device_host import PART_NAMES, PARTS
from bench.device_virtual import virtual_cost

#: Outside figures to set ours beside (where they come from is in ``bench/README.md``).
ANCHORS: Final = {
    "state_rate_hz": {"value": 1000, "source": "issue 13: device → host at 1 kHz"},
    "usb_fs_cdc_acm_round_trip_ms": {
        "value": [1.0, 2.0],
        "source": "commonly reported for USB full-speed CDC-ACM (1-ms frames, one each way)",
    },
    "tick_budget_us": {
        "value": 500,
        "source": "devices/serial/driver.py: what a 1-ms tick may spend on the device",
    },
}


def _scenarios(corrupt: float) -> dict[str, float]:
    out = {"clean": 0.0}
    if corrupt > 0.0:
        out[f"corrupt_{corrupt:g}"] = corrupt
    return out


def run(args: argparse.Namespace) -> int:
    from bench.device_live import scenario

    if (
        args.seconds <= 0
        or args.ticks < 100
        or args.repeats < 1
        or args.pings < 1
        or not 0 <= args.corrupt < 1
    ):
        raise SystemExit(
            "haptinet bench device: need --seconds > 0, --ticks ≥ 100, --repeats ≥ 1, "
            "--pings ≥ 1 and 0 ≤ --corrupt < 1"
        )
    load_before = os.getloadavg()
    print(f"virtual time: {args.ticks} ticks × {args.repeats} replays …", file=sys.stderr)
    virtual = virtual_cost(args.ticks, args.repeats)
    live: dict[str, Any] = {}
    for name, corrupt in _scenarios(args.corrupt).items():
        print(f"live, {name}: {args.seconds:g} s of 1 kHz ticks on the emulator …", file=sys.stderr)
        row = scenario(args.seconds, corrupt, args.seed, args.pings, args.realtime == "fifo")
        row["corrupt"] = corrupt
        live[name] = row
        refused = {k: v for k, v in row["sched_fifo"].items() if v.startswith("not granted")}
        if refused and args.realtime == "fifo":
            print(
                f"  SCHED_FIFO refused ({refused}): the figures include this PC's load on the "
                "emulator and the loop. Run as root, or grant rtprio in "
                "/etc/security/limits.conf, or say --realtime off to mean it",
                file=sys.stderr,
            )
    result: dict[str, Any] = {
        "command": "haptinet bench device "
        f"--seconds {args.seconds:g} --corrupt {args.corrupt:g} --ticks {args.ticks} "
        f"--repeats {args.repeats} --pings {args.pings} --seed {args.seed} "
        f"--realtime {args.realtime}",
        "machine": machine_info(),
        "load_average": {
            "before": [round(x, 2) for x in load_before],
            "after": [round(x, 2) for x in os.getloadavg()],
        },
        "anchors": ANCHORS,
        "method": (
            "virtual: the driver (SerialDriver + BoardHost) over a replay of what an emulated "
            "board sent it in a recorded VirtualPort run (the host writes the same bytes, "
            "checked), so the board's own simulation is not charged; cpu_us_per_tick is "
            "time.process_time of an un-instrumented run less the same loop over no-op calls, "
            "best of the repeats; parts from a second, instrumented run (perf_counter_ns around "
            "the port's read and write, the decoder's feed and BoardHost.command; host is the "
            "tick's rest), mean without the slowest 1 % of ticks. live: the same driver on the "
            "emulator process's pty via pyserial/os.read, a tick per millisecond of wall time; "
            "CPU per tick from time.thread_time_ns around read + command; parts are wall-clock "
            "(a preemption counts in the part it hits: the medians are the robust figures). "
            "round_trip: host time just before command k's os.write → host time just after the "
            "read that brought the first state with cmd_seq ≥ k (in the loop the driver reads "
            "once a tick, so this is quantised by the tick); board_age_us: that state's "
            "cmd_age_us when it carries exactly k (the board's clock: arrival → the state's "
            "sample). polled: one zero-force command at a time, read as soon as bytes come"
        ),
        "virtual": virtual,
        "live": live,
    }
    publish("device", result, args.out, args.json, None, lambda: _table(result))
    return 0


def _fmt(s: dict[str, Any], unit: str) -> str:
    if not s.get("n"):
        return "—"
    return f"{s['p50']:g} / {s['p99']:g} / {s['max']:g} {unit}"


def _table(r: dict[str, Any]) -> None:
    v, live = r["virtual"], r["live"]
    names = list(live)
    print("host CPU per tick (read + command), µs")
    # Medians of the parts: on a shared VM a mean is mostly other processes' time.
    print("| part (median) | virtual | " + " | ".join(f"live {n}" for n in names) + " |")
    print("|---|---|" + "---|" * len(names))
    print(
        f"| CPU per tick (virtual: mean; live: median) | {v['cpu_us_per_tick']} | "
        + " | ".join(f"{live[n]['cpu_us_per_tick']['p50']}" for n in names)
        + " |"
    )
    for part in PARTS:
        print(
            f"| {PART_NAMES[part]} | {v['parts']['median_us'][part]} | "
            + " | ".join(f"{live[n]['parts']['median_us'][part]}" for n in names)
            + " |"
        )
    print()
    print("round trip command → state carrying it (p50 / p99 / max)")
    print("| run | in the 1 kHz loop, host | board's age | polled, host | board's age (polled) |")
    print("|---|---|---|---|---|")
    print(
        f"| virtual | {_fmt(v['round_trip']['host_ms'], 'ms')} | "
        f"{_fmt(v['round_trip']['board_age_us'], 'µs')} | — | — |"
    )
    for n in names:
        row = live[n]
        print(
            f"| {n} | {_fmt(row['round_trip']['host_ms'], 'ms')} | "
            f"{_fmt(row['round_trip']['board_age_us'], 'µs')} | "
            f"{_fmt(row['polled']['host_ms'], 'ms')} | "
            f"{_fmt(row['polled']['board_age_us'], 'µs')} |"
        )
    print()
    print("| run | ticks | late > 1 ms | states | lost | corrupt frames | watchdog trips |")
    print("|---|---|---|---|---|---|---|")
    for n in names:
        row = live[n]
        c, lc = row["measured_counts"], row["loop_counts"]
        print(
            f"| {n} | {row['ticks']} | {row['ticks_late_over_1ms']} | {c['states']} | "
            f"{c['states_lost']} | {c['frames_corrupt']} | {lc['watchdog_trips']} |"
        )
    print(
        f"load average before / after: {r['load_average']['before']} / {r['load_average']['after']}"
    )
