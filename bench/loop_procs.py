"""The live half of ``haptinet bench loop``: the processes it starts, pins and reads from /proc.

Linux only (``/proc``, ``sched_setaffinity``, ``sched_setscheduler``), as the live bench is.
"""

from __future__ import annotations

import contextlib
import os
import subprocess
import sys
from pathlib import Path
from typing import Any


def children(pid: int) -> list[tuple[int, bytes]]:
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
    for pid, cmdline in children(agent_pid):
        if b"spawn_main" in cmdline:
            return pid
    return None


def set_affinity(pid: int, cores: set[int]) -> None:
    """Every thread of ``pid`` (sched_setaffinity on a pid moves only its main thread)."""
    try:
        tids = [int(t) for t in os.listdir(f"/proc/{pid}/task")]
    except OSError:
        tids = [pid]
    for tid in tids:
        with contextlib.suppress(ProcessLookupError):
            os.sched_setaffinity(tid, cores)


def set_fifo(pid: int, priority: int = 80) -> str:
    try:
        os.sched_setscheduler(pid, os.SCHED_FIFO, os.sched_param(priority))
    except (PermissionError, OSError) as exc:
        return f"not granted: {exc}"
    return "granted" if os.sched_getscheduler(pid) == os.SCHED_FIFO else "not granted"


def hog(seconds: float, core: int | None) -> subprocess.Popen[bytes]:
    """A busy process that ends by itself after ``seconds`` (a backstop to our kill)."""
    code = (
        f"import time\nend = time.monotonic() + {seconds:.1f}\nwhile time.monotonic() < end:\n pass"
    )
    proc = subprocess.Popen([sys.executable, "-c", code], stdout=subprocess.DEVNULL)
    if core is not None:
        set_affinity(proc.pid, {core})
    return proc


def kill_all(procs: list[subprocess.Popen[bytes]]) -> None:
    for pr in procs:
        if pr.poll() is None:
            pr.terminate()
    for pr in procs:
        try:
            pr.wait(5)
        except subprocess.TimeoutExpired:
            pr.kill()
            pr.wait(5)


def sched_of(pid: int) -> dict[str, Any]:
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


def busy_jiffies() -> tuple[int, int]:
    """(busy, total) jiffies of all CPUs so far, from /proc/stat."""
    with open("/proc/stat") as f:
        values = [int(v) for v in f.readline().split()[1:]]
    idle = values[3] + (values[4] if len(values) > 4 else 0)
    return sum(values) - idle, sum(values)


def jiffies(pids: list[int]) -> int:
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


def wait_exit(proc: subprocess.Popen[bytes], timeout_s: float) -> int | None:
    try:
        return proc.wait(timeout_s)
    except subprocess.TimeoutExpired:
        return None
