"""``haptinet loadtest``: a small bounded run has the documented shape (not a performance test)."""

from __future__ import annotations

import json
import math
import multiprocessing
import os
import re
import time
from pathlib import Path

import pytest

from bench.load_agent import client_frame
from bench.loadtest import ROW_KEYS, _from_worker, memory_figures
from game import protocol as p
from haptinet.cli import main


def test_client_frame_is_a_masked_text_frame_with_a_zero_key() -> None:
    short = client_frame(b"x" * 10)
    assert short[:2] == bytes((0x81, 0x80 | 10)) and short[2:6] == b"\0\0\0\0"
    assert short[6:] == b"x" * 10
    long = client_frame(b"y" * 300)
    assert long[:4] == bytes((0x81, 0x80 | 126, 300 >> 8, 300 & 0xFF))
    assert long[8:] == b"y" * 300


def test_fast_state_decode_matches_the_general_path() -> None:
    frame = p.encode(p.State(7, 1001.5, 0.1, -0.2, 0.1, -0.2, 3.3, 2))
    assert p.decode(frame) == p.State(7, 1001.5, 0.1, -0.2, 0.1, -0.2, 3.3, 2)
    # An integer where a float is meant takes the general path and is still accepted.
    assert p.decode(frame.replace(b'"x":0.1', b'"x":1')) == p.State(
        7, 1001.5, 1.0, -0.2, 0.1, -0.2, 3.3, 2
    )
    for bad in (
        frame.replace(b'"x":0.1', b'"x":1e300'),
        frame.replace(b'"seq":7', b'"seq":7.0'),
        frame.replace(b'"flags":2', b'"flags":true'),
        frame.replace(b'"flags":2', b'"flags":2,"extra":1'),
        frame.replace(b',"flags":2', b""),
    ):
        with pytest.raises(p.ProtocolError) as err:
            p.decode(bad)
        assert err.value.code == "bad_field"


def test_partner_fast_encode_is_byte_identical() -> None:
    s = p.State(7, 1001.5, 0.1, -0.2, 0.1, -0.2, 3.3, 2)
    want = p.encode(p.Partner(1, 7, 1001.5, 0.1, -0.2, 0.1, -0.2, 3.3, 2, 1002.25))
    assert p.encode_partner(1, s, 1002.25) == want


