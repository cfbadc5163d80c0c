"""``haptinet soak``, short: real agents, each kind of churn (a killed agent, a STOP, a room
closed and replaced), and the server afterwards as before — every terminal back, no room
crashed, no descriptor left behind by the events, samples taken throughout."""

from __future__ import annotations

import argparse
import asyncio
from pathlib import Path

from bench.soak import relay_p99_s, slope_per_min, soak


def test_a_short_soak_with_churn_leaves_nothing_behind(tmp_path: Path) -> None:
    args = argparse.Namespace(
        minutes=0.45, rooms=1, users=2, churn_s=4.0, sample_s=2.0, trial_seconds=5.0, seed=1
    )
    result = asyncio.run(soak(args, tmp_path))
    events, sm, samples = result["events"], result["summary"], result["samples"]
    assert all(events[k] >= 1 for k in ("drop", "stop", "close")), events
    assert len(samples) >= 12
    assert sm["terminals_connected_end"] == sm["terminals_expected"] == 2
    assert sm["room_crashes"] == 0
    start, end = sm["fds_all_connected_start_end"]
    assert start > 0 and end - start <= 3, (start, end)  # sockets, DB files: as before
    assert any(x["agent_loop_p99_ms"] is not None for x in samples)


def test_the_relay_p99_is_the_bucket_of_the_99th_percentile_of_the_interval() -> None:
    before = [(0.001, 10.0), (0.01, 10.0), (float("inf"), 10.0)]
    # 100 more: 98 under 1 ms, 1 under 10 ms, 1 above.
    after = [(0.001, 108.0), (0.01, 109.0), (float("inf"), 110.0)]
    assert relay_p99_s(before, after) == 0.01
    assert relay_p99_s(after, after) is None
    assert slope_per_min([0.0, 30.0, 60.0], [1.0, 2.0, 3.0]) == 2.0
    assert slope_per_min([5.0], [1.0]) == 0.0
