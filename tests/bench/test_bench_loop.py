"""``haptinet bench loop``: the result's structure and internal consistency (never its speed)."""

from __future__ import annotations

import io
import json
import subprocess
from contextlib import redirect_stdout
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from bench.loop_live import lateness_figures, parse_summary
from haptinet.cli import main

REPO = Path(__file__).resolve().parents[2]
PARTS = {
    "device_io", "predictor_reads", "predictor_updates", "world", "safety", "terminal_other",
    "logging", "pipe", "loop_other", "sim_person_robot",
}  # fmt: skip


def run(*argv: str) -> dict[str, Any]:
    buf = io.StringIO()
    with redirect_stdout(buf):
        assert main(list(argv)) == 0
    out: dict[str, Any] = json.loads(buf.getvalue())
    return out


def test_lateness_figures_count_late_and_skipped_ticks() -> None:
    # Ticks at game times 0..4 ms, then 8..9 ms: ticks 5, 6 and 7 were skipped (an overrun).
    t = np.array([0, 1, 2, 3, 4, 8, 9], dtype=float) * 1e-3
    # The slewed clock offset moves game time by ≤ 10 µs a tick; that is not a skip.
    t[1:] += 8e-6
    late = np.array([0.1, 0.1, 0.2, 1.5, 0.1, 3.0, 0.1]) * 1e-3
    f = lateness_figures(late, t)
    assert f["ticks"] == 7
    assert f["skipped_ticks"] == 3
    assert f["late_ticks"] == 2  # 1.5 ms and 3 ms: more than 1 ms late
    assert f["max_ms"] == 3.0
    assert f["p50_ms"] == 0.1
    assert f["last_game_ms"] == 9.008
    # A stall across the start: the first logged tick is at 3.6 ms, so the ticks near 0.6, 1.6
    # and 2.6 ms were skipped; a first tick at 0.6 ms skipped none.
    g = lateness_figures(np.array([0.1, 0.1]) * 1e-3, np.array([3.6, 4.6]) * 1e-3)
    assert (g["ticks"], g["skipped_ticks"]) == (2, 3)
    assert lateness_figures(np.array([0.1]) * 1e-3, np.array([0.6e-3]))["skipped_ticks"] == 0


def test_the_agents_summary_line_is_parsed() -> None:
    err = (
        "haptinet-agent: something else\n"
        "haptinet-agent: loop lateness over the run: p50 0.081 ms, p99 0.420 ms, max 3.10 ms; "
        "12 late tick(s) of 6543, 1 overrun(s) (7 ticks skipped)\n"
    )
    assert parse_summary(err) == {
        "p50_ms": 0.081, "p99_ms": 0.42, "max_ms": 3.1, "late_ticks": 12, "ticks": 6543,
        "overruns": 1, "skipped_ticks": 7,
    }  # fmt: skip
    assert parse_summary("no summary here") is None


def test_unknown_scenario_is_refused_with_the_choices() -> None:
    with pytest.raises(SystemExit, match=r"unknown scenario.*a,b,c,d,e"):
        main(["bench", "loop", "--scenarios", "a,x"])


