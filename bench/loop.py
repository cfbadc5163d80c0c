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
"""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import json
import os
import re
import signal
import subprocess
import sys
import tempfile
import time
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from types import FrameType
from typing import Any, Final

import aiohttp
import numpy as np

from bench.common import machine_info, publish
from harness.launch import ServerProcess, bench_session

REPO: Final = Path(__file__).resolve().parent.parent
WORKER: Final = Path(__file__).resolve().parent / "loop_tick.py"
#: Runs the worker file with the tree under test first on sys.path (``-c`` puts the cwd there).
_RUN_WORKER: Final = (
    "import runpy, sys; path = sys.argv[1]; sys.argv = sys.argv[1:]; "
    "runpy.run_path(path, run_name='__main__')"
)
CASE_NAMES: Final = {
    "1user_cvmp": "1 user, CVMP (solo)",
    "3users_cvmp": "3 users, CVMP (haptic)",
    "3users_ilmp": "3 users, ILMP (haptic)",
}
PART_NAMES: Final = {
    "device_io": "device read + command",
    "predictor_reads": "predictor reads (1 kHz)",
    "predictor_updates": "predictor updates (packets)",
    "world": "world step (physics)",
    "safety": "safety layer + fades",
    "terminal_other": "terminal step, rest",
    "logging": "logging (recorder)",
    "pipe": "pipe (emit: pickle+send)",
    "loop_other": "loop, rest",
    "sim_person_robot": "sim person + robot",
}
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
#: The issue's acceptance figures.
TARGET_CPU_RATIO: Final = 0.5
TARGET_P99_MS: Final = 0.2
LATE_MS: Final = 1.0
SUMMARY_RE: Final = re.compile(
    r"loop lateness over the run: p50 ([\d.]+) ms, p99 ([\d.]+) ms, max ([\d.]+) ms; "
    r"(\d+) late tick\(s\) of (\d+), (\d+) overrun\(s\) \((\d+) ticks skipped\)"
)


# -- 1. per-tick CPU ----------------------------------------------------------------------------
def _git(*args: str, cwd: Path = REPO) -> str:
    r = subprocess.run(["git", *args], cwd=cwd, capture_output=True, text=True, timeout=120)
    if r.returncode != 0:
        raise RuntimeError(f"git {' '.join(args)} failed: {r.stderr.strip() or r.stdout.strip()}")
    return r.stdout.strip()


@contextlib.contextmanager
def _worktree(rev: str) -> Iterator[tuple[Path, str]]:
    """A detached git worktree of ``rev`` in a temporary directory, removed afterwards."""
    try:
        commit = _git("rev-parse", "--verify", f"{rev}^{{commit}}")
    except RuntimeError:
        raise SystemExit(
            f"haptinet bench loop: --baseline {rev!r} is not a commit of this repository "
            "(give a hash, tag or branch; `git log --oneline` lists them)"
        ) from None
    with tempfile.TemporaryDirectory(prefix="haptinet-bench-loop-base-") as tmp:
        path = Path(tmp) / "tree"
        _git("worktree", "add", "--detach", str(path), commit)
        try:
            yield path, commit
        finally:
            with contextlib.suppress(RuntimeError):
                _git("worktree", "remove", "--force", str(path))
            with contextlib.suppress(RuntimeError):
                _git("worktree", "prune")


def _run_worker(tree: Path, opts: dict[str, Any]) -> dict[str, Any]:
    env = dict(os.environ, PYTHONPATH=str(tree), PYTHONDONTWRITEBYTECODE="1")
    r = subprocess.run(
        [sys.executable, "-c", _RUN_WORKER, str(WORKER), json.dumps(opts)],
        cwd=tree,
        env=env,
        capture_output=True,
        text=True,
        timeout=900,
    )
    if r.returncode != 0:
        raise RuntimeError(f"the tick measurement failed in {tree}:\n{r.stderr[-3000:]}")
    out: dict[str, Any] = json.loads(r.stdout.strip().splitlines()[-1])
    if Path(out["source"]).resolve() != tree.resolve():
        raise RuntimeError(f"the measurement imported {out['source']}, not {tree}")
    return out


def _summarise(runs: list[dict[str, Any]], case: str) -> dict[str, Any]:
    rows = [r["cases"][case] for r in runs]
    totals = [row["total_us"] for row in rows]
    # Disturbance on a shared machine only ever adds time: each figure is its best repeat.
    parts = {k: round(min(row["parts_us"][k] for row in rows), 2) for k in rows[0]["parts_us"]}
    plain = {
        k: round(min(row["parts_untrimmed_us"][k] for row in rows), 2)
        for k in rows[0]["parts_untrimmed_us"]
    }
    total = min(totals)
    sim = parts["sim_person_robot"]
    return {
        "total_us": round(total, 2),
        "total_us_runs": [round(t, 2) for t in totals],
        "without_sim_us": round(total - sim, 2),
        "parts_us": parts,
        "parts_sum_us": round(sum(parts.values()), 2),
        "parts_untrimmed_us": plain,
        "calls_per_tick": {k: round(v, 3) for k, v in rows[0]["calls_per_tick"].items()},
        "wrapped": rows[0]["wrapped"],
        "wrapper_overhead_ns": [row["wrapper_overhead_ns"] for row in rows],
    }


def tick_cpu(ticks: int, repeats: int, baseline: str | None) -> dict[str, Any]:
    opts = {"ticks": ticks}
    trees: dict[str, Path] = {"current": REPO}
    runs: dict[str, list[dict[str, Any]]] = {"current": []}
    info: dict[str, Any] = {"current": _tree_info()}
    with contextlib.ExitStack() as stack:
        if baseline is not None:
            path, commit = stack.enter_context(_worktree(baseline))
            trees["baseline"] = path
            runs["baseline"] = []
            info["baseline"] = {"rev": baseline, "commit": commit}
        # Interleaved, so that a busy minute on a shared machine hits both trees alike.
        for _ in range(repeats):
            for name, tree in trees.items():
                runs[name].append(_run_worker(tree, opts))
    cases: dict[str, Any] = {}
    for case in CASE_NAMES:
        row: dict[str, Any] = {"what": CASE_NAMES[case]}
        for name in trees:
            row[name] = _summarise(runs[name], case)
        if "baseline" in row:
            cur, base = row["current"], row["baseline"]
            row["ratio"] = round(cur["total_us"] / base["total_us"], 3)
            row["ratio_without_sim"] = round(cur["without_sim_us"] / base["without_sim_us"], 3)
        cases[case] = row
    return {
        "ticks": ticks,
        "repeats": repeats,
        "sources": info,
        "method": "total: time.process_time of an un-instrumented run minus the harness's own "
        "driving loop, per tick, best of the repeats; parts: exclusive perf_counter_ns time per "
        "wrapped method, less the wrappers' overhead (measured in place: the instrumented run's "
        "extra CPU per wrapped call), mean of each part's calls "
        "without their slowest 1 % times calls per tick, each part's best repeat; "
        "without_sim: total minus the simulated person + robot part (a real robot has none)",
        "cases": cases,
    }


def _tree_info() -> dict[str, Any]:
    try:
        commit = _git("rev-parse", "HEAD")
        dirty = bool(_git("status", "--porcelain", "--untracked-files=no"))
    except (RuntimeError, OSError):
        return {"rev": "working tree", "commit": None, "uncommitted_changes": None}
    return {"rev": "working tree", "commit": commit, "uncommitted_changes": dirty}


# -- 2. live lateness ---------------------------------------------------------------------------
def _children(pid: int) -> list[tuple[int, bytes]]:
    out = []
    for entry in os.listdir("/proc"):
        if not entry.isdigit():
            continue
        try:
            stat = Path(f"/proc/{entry}/stat").read_text()
            cmdline = Path(f"/proc/{entry}/cmdline").read_bytes()
        except OSError:
            continue
        if int(stat.rsplit(")", 1)[1].split()[1]) == pid:
            out.append((int(entry), cmdline))
    return out


def loop_pid(agent_pid: int) -> int | None:
    """The agent's spawned loop process (not the resource tracker multiprocessing also starts)."""
    for pid, cmdline in _children(agent_pid):
        if b"spawn_main" in cmdline:
            return pid
    return None


