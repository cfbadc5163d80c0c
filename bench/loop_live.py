"""``haptinet bench loop``, part 2: how late the live loop of real agent processes runs.

A local ``haptinet serve`` on 127.0.0.1 and three real agent processes (simulated people on
simulated robots) in a haptic ILMP room on 30-ms links, one trial of ``--seconds``; from each
agent's 1 kHz log: lateness p50/p99/max, ticks > 1 ms late, ticks skipped; and the agent's own run
summary from its stderr. The scenarios (:data:`SCENARIOS`) load the machine or change how the
loops are scheduled. Every process this starts (server, agents, hogs) is bounded in time and
killed on the way out.
"""

from __future__ import annotations

import asyncio
import os
import re
import subprocess
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Final

import aiohttp
import numpy as np

from bench.loop_procs import (
    busy_jiffies,
    hog,
    jiffies,
    kill_all,
    loop_pid,
    sched_of,
    set_affinity,
    set_fifo,
    wait_exit,
)
from harness.launch import ServerProcess, bench_session

REPO: Final = Path(__file__).resolve().parent.parent
SCENARIOS: Final = {
    "a": "idle: the server and three agents on the machine's cores, nothing else",
    "b": "a CPU hog on every core (busy subprocesses, one pinned to each core)",
    "c": "agent 0's loop and network process confined to one core with one hog (a small PC); "
    "the server and the other agents on the remaining cores",
    "d": "as b, with every loop process at SCHED_FIFO priority 80 (set from outside)",
    "e": "as b, with the agents' own real-time requests (--realtime auto: SCHED_FIFO, mlockall)",
    "f": "a real terminal's settings as on its own PC: agent 0 with --realtime auto, "
    "--spin-us 500 and a core of its own (its partners at normal priority), a CPU hog on every "
    "core; the target is judged on agent 0",
}
#: The issue's acceptance figure for the loop at SCHED_FIFO under a CPU hog.
TARGET_P99_MS: Final = 0.2
LATE_MS: Final = 1.0
SUMMARY_RE: Final = re.compile(
    r"loop lateness over the run: p50 ([\d.]+) ms, p99 ([\d.]+) ms, max ([\d.]+) ms; "
    r"(\d+) late tick\(s\) of (\d+), (\d+) overrun\(s\) \((\d+) ticks skipped\)"
)


def lateness_figures(lateness_s: np.ndarray, t_game_s: np.ndarray) -> dict[str, Any]:
    """Figures of one trial log: lateness percentiles, late ticks, and ticks the loop skipped.

    A skipped tick leaves a gap of whole milliseconds in the game time of the logged ticks (the
    clock-offset slew moves it by ≤ 10 µs per tick, far from half a tick). A clock-offset jump
    (a correction of more than 5 ms, rare) moves game time as far and is counted with them; the
    agent's own count of skipped ticks, over its whole run, is in ``run_summary``. The trial
    starts at game time 0: ticks before the first logged one were skipped too (a stall across
    the start longer than the catch-up). ``last_game_ms`` says how far the log reaches: the
    server's end can cut the last ticks of a loop running late, which are not skips.
    """
    a = np.asarray(lateness_s, dtype=float) * 1e3
    t = np.asarray(t_game_s, dtype=float)
    gaps = np.rint(np.diff(t) / 1e-3) - 1.0
    # Ticks fall at any phase of game time: the first one at 0 ≤ t < 1 ms skipped nothing.
    leading = max(0, int(np.floor(t[0] / 1e-3 + 1e-6))) if t.size else 0
    return {
        "ticks": int(a.size),
        "p50_ms": round(float(np.percentile(a, 50)), 3) if a.size else None,
        "p99_ms": round(float(np.percentile(a, 99)), 3) if a.size else None,
        "max_ms": round(float(a.max()), 3) if a.size else None,
        "late_ticks": int(np.sum(a > LATE_MS)),
        "late_pct": round(float(np.mean(a > LATE_MS)) * 100.0, 3) if a.size else None,
        "skipped_ticks": leading + (int(gaps[gaps > 0].sum()) if gaps.size else 0),
        "last_game_ms": round(float(t[-1]) * 1e3, 3) if t.size else None,
    }


def parse_summary(stderr: str) -> dict[str, Any] | None:
    """The agent's "loop lateness over the run" line (the whole run: lobby and trial)."""
    found = SUMMARY_RE.findall(stderr)
    if not found:
        return None
    p50, p99, mx, late, ticks, overruns, skipped = found[-1]
    return {
        "p50_ms": float(p50),
        "p99_ms": float(p99),
        "max_ms": float(mx),
        "late_ticks": int(late),
        "ticks": int(ticks),
        "overruns": int(overruns),
        "skipped_ticks": int(skipped),
    }


@dataclass
class _Agent:
    slot: int
    proc: subprocess.Popen[bytes]
    log_dir: Path
    err_path: Path
    loop_pid: int | None = None
    notes: dict[str, Any] = field(default_factory=dict)


