"""``haptinet bench loop``, part 1: the per-tick CPU of the agent's 1 kHz loop, split into parts.

In-process, virtual time, deterministic: the real ``HapticLoop`` + ``SimDriver`` + trial recorder,
its states pickled and sent over a real Pipe, in three cases (1 user CVMP; 3 users CVMP; 3 users
ILMP — haptic, R = 10 N, partner packets 30 ms old every 10 ms). The measurement is
``bench/loop_tick.py``, run in a fresh process per source tree; with ``--baseline REV`` the same
script also runs in a git worktree of REV, interleaved with the current tree's runs, so "before"
and "after" share the machine and the hour. The total is ``time.process_time`` of an
un-instrumented run; the parts come from a second run with ``perf_counter_ns`` timers wrapped
around the components' methods (bench only: nothing in the production code is instrumented).
"""

from __future__ import annotations

import contextlib
import json
import os
import subprocess
import sys
from pathlib import Path
from typing import Any, Final

from bench.git_tree import REPO, head_commit, worktree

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
#: The issue's acceptance figure: the loop's CPU per tick against the baseline's.
TARGET_CPU_RATIO: Final = 0.5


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
    # The network process's ILMP planning for these packets (absent in older trees: 0).
    planning = min(row.get("planning_us", 0.0) for row in rows)
    return {
        "total_us": round(total, 2),
        "planning_us": round(planning, 2),
        "with_planning_us": round(total + planning, 2),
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
            path, commit = stack.enter_context(worktree(baseline, "haptinet bench loop"))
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
            # What the terminal's PC spends per tick, wherever the work runs.
            row["ratio_with_planning"] = round(
                cur["with_planning_us"] / base["with_planning_us"], 3
            )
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
        "without_sim: total minus the simulated person + robot part (a real robot has none); "
        "planning: the ILMP's per-packet MLP step, which the agent's network process makes "
        "for the loop (devices.agent.partner_plans), CPU per tick; with_planning: total + it",
        "cases": cases,
    }


def _tree_info() -> dict[str, Any]:
    try:
        commit, dirty = head_commit()
    except (RuntimeError, OSError):
        return {"rev": "working tree", "commit": None, "uncommitted_changes": None}
    return {"rev": "working tree", "commit": commit, "uncommitted_changes": dirty}