def test_short_run_has_consistent_parts_and_lateness(tmp_path: Path) -> None:
    seconds = 2.0
    out = run(
        "bench", "loop", "--json", "--seconds", str(seconds), "--scenarios", "a",
        "--ticks", "400", "--repeats", "1", "--out", str(tmp_path),
    )  # fmt: skip
    assert json.loads((tmp_path / "loop.json").read_text()) == out
    assert out["command"].startswith("haptinet bench loop --seconds 2 --scenarios a")
    cases = out["tick_cpu"]["cases"]
    assert set(cases) == {"1user_cvmp", "3users_cvmp", "3users_ilmp"}
    for name, row in cases.items():
        cur = row["current"]
        assert "baseline" not in row and "ratio" not in row
        assert set(cur["parts_us"]) == PARTS
        assert all(v >= 0.0 for v in cur["parts_us"].values()), cur["parts_us"]
        assert cur["total_us"] > 0.0
        # Wall-clock parts of an instrumented run against the CPU of a plain one: the same
        # order of magnitude, whatever the machine (a unit slip or a lost part would not be).
        assert 0.25 * cur["total_us"] < cur["parts_sum_us"] < 4.0 * cur["total_us"], cur
        assert cur["without_sim_us"] == pytest.approx(
            cur["total_us"] - cur["parts_us"]["sim_person_robot"], abs=0.02
        )
        calls = cur["calls_per_tick"]
        # Every tick steps the terminal, its world and the simulated person once, logs one row.
        for part in ("world", "terminal_other", "sim_person_robot", "logging"):
            assert calls[part] == 1.0, (name, part, calls)
        # A state every 10 ticks (100 Hz), plus at most one lobby report in 0.4 s.
        assert 0.1 <= calls["pipe"] <= 0.1 + 1 / 400 + 1e-9, calls
        partners = 0 if name == "1user_cvmp" else 2
        # Each partner's copies are predicted every tick (a proxy and a box predictor today);
        # each partner's packet every 10 ticks reaches Terminal.receive, which updates them.
        assert partners <= calls["predictor_reads"] <= 2 * partners
        assert partners / 10 <= calls["predictor_updates"] <= partners * 3 / 10 + 1e-9

    live = out["live"]
    assert live["seconds"] == seconds
    [sc] = live["scenarios"]
    assert sc["id"] == "a" and sc["hogs"] == 0
    assert [a["slot"] for a in sc["agents"]] == [0, 1, 2]
    for a in sc["agents"]:
        assert "error" not in a, a
        assert a["exit_code"] == 0
        assert a["p50_ms"] <= a["p99_ms"] <= a["max_ms"]
        # One logged row per 1-ms tick from game time 0 to the last logged one, less what the
        # loop skipped: to within a tick, and the clock offset the loop slews in during the
        # trial (at most 10 µs of game time per 1-ms tick: a correction after a loaded moment
        # shifts the count by up to 1 %).
        slew_ticks = 0.01 * seconds * 1000  # HapticLoop's offset_slew_per_tick_s = 10 µs
        span = a["last_game_ms"] + 1
        assert abs(a["ticks"] + a["skipped_ticks"] - span) <= 1 + slew_ticks, a
        # The log reaches the trial's end but for what the server's end cut off a loop that
        # ran late (at most its worst lateness, plus a tick each way).
        assert a["last_game_ms"] >= seconds * 1000 - a["max_ms"] - 2, a
        run_s = a["run_summary"]
        assert run_s is not None
        # The agent's own summary covers the lobby too: never fewer ticks than the trial's.
        assert run_s["ticks"] >= a["ticks"]
        assert run_s["skipped_ticks"] >= a["skipped_ticks"]
    agg = sc["all_agents"]
    assert agg["ticks"] == sum(a["ticks"] for a in sc["agents"])
    assert agg["late_ticks"] == sum(a["late_ticks"] for a in sc["agents"])
    assert agg["max_ms"] == max(a["max_ms"] for a in sc["agents"])


def test_baseline_runs_in_a_worktree_that_is_removed_after(tmp_path: Path) -> None:
    out = run(
        "bench", "loop", "--json", "--scenarios", "none", "--ticks", "200", "--repeats", "1",
        "--baseline", "HEAD", "--out", str(tmp_path),
    )  # fmt: skip
    head = subprocess.run(
        ["git", "rev-parse", "HEAD"], cwd=REPO, capture_output=True, text=True, check=True
    ).stdout.strip()
    assert out["tick_cpu"]["sources"]["baseline"] == {"rev": "HEAD", "commit": head}
    assert out["live"] is None
    for row in out["tick_cpu"]["cases"].values():
        cur, base = row["current"], row["baseline"]
        assert set(base["parts_us"]) == PARTS
        assert row["ratio"] == pytest.approx(cur["total_us"] / base["total_us"], abs=2e-3)
        assert row["ratio_without_sim"] == pytest.approx(
            cur["without_sim_us"] / base["without_sim_us"], abs=2e-3
        )
    listed = subprocess.run(
        ["git", "worktree", "list"], cwd=REPO, capture_output=True, text=True, check=True
    ).stdout
    assert "haptinet-bench-loop-base" not in listed