def agent_has_realtime_option() -> bool:
    """Whether this tree's agent has ``--realtime`` (the loop asking for SCHED_FIFO itself)."""
    r = subprocess.run(
        [sys.executable, "-m", "devices.agent", "--help"],
        capture_output=True,
        text=True,
        timeout=60,
        cwd=REPO,
    )
    return "--realtime" in r.stdout


def _start_agent(
    ws_base: str, token: str, slot: int, log_dir: Path, err_path: Path, extra: list[str]
) -> subprocess.Popen[bytes]:
    cmd = [
        sys.executable, "-m", "devices.agent", "--server", ws_base, f"--token={token}",
        "--device", f"sim:seed=3,member={slot}", "--log-dir", str(log_dir),
        "--exit-after-trials", "1", "--quiet", *extra,
    ]  # fmt: skip
    with open(err_path, "wb") as err:
        return subprocess.Popen(
            cmd, stdout=subprocess.DEVNULL, stderr=err, cwd=REPO,
            env=dict(os.environ, PYTHONUNBUFFERED="1"),
        )  # fmt: skip


async def _wait_connected(s: aiohttp.ClientSession, room_id: str, timeout_s: float) -> None:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        status = await (await s.get(f"/api/rooms/{room_id}")).json()
        if all(t["connected"] for t in status["terminals"]):
            return
        await asyncio.sleep(0.2)
    raise RuntimeError(f"the agents did not all join room {room_id} in {timeout_s:.0f} s")