def _set_affinity(pid: int, cores: set[int]) -> None:
    """Every thread of ``pid`` (sched_setaffinity on a pid moves only its main thread)."""
    try:
        tids = [int(t) for t in os.listdir(f"/proc/{pid}/task")]
    except OSError:
        tids = [pid]
    for tid in tids:
        with contextlib.suppress(ProcessLookupError):
            os.sched_setaffinity(tid, cores)


def _set_fifo(pid: int, priority: int = 80) -> str:
    try:
        os.sched_setscheduler(pid, os.SCHED_FIFO, os.sched_param(priority))
    except (PermissionError, OSError) as exc:
        return f"not granted: {exc}"
    return "granted" if os.sched_getscheduler(pid) == os.SCHED_FIFO else "not granted"


def _hog(seconds: float, core: int | None) -> subprocess.Popen[bytes]:
    """A busy process that ends by itself after ``seconds`` (a backstop to our kill)."""
    code = (
        f"import time\nend = time.monotonic() + {seconds:.1f}\nwhile time.monotonic() < end:\n pass"
    )
    proc = subprocess.Popen([sys.executable, "-c", code], stdout=subprocess.DEVNULL)
    if core is not None:
        _set_affinity(proc.pid, {core})
    return proc


def _kill(procs: list[subprocess.Popen[bytes]]) -> None:
    for pr in procs:
        if pr.poll() is None:
            pr.terminate()
    for pr in procs:
        try:
            pr.wait(5)
        except subprocess.TimeoutExpired:
            pr.kill()
            pr.wait(5)


