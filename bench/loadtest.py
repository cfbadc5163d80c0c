"""``haptinet loadtest``: how many terminals one server process carries at 100 Hz.

Theory of operation.

* The server is ``haptinet serve`` in its own process on loopback (:class:`ServerProcess`); with
  two or more cores it is pinned to core 0 and the load generator to the other cores
  (``os.sched_setaffinity``), so the two never steal each other's time slices.
* Rooms of ``--users-per-room`` terminals are created through the JSON API (the bench therapist
  login) with 0-ms links and started once every terminal is in.
* The **light agents** (:mod:`bench.load_agent`) are packet generators that speak the real
  protocol — hello, then a ``state`` every 10 ms that follows the room's target
  (``game.trial_plan.trial_trajectory`` from the trial's ``start``) with noise, a ``ping`` and a
  ``report`` about once a second. They are spread over worker processes; each worker is one
  asyncio loop holding many raw WebSocket clients (a minimal RFC 6455 client on
  ``asyncio.Protocol``: a generic client library would cost more CPU per packet than the server
  does, and the generator must not be the bottleneck). Their 10-ms phases are spread evenly, as
  independent terminals' clocks would be.
* **Added latency** of a relayed packet = the receiving worker's ``time.monotonic()`` when the
  bytes arrive − the sending worker's ``time.monotonic()`` just before it wrote the state: one
  CLOCK_MONOTONIC shared by every process of the machine, and a room's terminals live in one worker,
  so the sender's send time is looked up by (room, slot, seq). It includes both loopback hops and
  the generator's own event loop: an upper bound on what the server adds.
* **Dropped** = expected relays (each state to K − 1 partners) − received; **late** = > 5 ms.
* **Server CPU** from ``/proc/<pid>/stat``; **tick**: the hub's 100 Hz referee tick lateness
  (p99/max over its last 1000 ticks) from ``/api/status``.
* ``--baseline REV`` measures the server of revision REV too, at every count, alternating with
  this tree's (REV's own ``loadtest --json`` in a git worktree, so its server, generator and
  records are REV's): the capacity gained, as a ratio from one run.
* ``--full-physics M`` adds M rooms of real ``haptinet agent`` processes (simulated robots and
  people, one trial of steady strokes at R = 10 N) beside the load; their trial's steady resultant
  force vs R comes from the records (``GET /api/trials/{id}``).

Everything binds loopback and stops by itself.
"""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import json
import math
import multiprocessing as mp
import os
import subprocess
import sys
import tempfile
import time
from array import array
from collections.abc import Callable
from multiprocessing.connection import Connection
from multiprocessing.process import BaseProcess
from pathlib import Path
from typing import Any

from bench.load_agent import worker_main

LATE_MS = 5.0
#: Rest between consecutive trials in a soak (``--trial-seconds``).
SOAK_REST_S = 1.0
#: The memory trace is kept at most this many samples (a 10-minute soak samples every 0.5 s).
RSS_TRACE_POINTS = 60


