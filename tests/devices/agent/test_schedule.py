"""Absolute deadlines with catch-up, and the lateness statistics, in virtual time."""

from __future__ import annotations

import pytest

from devices.agent.lateness import LatenessStats
from devices.agent.schedule import Deadlines, wait_until

MS = 0.001


def run_on_time(d: Deadlines, until_k: int) -> None:
    for k in range(d.next_k, until_k):
        assert list(d.due(d.deadline_s(k) + 0.0001)) == [k]


def test_on_time_wakes_run_one_tick_each_and_never_early() -> None:
    d = Deadlines(t_start_s=5.0)
    assert list(d.due(4.9999)) == []
    run_on_time(d, 100)
    assert list(d.due(d.deadline_s(100) - 1e-7)) == []
    assert d.next_deadline_s == pytest.approx(5.1)
    assert d.overruns == 0


def test_deadlines_are_absolute_so_lateness_does_not_accumulate() -> None:
    d = Deadlines(t_start_s=0.0)
    # Every wake is 0.7 ms late: tick k still runs for deadline k·1 ms, none lost or added.
    ran = []
    for k in range(1000):
        ran += list(d.due(k * MS + 0.0007))
    assert ran == list(range(1000))
    assert d.deadline_s(999) == pytest.approx(0.999)


def test_a_12_ms_stall_runs_12_catch_up_substeps_with_their_own_timestamps() -> None:
    d = Deadlines(t_start_s=100.0)
    run_on_time(d, 10)  # ticks 0..9 on time; tick 10 is due at 100.010
    ticks = d.due(100.0091 + 0.012)  # tick 9 ran at 100.0091; the next wake is 12 ms later
    assert [round(d.deadline_s(k) - 100.0, 6) for k in ticks] == [
        round(0.010 + i * MS, 6) for i in range(12)
    ]
    assert d.overruns == 0 and d.last_skipped == 0
    assert list(d.due(100.0221)) == [22]  # and back on the grid


def test_a_200_ms_stall_skips_the_backlog_and_counts_an_overrun() -> None:
    d = Deadlines(t_start_s=0.0, max_catch_up=50)
    run_on_time(d, 10)
    now = 0.0095 + 0.200
    ticks = d.due(now)
    # 200 ticks were due (10..209): the newest 50 run, the 150 before them are skipped.
    assert len(ticks) == 50
    assert ticks[-1] == 209 and d.deadline_s(ticks[-1]) <= now < d.deadline_s(210)
    assert d.overruns == 1 and d.last_skipped == 150 and d.skipped_ticks == 150
    assert list(d.due(0.2101)) == [210]
    assert d.last_skipped == 0


def test_wait_until_sleeps_then_spins_only_when_asked() -> None:
    now = [0.0]
    slept: list[float] = []

    def clock() -> float:
        now[0] += 1e-5  # every read of the clock costs 10 µs
        return now[0]

    def sleep(dt: float) -> None:
        slept.append(dt)
        now[0] += dt

    wait_until(0.001, 0.0, clock, sleep)
    assert len(slept) == 1 and now[0] < 0.00102  # slept once, no spinning
    now[0], slept[:] = 0.0, []
    reads_before = now[0]
    wait_until(0.001, 0.0005, clock, sleep)
    assert slept[0] == pytest.approx(0.0005 - 1e-5)
    spins = round((now[0] - reads_before - slept[0]) / 1e-5)
    assert spins > 40 and now[0] >= 0.001  # spun on the clock to the deadline


def test_window_percentiles_and_late_ticks() -> None:
    s = LatenessStats()
    for i in range(1000):
        s.add(i * 1e-6)  # 0 … 999 µs
    s.add(0.012)  # one 12-ms stall
    w = s.take_window()
    assert w.ticks == 1001 and w.late_ticks == 1
    assert w.p50_s == pytest.approx(500e-6, abs=1.5e-6)
    assert w.p99_s == pytest.approx(990e-6, abs=1.5e-6)
    assert w.max_s == pytest.approx(0.012)
    assert s.take_window().ticks == 0  # a new window


def test_run_statistics_survive_windows_and_count_overruns() -> None:
    s = LatenessStats()
    for _ in range(3):
        for _ in range(99):
            s.add(50e-6)
        s.add(3e-3)
        s.take_window()
    s.skipped(150)
    assert s.take_window().late_ticks == 150
    run = s.run()
    assert run.ticks == 300 and run.late_ticks == 3
    assert run.p50_s == pytest.approx(60e-6)  # the 10-µs bin's upper edge
    assert run.p99_s == pytest.approx(60e-6)  # 3 % of ticks are late, 1 % is not enough
    assert run.max_s == pytest.approx(3e-3)
    assert run.overruns == 1 and run.skipped_ticks == 150