def lateness_figures(lateness_s: np.ndarray, t_game_s: np.ndarray) -> dict[str, Any]:
    """Figures of one trial log: lateness percentiles, late ticks, and ticks the loop skipped.

    A skipped tick leaves a gap of whole milliseconds in the game time of the logged ticks (the
    clock-offset slew moves it by ≤ 10 µs per tick, far from half a tick). A clock-offset jump
    (a correction of more than 5 ms, rare) moves game time as far and is counted with them; the
    agent's own count of skipped ticks, over its whole run, is in ``run_summary``.
    """
    a = np.asarray(lateness_s, dtype=float) * 1e3
    gaps = np.rint(np.diff(np.asarray(t_game_s, dtype=float)) / 1e-3) - 1.0
    return {
        "ticks": int(a.size),
        "p50_ms": round(float(np.percentile(a, 50)), 3) if a.size else None,
        "p99_ms": round(float(np.percentile(a, 99)), 3) if a.size else None,
        "max_ms": round(float(a.max()), 3) if a.size else None,
        "late_ticks": int(np.sum(a > LATE_MS)),
        "late_pct": round(float(np.mean(a > LATE_MS)) * 100.0, 3) if a.size else None,
        "skipped_ticks": int(gaps[gaps > 0].sum()) if gaps.size else 0,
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


def _sched(pid: int) -> dict[str, Any]:
    """How the kernel schedules ``pid`` now (read from outside: whoever set it)."""
    names = {os.SCHED_OTHER: "other", os.SCHED_FIFO: "fifo", os.SCHED_RR: "rr"}
    try:
        policy = os.sched_getscheduler(pid)
        return {
            "policy": names.get(policy, str(policy)),
            "priority": os.sched_getparam(pid).sched_priority,
            "nice": os.getpriority(os.PRIO_PROCESS, pid),
            "cpus": sorted(os.sched_getaffinity(pid)),
        }
    except OSError as exc:
        return {"error": str(exc)}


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
            hogs = [_hog(bound_s, c) for c in cores]
        elif sid == "c":
            if len(cores) < 2:
                notes["skipped_setup"] = "one core only: nothing to confine agent 0 apart from"
            else:
                small, rest = {cores[-1]}, set(cores[:-1])
                hogs = [_hog(bound_s, cores[-1])]
                for a in agents:
                    assert a.loop_pid is not None
                    where = small if a.slot == 0 else rest
                    _set_affinity(a.proc.pid, where)
                    _set_affinity(a.loop_pid, where)
                    a.notes["cores"] = sorted(where)
                _set_affinity(srv.proc.pid, rest)
                notes["small_pc_core"] = cores[-1]
        if sid == "d":
            for a in agents:
                assert a.loop_pid is not None
                a.notes["sched_fifo"] = _set_fifo(a.loop_pid)
        notes["hogs"] = len(hogs)
        await asyncio.sleep(1.0)  # the hogs are running before the countdown starts
        for a in agents:
            assert a.loop_pid is not None
            a.notes["loop_sched"] = _sched(a.loop_pid)
        r = await s.post(f"/api/rooms/{room_id}/start", json={})
        if r.status != 200:
            raise RuntimeError(f"could not start the trial: {await r.text()}")
        # How busy the machine was during the trial, and how much of that was not ours (the
        # machine may be shared): measured over the trial, before the agents exit.
        ours = [srv.proc.pid, *(h.pid for h in hogs)]
        ours += [pid for a in agents for pid in (a.proc.pid, a.loop_pid) if pid is not None]
        loops0 = {a.slot: (_jiffies([a.loop_pid or 0]), _jiffies([a.proc.pid])) for a in agents}
        busy0, mine0, w0 = _busy(), _jiffies(ours), time.monotonic()
        await asyncio.sleep(float(cfg["countdown_s"]) + seconds - 0.5)
        busy1, mine1, w1 = _busy(), _jiffies(ours), time.monotonic()
        hz = os.sysconf("SC_CLK_TCK")
        for a in agents:
            # The live loop's CPU per 1-ms tick (wake-ups, cold caches and all), and its
            # network process's share of a core, over the same window.
            lj = (_jiffies([a.loop_pid or 0]) - loops0[a.slot][0]) / hz
            nj = (_jiffies([a.proc.pid]) - loops0[a.slot][1]) / hz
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
            a.notes["exit_code"] = await asyncio.to_thread(_wait, a.proc, left)
    finally:
        _kill(hogs)
        _kill([a.proc for a in agents])
        if sid == "c":
            _set_affinity(srv.proc.pid, set(cores))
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


def _busy() -> tuple[int, int]:
    """(busy, total) jiffies of all CPUs so far, from /proc/stat."""
    with open("/proc/stat") as f:
        values = [int(v) for v in f.readline().split()[1:]]
    idle = values[3] + (values[4] if len(values) > 4 else 0)
    return sum(values) - idle, sum(values)


def _jiffies(pids: list[int]) -> int:
    """CPU time (user + system, all threads) of these processes so far, in jiffies."""
    total = 0
    for pid in pids:
        try:
            with open(f"/proc/{pid}/stat") as f:
                fields = f.read().rsplit(")", 1)[1].split()
        except OSError:
            continue
        total += int(fields[11]) + int(fields[12])
    return total


def _wait(proc: subprocess.Popen[bytes], timeout_s: float) -> int | None:
    try:
        return proc.wait(timeout_s)
    except subprocess.TimeoutExpired:
        return None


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
    if all("baseline" in r for r in cases):
        rev = cpu["sources"]["baseline"]["rev"]
        line(f"baseline {rev}: total", [r["baseline"]["total_us"] for r in cases])
        line(f"baseline {rev}: without sim", [r["baseline"]["without_sim_us"] for r in cases])
        line("ratio now / baseline", [r["ratio"] for r in cases], "13.3f")
        line("ratio without the sim", [r["ratio_without_sim"] for r in cases], "13.3f")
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