def memory_figures(
    idle: int,
    with_rooms: int,
    connected: int,
    trace: list[tuple[float, int]],
    rooms: int,
    terminals: int,
) -> dict[str, Any]:
    """The server's resident memory: per room (rooms created, nobody in), per terminal (all
    connected, before the start), and over the measured run (MiB; the growth is the least-squares
    slope of the trace after its first quarter, which holds the first trials' warm-up)."""
    mib = 1024.0 * 1024.0
    tail = trace[len(trace) // 4 :]
    slope = math.nan
    if len(tail) >= 2:
        ts = [t for t, _ in tail]
        ys = [b / mib for _, b in tail]
        mt, my = sum(ts) / len(ts), sum(ys) / len(ys)
        var = sum((t - mt) ** 2 for t in ts)
        if var > 0:
            slope = sum((t - mt) * (y - my) for t, y in zip(ts, ys, strict=True)) / var * 60.0
    step = max(1, len(trace) // RSS_TRACE_POINTS)
    return {
        "idle_mib": round(idle / mib, 1),
        "rooms_mib": round(with_rooms / mib, 1),
        "connected_mib": round(connected / mib, 1),
        "per_room_kib": round((with_rooms - idle) / 1024.0 / max(1, rooms), 1),
        "per_terminal_kib": round((connected - with_rooms) / 1024.0 / max(1, terminals), 1),
        "run_start_mib": round(trace[0][1] / mib, 1),
        "run_peak_mib": round(max(b for _, b in trace) / mib, 1),
        "run_end_mib": round(trace[-1][1] / mib, 1),
        "growth_mib_per_min": round(slope, 3),
        "trace_mib": [[round(t, 1), round(b / mib, 1)] for t, b in trace[::step]],
    }


#: How long a worker may take to connect its terminals, and to report once the run has ended:
#: generous bounds (a slow day, hundreds of terminals), there so a worker that died without a
#: word (an import error in the spawned process) fails the run instead of hanging it.
WORKER_READY_S = 180.0
WORKER_REPORT_S = 120.0


def _from_worker(pipe: Connection, proc: BaseProcess, timeout_s: float) -> Any:
    """The worker's next message, or RuntimeError if it died or said nothing in time."""
    deadline = time.monotonic() + timeout_s
    while not pipe.poll(0.5):
        if not proc.is_alive():
            raise RuntimeError(f"a load worker exited ({proc.exitcode}) before reporting")
        if time.monotonic() > deadline:
            raise RuntimeError(f"a load worker said nothing in {timeout_s:.0f} s")
    try:
        return pipe.recv()
    except EOFError:
        proc.join(5.0)  # its exit code, once it is reaped
        raise RuntimeError(f"a load worker exited ({proc.exitcode}) before reporting") from None


def _percentile(sorted_vals: list[float], q: float) -> float:
    if not sorted_vals:
        return math.nan
    return sorted_vals[min(len(sorted_vals) - 1, int(q * len(sorted_vals)))]


def _pin(pid: int, cpus: set[int] | None) -> None:
    if cpus:
        with contextlib.suppress(OSError):
            os.sched_setaffinity(pid, cpus)


_ALL_CORES: list[int] = []


def core_split(pin: bool) -> tuple[set[int] | None, set[int] | None]:
    """(server cores, generator cores): core 0 for the server, the rest for the load (decided
    from this process's cores at its first call, before it pins itself)."""
    if not _ALL_CORES:
        try:
            _ALL_CORES.extend(sorted(os.sched_getaffinity(0)))
        except AttributeError:  # pragma: no cover - not Linux
            return None, None
    cores = _ALL_CORES
    if not pin or len(cores) < 2:
        return None, None
    return {cores[0]}, set(cores[1:])


async def one_point(
    terminals: int,
    users: int,
    seconds: float,
    workers: int,
    full_physics: int,
    pin: bool,
    warmup_s: float,
    work: Path,
    progress: Callable[[float, str], None] | None = None,
    trial_seconds: float | None = None,
) -> dict[str, Any]:
    from harness.launch import ServerProcess, bench_session, start_agent

    rooms_n = max(1, terminals // users)
    srv_cores, gen_cores = core_split(pin)
    # This process generates load too, so it moves off the server's core for the run, and back
    # to where it was afterwards: a caller (a test, a sweep) must not be left confined.
    own_cores = os.sched_getaffinity(0)
    srv = ServerProcess(work / f"server-{terminals}")
    procs: list[Any] = []
    agents: list[Any] = []
    try:
        _pin(os.getpid(), gen_cores)
        await srv.wait_ready()
        _pin(srv.proc.pid, srv_cores)
        s = await bench_session(srv.base)
        try:
            rss_idle = srv.rss_bytes()
            rooms: list[tuple[str, list[str]]] = []
            for r in range(rooms_n):
                resp = await s.post(
                    "/api/rooms",
                    json={
                        "users": users,
                        "latency": "0ms",
                        # One trial outlasting the run, or (a soak) trials one after the other
                        # with a second's rest: the plan runs on by itself after the start.
                        "seconds": trial_seconds or seconds + warmup_s + 30.0,
                        "rest_s": SOAK_REST_S,
                        "countdown_s": 0.0,
                        "predictor": "cvmp",
                        "autostart": False,
                        "name": f"load-{r}",
                    },
                )
                body = await resp.json()
                if resp.status != 201:
                    raise RuntimeError(f"create room {r}: {body.get('error', body)}")
                rooms.append((body["room"]["id"], body["tokens"]["terminals"]))
            rss_rooms = srv.rss_bytes()
            # Full-physics rooms: real agents, one trial of steady strokes at R = 10 N.
            fp_rooms: list[str] = []
            for r in range(full_physics):
                body = await (
                    await s.post(
                        "/api/rooms",
                        json={
                            "users": users,
                            "latency": "0ms",
                            "seconds": seconds,
                            "countdown_s": 1.0,
                            "trials": 1,
                            "autostart": True,
                            "resistance_n": 10.0,
                            "trajectory": "strokes",
                            "predictor": "cvmp",
                            "name": f"physics-{r}",
                        },
                    )
                ).json()
                fp_rooms.append(body["room"]["id"])
                for i, tok in enumerate(body["tokens"]["terminals"]):
                    agents.append(
                        start_agent(srv.ws_base, tok, f"sim:seed={r + 3},member={i}", None, 0, 1)
                    )
            for a in agents:
                _pin(a.pid, gen_cores)
            # Light agents: whole rooms per worker.
            w = max(1, min(workers, rooms_n))
            ctx = mp.get_context("spawn")
            pipes = []
            for k in range(w):
                mine = [(i, rooms[i][1]) for i in range(k, rooms_n, w)]
                a_end, b_end = ctx.Pipe()
                pr = ctx.Process(
                    target=worker_main,
                    args=(srv.port, mine, b_end, gen_cores, trial_seconds is not None),
                    daemon=True,
                )
                pr.start()
                b_end.close()  # the worker's end lives in the worker: its death ends the pipe
                procs.append(pr)
                pipes.append(a_end)
            for pp, pr in zip(pipes, procs, strict=True):
                msg = await asyncio.to_thread(_from_worker, pp, pr, WORKER_READY_S)
                if "error" in msg:
                    raise RuntimeError(msg["error"])
            rss_connected = srv.rss_bytes()
            for rid, _ in rooms:
                resp = await s.post(f"/api/rooms/{rid}/start", json={})
                if resp.status != 200:
                    raise RuntimeError(f"start room {rid}: {await resp.text()}")
            t_start = time.monotonic() + 0.3
            t_measure = t_start + warmup_s
            t_end = t_measure + seconds
            for pp in pipes:
                pp.send((t_start, t_measure, t_end))
            await asyncio.sleep(max(0.0, t_measure - time.monotonic()))
            cpu0, w0 = srv.cpu_s(), time.monotonic()
            cpu_trace: list[float] = []
            rss_trace: list[tuple[float, int]] = [(0.0, srv.rss_bytes())]
            last_c, last_w = cpu0, w0
            while time.monotonic() < t_end:
                await asyncio.sleep(min(0.5, max(0.0, t_end - time.monotonic())))
                c, now = srv.cpu_s(), time.monotonic()
                cpu_trace.append(round(100.0 * (c - last_c) / max(1e-3, now - last_w), 1))
                rss_trace.append((now - w0, srv.rss_bytes()))
                last_c, last_w = c, now
                if progress is not None:
                    progress(
                        (now - t_measure) / seconds,
                        f"{terminals} terminals, server {cpu_trace[-1]:.0f}% CPU",
                    )
            cpu1, w1 = srv.cpu_s(), time.monotonic()
            status = await (await s.get("/api/status")).json()
            results = [
                await asyncio.to_thread(_from_worker, pp, pr, WORKER_REPORT_S)
                for pp, pr in zip(pipes, procs, strict=True)
            ]
            physics: list[dict[str, Any]] = []
            for a in agents:
                await asyncio.to_thread(a.wait, seconds + 60)
            for rid in fp_rooms:
                trials = (await (await s.get(f"/api/rooms/{rid}/trials")).json())["trials"]
                for t in trials:
                    m = (await (await s.get(f"/api/trials/{t['id']}")).json())["metrics"]
                    room_m = m["room"] if m else {}
                    physics.append(
                        {
                            "room": rid,
                            "status": t["status"],
                            "steady_resultant_force_n": room_m.get("steady_resultant_force_n"),
                            "force_error_vs_target_pct": room_m.get("force_error_vs_target_pct"),
                            "tracking_mae_cm": room_m.get("tracking_mae_cm"),
                        }
                    )
        finally:
            await s.close()
    finally:
        for pr in procs:
            pr.join(5)
            if pr.is_alive():
                pr.terminate()
        for a in agents:
            if a.poll() is None:
                a.terminate()
        srv.stop()
        _pin(os.getpid(), own_cores)
    lat: list[float] = []
    for r in results:
        a = array("d")
        a.frombytes(r["lat"])
        lat.extend(a)
    lat_ms = sorted(x * 1e3 for x in lat)
    expected = sum(r["expected"] for r in results)
    received = sum(r["received"] for r in results)
    errors = [e for r in results for e in r["errors"]]
    tick = status.get("tick", {})
    return {
        "terminals": sum(len(t) for _, t in rooms),
        "rooms": rooms_n,
        "users_per_room": users,
        "seconds": seconds,
        "workers": len(procs),
        "sent": sum(r["sent"] for r in results),
        "expected": expected,
        "received": received,
        "p50_ms": round(_percentile(lat_ms, 0.50), 3),
        "p99_ms": round(_percentile(lat_ms, 0.99), 3),
        "max_ms": round(lat_ms[-1], 3) if lat_ms else math.nan,
        "late_over_5ms": sum(1 for x in lat_ms if x > LATE_MS),
        "measured": len(lat_ms),
        "dropped": expected - received,
        "server_cpu_pct": round((cpu1 - cpu0) / (w1 - w0) * 100.0, 1),
        "server_cpu_trace_pct": cpu_trace,
        "tick_p99_ms": tick.get("p99_ms"),
        "tick_max_ms": tick.get("max_ms"),
        "direct_frames": tick.get("direct_frames"),
        "direct_writes": tick.get("direct_writes"),
        "queued_frames": tick.get("queued_frames"),
        "room_crashes": status.get("room_crashes"),
        "trial_starts": sum(r["starts"] for r in results),
        "memory": memory_figures(
            rss_idle, rss_rooms, rss_connected, rss_trace, rooms_n, sum(len(t) for _, t in rooms)
        ),
        "errors": errors,
        "full_physics": physics,
    }


ROW_KEYS = ("terminals", "p50_ms", "p99_ms", "max_ms", "dropped", "server_cpu_pct")


def summarize(points: list[dict[str, Any]], args: argparse.Namespace) -> dict[str, Any]:
    from bench.common import machine_info

    # The capacity is the largest count up to which *every* measured count held p99 ≤ 5 ms with
    # nothing dropped (a lucky pass above a failure does not count).
    ok: list[int] = []
    for p in sorted(points, key=lambda q: int(q["terminals"])):
        if not (p["dropped"] == 0 and math.isfinite(p["p99_ms"]) and p["p99_ms"] <= LATE_MS):
            break
        ok.append(p["terminals"])
    srv_cores, gen_cores = core_split(not args.no_pin)
    return {
        "rows": [{k: p[k] for k in ROW_KEYS} for p in points],
        "max_terminals_at_p99_5ms": max(ok) if ok else 0,
        "machine": machine_info(),
        "cores": {
            "server": sorted(srv_cores) if srv_cores else "unpinned",
            "generator": sorted(gen_cores) if gen_cores else "unpinned",
        },
        "command": "haptinet loadtest " + " ".join(sys.argv[2:]),
        "details": points,
    }


def plot(result: dict[str, Any], path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    rows = result["rows"]
    n = [r["terminals"] for r in rows]
    fig, ax = plt.subplots(figsize=(7, 4))
    ax.plot(n, [r["p99_ms"] for r in rows], "o-", color="C0", label="p99 added latency")
    ax.plot(n, [r["p50_ms"] for r in rows], "o--", color="C0", alpha=0.5, label="p50")
    ax.axhline(LATE_MS, color="C3", lw=0.8, ls=":", label="5 ms")
    ax.set_yscale("log")
    ax.set_xlabel("terminals (100 Hz each)")
    ax.set_ylabel("relay latency, ms (log)")
    ax2 = ax.twinx()
    ax2.plot(n, [r["server_cpu_pct"] for r in rows], "s-", color="C1", label="server CPU")
    ax2.set_ylabel("server CPU, % of one core")
    ax2.set_ylim(0, 110)
    h1, l1 = ax.get_legend_handles_labels()
    h2, l2 = ax2.get_legend_handles_labels()
    ax.legend(h1 + h2, l1 + l2, loc="upper left", fontsize=8)
    ax.set_title(f"one server process; max at p99 ≤ 5 ms: {result['max_terminals_at_p99_5ms']}")
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def baseline_point(tree: Path, terminals: int, args: argparse.Namespace) -> dict[str, Any]:
    """One count measured with the server of the checked-out revision ``tree`` (its own
    ``haptinet loadtest``, light terminals only): the same keys as :func:`one_point`'s."""
    cmd = [
        sys.executable,
        "-m",
        "haptinet",
        "loadtest",
        "--terminals",
        str(terminals),
        "--users-per-room",
        str(args.users_per_room),
        "--seconds",
        str(args.seconds),
        "--warmup",
        str(args.warmup),
        "--workers",
        str(args.workers),
        "--no-write",
        "--json",
        *(["--no-pin"] if args.no_pin else []),
        *(["--trial-seconds", str(args.trial_seconds)] if args.trial_seconds else []),
    ]
    env = dict(os.environ, PYTHONPATH=str(tree), PYTHONDONTWRITEBYTECODE="1")
    r = subprocess.run(
        cmd,
        cwd=tree,
        env=env,
        capture_output=True,
        text=True,
        timeout=args.warmup + args.seconds + 300,
    )
    lines = [ln for ln in r.stdout.splitlines() if ln.startswith("{")]
    if r.returncode != 0 or not lines:
        tail = (r.stderr or r.stdout).strip().splitlines()[-5:]
        raise RuntimeError(f"the baseline's loadtest at {terminals} failed: {' | '.join(tail)}")
    point: dict[str, Any] = json.loads(lines[-1])["details"][0]
    return point


def _compare(current: list[dict[str, Any]], base: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """Per count: this tree's server CPU over the baseline's (both unsaturated is what a ratio
    means; a saturated point says only that the baseline ran out of core)."""
    rows = []
    for c, b in zip(current, base, strict=True):
        rows.append(
            {
                "terminals": c["terminals"],
                "p99_ms": c["p99_ms"],
                "baseline_p99_ms": b["p99_ms"],
                "server_cpu_pct": c["server_cpu_pct"],
                "baseline_server_cpu_pct": b["server_cpu_pct"],
                "cpu_ratio": round(c["server_cpu_pct"] / max(1e-9, b["server_cpu_pct"]), 3),
            }
        )
    return rows


def run(args: argparse.Namespace) -> int:
    from bench.common import RESULTS_DIR
    from bench.git_tree import worktree
    from harness.progress import ProgressLine

    counts = [int(x) for x in args.sweep.split(",")] if args.sweep else [args.terminals]
    points = []
    base_points: list[dict[str, Any]] = []
    with contextlib.ExitStack() as stack:
        tmp = stack.enter_context(tempfile.TemporaryDirectory(prefix="haptinet-loadtest-"))
        base_tree: Path | None = None
        base_commit = ""
        if args.baseline is not None:
            base_tree, base_commit = stack.enter_context(
                worktree(args.baseline, "haptinet loadtest")
            )
        for n in counts:
            if base_tree is not None:
                # Alternating per count, so a busy minute on a shared machine hits both alike.
                bar = ProgressLine(f"baseline {n:4d}")
                bar(0.0, f"{n} terminals on {args.baseline}")
                bp = baseline_point(base_tree, n, args)
                bar(1.0, f"p99 {bp['p99_ms']:.2f} ms, server {bp['server_cpu_pct']:.0f}% CPU")
                base_points.append(bp)
            bar = ProgressLine(f"loadtest {n:4d}")
            pt = asyncio.run(
                one_point(
                    n,
                    args.users_per_room,
                    args.seconds,
                    args.workers,
                    args.full_physics,
                    not args.no_pin,
                    args.warmup,
                    Path(tmp),
                    bar,
                    args.trial_seconds,
                )
            )
            bar(1.0, f"p99 {pt['p99_ms']:.2f} ms, dropped {pt['dropped']}")
            points.append(pt)
    result = summarize(points, args)
    if args.baseline is not None:
        base = summarize(base_points, args)
        result["baseline"] = {
            "rev": args.baseline,
            "commit": base_commit,
            "max_terminals_at_p99_5ms": base["max_terminals_at_p99_5ms"],
            "rows": base["rows"],
            "details": base_points,
        }
        result["versus_baseline"] = _compare(points, base_points)
    if not args.no_write:
        out = args.out or RESULTS_DIR
        out.mkdir(parents=True, exist_ok=True)
        (out / "load.json").write_text(json.dumps(result, indent=2) + "\n")
        plot(result, out / "load.png")
    if args.json:
        sys.stdout.write(json.dumps(result) + "\n")
    else:
        print(
            f"{'terminals':>9} {'p50 ms':>7} {'p99 ms':>7} {'max ms':>7} {'dropped':>7} "
            f"{'>5 ms':>6} {'server CPU':>10} {'tick p99/max ms':>16}"
        )
        for p in points:
            print(
                f"{p['terminals']:9d} {p['p50_ms']:7.3f} {p['p99_ms']:7.3f} {p['max_ms']:7.3f} "
                f"{p['dropped']:7d} {p['late_over_5ms']:6d} {p['server_cpu_pct']:9.1f}% "
                f"{p['tick_p99_ms']!s:>7}/{p['tick_max_ms']!s:<7}"
            )
            mem = p["memory"]
            print(
                f"  memory: {mem['per_room_kib']:.0f} KiB per room, "
                f"{mem['per_terminal_kib']:.0f} KiB per terminal; over the run "
                f"{mem['run_start_mib']:.0f} → {mem['run_end_mib']:.0f} MiB "
                f"(peak {mem['run_peak_mib']:.0f}, growth {mem['growth_mib_per_min']:+.2f} MiB/min)"
                f"; {p['trial_starts']} trial starts seen"
            )
            for fp in p["full_physics"]:
                print(f"  full physics room {fp['room']}: {fp}")
        print(f"max terminals at p99 ≤ 5 ms, 0 dropped: {result['max_terminals_at_p99_5ms']}")
        if args.baseline is not None:
            print(f"against {args.baseline} in the same run:")
            print(f"{'terminals':>9} {'p99 ms':>15} {'server CPU':>17} {'CPU ratio':>9}")
            for row in result["versus_baseline"]:
                print(
                    f"{row['terminals']:9d} {row['baseline_p99_ms']:7.2f}→{row['p99_ms']:<7.2f} "
                    f"{row['baseline_server_cpu_pct']:7.1f}→{row['server_cpu_pct']:<7.1f}% "
                    f"{row['cpu_ratio']:9.3f}"
                )
            print(
                f"max terminals at p99 ≤ 5 ms: {result['baseline']['max_terminals_at_p99_5ms']} "
                f"→ {result['max_terminals_at_p99_5ms']}"
            )
    return 0