def test_small_loadtest_json_shape(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    cores = os.sched_getaffinity(0)
    rc = main(
        [
            "loadtest",
            "--terminals",
            "6",
            "--seconds",
            "2",
            "--warmup",
            "0.5",
            "--workers",
            "1",
            "--json",
            "--out",
            str(tmp_path),
        ]
    )
    assert rc == 0
    # The run pins this process away from the server's core while it lasts, never after: the
    # rest of a test session (or a sweep's caller) keeps every core it had.
    assert os.sched_getaffinity(0) == cores
    out = json.loads(capsys.readouterr().out)
    written = json.loads((tmp_path / "load.json").read_text())
    assert written["rows"] == out["rows"]
    assert (tmp_path / "load.png").stat().st_size > 0
    assert set(out) >= {"rows", "max_terminals_at_p99_5ms"}
    assert len(out["rows"]) == 1
    row = out["rows"][0]
    assert tuple(row) == ROW_KEYS
    assert row["terminals"] == 6
    assert row["dropped"] == 0
    for key in ("p50_ms", "p99_ms", "max_ms", "server_cpu_pct"):
        assert math.isfinite(row[key]) and row[key] >= 0
    assert row["p50_ms"] <= row["p99_ms"] <= row["max_ms"]
    detail = out["details"][0]
    # Every state went to both partners; the light agents really were relayed to.
    assert detail["sent"] > 6 * 100 and detail["expected"] == 2 * detail["sent"]
    assert detail["received"] == detail["expected"]
    assert detail["errors"] == [] and detail["room_crashes"] == 0
    assert detail["tick_p99_ms"] is not None and math.isfinite(detail["tick_p99_ms"])
    mem = detail["memory"]
    assert mem["idle_mib"] > 0 and mem["run_start_mib"] <= mem["run_peak_mib"]
    assert len(mem["trace_mib"]) >= 4  # sampled every 0.5 s over the 2-s run
    assert detail["trial_starts"] == 6  # one trial, seen by every terminal


def test_a_soak_runs_consecutive_trials_and_drops_nothing_between_them(
    capsys: pytest.CaptureFixture[str],
) -> None:
    """``--trial-seconds``: the plan runs trial after trial; states go out inside trials only,
    so the rests between trials are not counted as drops."""
    rc = main(
        ["loadtest", "--terminals", "3", "--seconds", "5.5", "--warmup", "0.2", "--workers", "1",
         "--trial-seconds", "2", "--json", "--no-write"]
    )  # fmt: skip
    assert rc == 0
    detail = json.loads(capsys.readouterr().out)["details"][0]
    # 5.7 s of trials of 2 s with 1 s rests: at least two trials, each seen by all 3 terminals.
    assert detail["trial_starts"] >= 6 and detail["trial_starts"] % 3 == 0
    assert detail["received"] == detail["expected"] > 0 and detail["dropped"] == 0
    # Fewer states than one long trial's (100 Hz × 3 × 4.2 s): the rests sent nothing.
    assert detail["sent"] < 0.8 * 3 * 100 * 5.7


def test_memory_figures_per_room_terminal_and_growth() -> None:
    mib = 1024 * 1024
    # 1 MiB per 10 s after a warm-up jump in the first quarter: the growth is 6 MiB/min.
    trace = [(float(t), (100 + (20 if t >= 2 else 0)) * mib + t * mib // 10) for t in range(40)]
    m = memory_figures(50 * mib, 60 * mib, 63 * mib, trace, rooms=10, terminals=30)
    assert m["per_room_kib"] == 1024.0 and m["per_terminal_kib"] == pytest.approx(102.4)
    assert m["growth_mib_per_min"] == pytest.approx(6.0, abs=1e-6)
    assert m["run_start_mib"] == 100.0 and m["run_end_mib"] == pytest.approx(123.9, abs=0.05)
    flat = memory_figures(1, 1, 1, [(float(t), 5 * mib) for t in range(8)], 1, 1)
    assert flat["growth_mib_per_min"] == 0.0


def test_a_baseline_revision_is_measured_beside_this_tree(
    capsys: pytest.CaptureFixture[str],
) -> None:
    """``--baseline REV``: REV's own server measured at the same count in the same run, its
    commit named, and the CPU ratio the one of the two measured figures."""
    from bench.git_tree import git

    head = git("rev-parse", "HEAD")
    rc = main(
        ["loadtest", "--terminals", "3", "--seconds", "1.5", "--warmup", "0.3", "--workers", "1",
         "--baseline", "HEAD", "--json", "--no-write"]
    )  # fmt: skip
    assert rc == 0
    out = json.loads(capsys.readouterr().out)
    base = out["baseline"]
    assert base["commit"] == head and base["rev"] == "HEAD"
    (b,) = base["details"]
    (c,) = out["details"]
    # The baseline's run was a real one: its terminals were relayed to, nothing dropped.
    assert b["terminals"] == c["terminals"] == 3
    assert b["received"] == b["expected"] > 3 * 100
    (row,) = out["versus_baseline"]
    assert row["baseline_server_cpu_pct"] == b["server_cpu_pct"] > 0
    assert row["cpu_ratio"] == pytest.approx(c["server_cpu_pct"] / b["server_cpu_pct"], abs=1e-3)
    # The worktree is gone afterwards.
    assert "haptinet-bench-base-" not in git("worktree", "list")


def test_a_baseline_that_is_not_a_commit_is_refused_by_name() -> None:
    with pytest.raises(SystemExit, match=r"--baseline 'no-such-rev' is not a commit"):
        main(["loadtest", "--terminals", "3", "--baseline", "no-such-rev", "--no-write"])


def _exit_at_once() -> None:
    os._exit(3)


def _say_nothing() -> None:
    time.sleep(30.0)


def test_a_worker_that_dies_or_says_nothing_fails_the_run_instead_of_hanging_it() -> None:
    ctx = multiprocessing.get_context("fork")
    for target, timeout_s, said in (
        (_exit_at_once, 60.0, "exited (3)"),
        (_say_nothing, 1.0, "in 1 s"),
    ):
        ours, theirs = ctx.Pipe()
        proc = ctx.Process(target=target, daemon=True)
        proc.start()
        theirs.close()
        try:
            with pytest.raises(RuntimeError, match=re.escape(said)):
                _from_worker(ours, proc, timeout_s)
        finally:
            proc.kill()
            proc.join()
    # A worker that reports is read.
    ours, theirs = ctx.Pipe()
    theirs.send({"ready": True})
    assert _from_worker(ours, ctx.Process(target=_say_nothing), 1.0) == {"ready": True}