async def scenario(
    srv: ServerProcess,
    s: aiohttp.ClientSession,
    sid: str,
    seconds: float,
    work: Path,
    has_realtime: bool,
) -> dict[str, Any]:
    cfg: dict[str, Any] = {
        "users": 3,
        "condition": "haptic",
        "predictor": "ilmp",
        "resistance_n": 10.0,
        "latency": "30ms",
        "seconds": seconds,
        "trials": 1,
        "countdown_s": 1.0,
        "autostart": False,
        "name": f"bench-loop-{sid}",
    }
    room = await (await s.post("/api/rooms", json=cfg)).json()
    room_id = room["room"]["id"]
    cores = sorted(os.sched_getaffinity(0))
    bound_s = seconds + 120.0
    notes: dict[str, Any] = {"load_avg_before": [round(x, 2) for x in os.getloadavg()]}
    agents: list[_Agent] = []
    hogs: list[subprocess.Popen[bytes]] = []
    # Where the agent can ask for real-time itself, it does so only in e: everywhere else the
    # bench decides (d sets SCHED_FIFO from outside), so a-d mean the same with or without it.
    extra: list[str] = []
    if has_realtime:
        extra = ["--realtime", "auto" if sid == "e" else "off"]
        notes["agent_realtime_option"] = extra[1]
    elif sid == "e":
        notes["agent_realtime_option"] = "not in this agent: e is b"
    try:
        for i, tok in enumerate(room["tokens"]["terminals"]):
            d = work / f"{sid}-agent{i}"
            d.mkdir(parents=True)
            err_path = work / f"{sid}-agent{i}.err"
            mine = extra
            if sid == "f" and has_realtime:
                # Only the terminal under test gets a real robot's settings: spinning three
                # SCHED_FIFO loops on two cores would starve the server and the partners.
                # It takes a core of its own, as the real-robot rule does (devices/agent/realtime).
                rt = ["--realtime", "auto", "--spin-us", "500", "--cpu", str(cores[-1])]
                mine = rt if i == 0 else extra
            pr = _start_agent(srv.ws_base, tok, i, d, err_path, mine)
            agents.append(_Agent(i, pr, d, err_path))
        await _wait_connected(s, room_id, 60.0)
        for a in agents:
            deadline = time.monotonic() + 10.0
            while a.loop_pid is None and time.monotonic() < deadline:
                a.loop_pid = loop_pid(a.proc.pid)
                if a.loop_pid is None:
                    await asyncio.sleep(0.05)
            if a.loop_pid is None:
                raise RuntimeError(f"agent {a.slot}: no loop process found")
        if sid in ("b", "d", "e", "f"):
            hogs = [hog(bound_s, c) for c in cores]
        elif sid == "c":
            if len(cores) < 2:
                notes["skipped_setup"] = "one core only: nothing to confine agent 0 apart from"
            else:
                small, rest = {cores[-1]}, set(cores[:-1])
                hogs = [hog(bound_s, cores[-1])]
                for a in agents:
                    assert a.loop_pid is not None
                    where = small if a.slot == 0 else rest
                    set_affinity(a.proc.pid, where)
                    set_affinity(a.loop_pid, where)
                    a.notes["cores"] = sorted(where)
                set_affinity(srv.proc.pid, rest)
                notes["small_pc_core"] = cores[-1]
        if sid == "d":
            for a in agents:
                assert a.loop_pid is not None
                a.notes["sched_fifo"] = set_fifo(a.loop_pid)
        notes["hogs"] = len(hogs)
        await asyncio.sleep(1.0)  # the hogs are running before the countdown starts
        for a in agents:
            assert a.loop_pid is not None
            a.notes["loop_sched"] = sched_of(a.loop_pid)
        r = await s.post(f"/api/rooms/{room_id}/start", json={})
        if r.status != 200:
            raise RuntimeError(f"could not start the trial: {await r.text()}")
        # How busy the machine was during the trial, and how much of that was not ours (the
        # machine may be shared): measured over the trial, before the agents exit.
        ours = [srv.proc.pid, *(h.pid for h in hogs)]
        ours += [pid for a in agents for pid in (a.proc.pid, a.loop_pid) if pid is not None]
        loops0 = {a.slot: (jiffies([a.loop_pid or 0]), jiffies([a.proc.pid])) for a in agents}
        busy0, mine0, w0 = busy_jiffies(), jiffies(ours), time.monotonic()
        await asyncio.sleep(float(cfg["countdown_s"]) + seconds - 0.5)
        busy1, mine1, w1 = busy_jiffies(), jiffies(ours), time.monotonic()
        hz = os.sysconf("SC_CLK_TCK")
        for a in agents:
            # The live loop's CPU per 1-ms tick (wake-ups, cold caches and all), and its
            # network process's share of a core, over the same window.
            lj = (jiffies([a.loop_pid or 0]) - loops0[a.slot][0]) / hz
            nj = (jiffies([a.proc.pid]) - loops0[a.slot][1]) / hz
            a.notes["loop_cpu_us_per_tick"] = round(lj / (w1 - w0) * 1e3, 1)
            a.notes["network_cpu_pct"] = round(nj / (w1 - w0) * 100.0, 1)
        total = max(1, busy1[1] - busy0[1])
        notes["machine_busy_pct"] = round(100.0 * (busy1[0] - busy0[0]) / total, 1)
        notes["others_busy_pct"] = round(
            100.0 * ((busy1[0] - busy0[0]) - (mine1 - mine0)) / total, 1
        )
        notes["measured_over_s"] = round(w1 - w0, 1)
        deadline = time.monotonic() + 60.0  # for all three to save their logs and exit
        for a in agents:
            left = max(0.1, deadline - time.monotonic())
            a.notes["exit_code"] = await asyncio.to_thread(wait_exit, a.proc, left)
    finally:
        kill_all(hogs)
        kill_all([a.proc for a in agents])
        if sid == "c":
            set_affinity(srv.proc.pid, set(cores))
    rows = []
    all_late: list[np.ndarray] = []
    for a in agents:
        logs = sorted(a.log_dir.glob("*.npz"))
        stderr = a.err_path.read_text(errors="replace")
        row: dict[str, Any] = {"slot": a.slot, "loop_pid": a.loop_pid, **a.notes}
        if sid == "c" and "cores" in a.notes:
            row["role"] = "small PC (with a hog)" if a.slot == 0 else "rest of the machine"
        if not logs:
            row["error"] = "no trial log: " + stderr[-800:]
        else:
            with np.load(logs[0]) as z:
                late, tg = np.asarray(z["lateness_s"]), np.asarray(z["t_game_s"])
            row.update(lateness_figures(late, tg))
            all_late.append(late)
        row["run_summary"] = parse_summary(stderr)
        if a.notes.get("exit_code") != 0:
            row["stderr_tail"] = stderr[-1500:]
        rows.append(row)
    out: dict[str, Any] = {"id": sid, "what": SCENARIOS[sid], **notes, "agents": rows}
    if all_late:
        agg = lateness_figures(np.concatenate(all_late), np.array([0.0]))
        agg["skipped_ticks"] = sum(int(r.get("skipped_ticks", 0)) for r in rows)
        out["all_agents"] = agg
    if sid in ("d", "e", "f"):
        judged = rows[:1] if sid == "f" else rows
        fifo = [r.get("loop_sched", {}).get("policy") == "fifo" for r in judged]
        out["sched_fifo"] = "granted" if all(fifo) else "not granted"
        out["target_met"] = bool(
            all("p99_ms" in r for r in judged)
            and all(r["p99_ms"] <= TARGET_P99_MS and r["skipped_ticks"] == 0 for r in judged)
        )
    return out


async def live(seconds: float, scenarios: list[str], work: Path) -> dict[str, Any]:
    has_realtime = agent_has_realtime_option()
    srv = ServerProcess(work / "server")
    out: list[dict[str, Any]] = []
    try:
        await srv.wait_ready()
        s = await bench_session(srv.base)
        try:
            for sid in scenarios:
                out.append(await scenario(srv, s, sid, seconds, work, has_realtime))
        finally:
            await s.close()
    finally:
        srv.stop()
    return {
        "seconds": seconds,
        "room": "3 agents (sim:seed=3, members 0-2), haptic, ILMP, R = 10 N, 30-ms links, "
        "one trial; lateness from each agent's 1 kHz log (--log-dir)",
        "scenarios": out,
    }
