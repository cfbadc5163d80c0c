"""``haptinet demo``'s load decisions: capacity → plan, report window → warning, run → summary.

The decisions are pure; they get constructed figures here. One test runs the real estimate for a
few hundred ticks and checks only that its result hangs together (never this machine's speed).
"""

from __future__ import annotations

import math
import os
from typing import Any

import pytest

from game import protocol as p
from haptinet import capacity as c
from haptinet.capacity import Capacity, LoopWatch, Tally, Window
from server.config import RoomConfig
from server.room import Room

US = 1e-6


def cap(tick_us: float, cores: int = 2, others: float = math.nan) -> Capacity:
    return Capacity(tick_us * US, tick_us * US, 1500, cores, others)


# -- capacity → plan ----------------------------------------------------------------------------
def test_three_agents_that_fit_are_kept_and_the_estimate_is_printed_in_one_line() -> None:
    plan = c.plan_load(cap(100.0, cores=2, others=0.0))
    # 3 loops × 100 µs × 1000 Hz = 0.3 core of 2 free cores.
    assert plan.agents == 3 and plan.fits
    assert plan.loop_share == pytest.approx(0.15)
    assert plan.lines[0] == (
        "this PC: one terminal tick costs 100 µs of CPU; 3 agents need ~15 % of 2 core(s)"
    )
    assert not any("instead of" in line for line in plan.lines)
    assert "no spin" in plan.lines[-1]


def test_three_that_do_not_fit_become_a_two_user_room_and_the_screen_says_why() -> None:
    plan = c.plan_load(cap(400.0, cores=2))
    # 3 × 0.4 core = 60 % of 2 cores (over the 50 % budget); 2 × 0.4 = 40 % fits.
    assert plan.agents == 2 and plan.wanted == 3 and plan.fits
    assert plan.loop_share == pytest.approx(0.4)
    assert "3 agents need ~60 % of 2 core(s)" in plan.lines[0]
    assert any("running 2 agents in a 2-user room (~40 %) instead of 3" in x for x in plan.lines)
    assert any("--agents 3" in x for x in plan.lines)


def test_a_pc_that_cannot_carry_even_two_says_the_figures_are_not_valid() -> None:
    plan = c.plan_load(cap(600.0, cores=2))
    assert plan.agents == c.MIN_AGENTS == 2
    assert not plan.fits
    assert any("cannot carry 2 agents at 1 kHz" in x and c.WHAT_IT_MEANS in x for x in plan.lines)


def test_a_tick_longer_than_the_period_means_no_terminal_keeps_1_khz() -> None:
    plan = c.plan_load(cap(1200.0, cores=8))
    assert not plan.fits
    assert any("longer than the 1-ms period" in x for x in plan.lines)


def test_the_load_of_other_processes_takes_cores_away() -> None:
    quiet = c.plan_load(cap(200.0, cores=2, others=0.0))
    busy = c.plan_load(cap(200.0, cores=2, others=1.0))
    assert quiet.agents == 3  # 0.6 core of 2
    assert busy.agents == 2  # 0.6 core of the 1 left would be 60 %; 0.4 of 1 is 40 %
    assert "need ~60 % of the 1.0 core(s) left of 2 (others are using 1.0)" in busy.lines[0]
    assert "others" not in quiet.lines[0]


def test_unknown_other_load_counts_every_core_free_and_affinity_limits_the_cores() -> None:
    assert cap(100.0, cores=2).free_cores == 2.0
    one = c.plan_load(cap(200.0, cores=1))
    assert one.agents == 2 and one.fits  # 3 × 0.2 = 60 % of 1 core; 2 × 0.2 = 40 %
    assert "of 1 core(s)" in one.lines[0]


def test_an_operator_pinned_number_is_kept_and_the_misfit_still_said() -> None:
    plan = c.plan_load(cap(400.0, cores=2), wanted=3, forced=True)
    assert plan.agents == 3 and not plan.fits
    assert any("cannot carry 3 agents" in x for x in plan.lines)
    assert not any("instead of" in x for x in plan.lines)


# -- report window → warning --------------------------------------------------------------------
@pytest.mark.parametrize(
    ("late", "p99_ms", "delay_ms", "reasons"),
    [
        (0, 0.3, 36.0, 0),
        (50, 0.9, 44.0, 0),  # exactly 5 % late, a 9.5-ms excess: at the limits, not over
        (51, 0.9, None, 1),
        (0, 1.2, None, 1),
        (0, 0.3, 45.0, 1),  # 10.5 ms above the 34.5-ms link
        (800, 75.0, 70.0, 3),
    ],
)
def test_a_window_is_behind_past_any_named_limit(
    late: int, p99_ms: float, delay_ms: float | None, reasons: int
) -> None:
    assert len(c.behind(Window(late, p99_ms, delay_ms, 34.5))) == reasons


def test_the_late_share_counts_skipped_ticks_and_never_passes_one() -> None:
    assert Window(1400, 80.0, None, None).late_share == 1.0
    assert Window(80, 2.0, None, None).late_share == pytest.approx(0.08)
    assert Window(0, 0.0, 50.0, None).link_excess_ms is None


def _status(trial: int | None, game_t_s: float, reports: list[dict[str, Any]]) -> dict[str, Any]:
    return {
        "trial": None if trial is None else {"number": trial, "game_t_s": game_t_s},
        "terminals": [{"slot": k, "report": r} for k, r in enumerate(reports)],
    }


def _rep(t_s: float, late: int = 0, p99: float = 0.2, delay: float | None = 35.0) -> dict[str, Any]:
    return {"t_s": t_s, "late_ticks": late, "loop_p99_ms": p99, "link_delay_ms": delay}


def test_the_watch_warns_once_per_trial_and_terminal_and_says_what_to_do() -> None:
    w = LoopWatch([34.5, 34.5])
    now = 105.0  # trial 1's game time 0 was server time 100
    bad = _rep(104.9, late=300, p99=20.0)
    lines = w.feed(_status(1, 5.0, [bad, _rep(104.9)]), now)
    assert len(lines) == 1
    assert "trial 1, terminal 0 falls behind" in lines[0] and "30 % of ticks late" in lines[0]
    assert "not valid measurements" in lines[0] and "haptinet doctor" in lines[0]
    assert "--agents" not in lines[0]  # two is the fewest a co-op can have
    # The same report seen again, then another bad one in the same trial: no new line.
    assert w.feed(_status(1, 5.0, [bad, _rep(104.9)]), now) == []
    assert w.feed(_status(1, 6.0, [_rep(105.9, late=500), _rep(105.9)]), now + 1) == []
    tallies = w.trial_tallies(1)
    assert [t.windows for t in tallies] == [2, 2]
    assert [t.behind for t in tallies] == [2, 0]
    assert tallies[0].late_share == pytest.approx(0.4)  # 800 of 2000
    # A new trial may warn again.
    lines = w.feed(_status(2, 3.0, [_rep(202.9), _rep(202.9, p99=4.0)]), 203.0)
    assert len(lines) == 1 and "trial 2, terminal 1" in lines[0]
    assert w.run[0].windows == 3 and w.run[1].behind == 1


def test_with_three_agents_the_warning_suggests_two() -> None:
    w = LoopWatch([37.3, 39.1, 42.0])
    lines = w.feed(_status(1, 5.0, [_rep(104.9, late=90), _rep(104.9), _rep(104.9)]), 105.0)
    assert len(lines) == 1 and "haptinet demo --agents 2" in lines[0]


def test_a_late_link_alone_is_blamed_on_the_relay_not_on_the_rendering() -> None:
    w = LoopWatch([34.5, 34.5])
    lines = w.feed(_status(1, 5.0, [_rep(104.9, delay=150.0), _rep(104.9, late=60)]), 105.0)
    assert len(lines) == 2
    assert "150 ms old on a 34.5-ms link" in lines[0] and c.LINK_MEANS[1:] in lines[0]
    assert "Forces are rendered late" not in lines[0]
    assert "6 % of ticks late" in lines[1] and "Forces are rendered late" in lines[1]
    assert all(c.NOT_VALID in x for x in lines)


def test_countdown_and_windows_reaching_back_before_game_time_zero_are_not_judged() -> None:
    w = LoopWatch([34.5])
    # Countdown: game time −1 s (the trial is being built; the motor holds zero force).
    assert w.feed(_status(1, -1.0, [_rep(99.0, late=900, p99=80.0)]), 99.0) == []
    # 0.6 s into the game: the window (1 s back) started in the countdown.
    assert w.feed(_status(1, 0.6, [_rep(100.5, late=900, p99=80.0)]), 100.6) == []
    assert w.trial_tallies(1)[0].windows == 0
    # Between trials nothing is judged at all.
    assert w.feed(_status(None, 0.0, [_rep(130.0, late=900)]), 130.0) == []
    # 1.5 s in: judged.
    assert len(w.feed(_status(1, 1.5, [_rep(101.4, late=900)]), 101.5)) == 1


def test_the_watch_reads_the_lobby_as_the_server_renders_it() -> None:
    room = Room("r1", RoomConfig(users=2, latency="intercity-ab"), now_s=100.0)
    room.on_report(0, p.Report(0.2, 9.0, 30.0, 120, 61.0, 12.0, 0, True), now_s=104.9)
    room.on_report(1, p.Report(0.1, 0.4, 0.9, 0, -1.0, 12.0, 0, True), now_s=104.9)
    status = room.status(105.0)
    assert status["trial"] is None  # no trial running: nothing to judge
    w = LoopWatch([34.5, 34.5])
    assert w.feed(status, 105.0) == []
    status["trial"] = {"number": 1, "game_t_s": 5.0}  # as if trial 1 had started at 100 s
    lines = w.feed(status, 105.0)
    assert len(lines) == 1 and "terminal 0" in lines[0]
    assert "12 % of ticks late" in lines[0] and "p99 9.0 ms" in lines[0]
    assert "61 ms old on a 34.5-ms link" in lines[0]
    assert w.run[1].windows == 1 and w.run[1].mean_delay_ms is None  # -1: no partner packets


# -- step down, summary -------------------------------------------------------------------------
def _tally(windows: int, behind: int) -> Tally:
    t = Tally()
    for k in range(windows):
        t.add(Window(100 if k < behind else 0, 0.5, 40.0, 34.5), k < behind)
    return t


def test_a_mostly_behind_trial_steps_down_but_never_below_two_agents() -> None:
    assert c.step_down([_tally(10, 5), _tally(10, 5), _tally(10, 6)], 3)
    assert not c.step_down([_tally(10, 4), _tally(10, 4), _tally(10, 6)], 3)  # 14 of 30
    assert not c.step_down([_tally(10, 10), _tally(10, 10)], 2)
    assert not c.step_down([Tally(), Tally(), Tally()], 3)  # nothing judged: no evidence


def test_the_summary_states_late_share_beside_lateness_and_a_verdict() -> None:
    good = c.summary_lines([_tally(20, 0), _tally(20, 0)], [34.5, 34.5])
    assert good[-1] == "this PC carried 2 agents at 1 kHz"
    bad = c.summary_lines([_tally(20, 2), _tally(20, 0), Tally()], [37.3, 39.1, 42.0])
    assert "terminal 0: 1.0 % of ticks late, worst p99 0.50 ms, 2 of 20 windows behind" in bad[1]
    assert "link 40.0 ms on 37.3 ms emulated" in bad[1]
    assert "terminal 2: no report window during a trial" in bad[3]
    assert bad[-1].startswith("this PC did NOT carry 3 agents at 1 kHz (2 of 40 windows behind)")
    assert c.summary_lines([Tally()], [None])[-1] == "no trial ran long enough to judge the loops"


# -- the real estimate, briefly -----------------------------------------------------------------
def test_the_real_estimate_runs_the_demo_terminal_and_hangs_together() -> None:
    got = c.measure(ticks=300, warmup_ticks=50)
    assert got.ticks == 300
    assert got.cores == len(os.sched_getaffinity(0))
    assert got.tick_cpu_s > 0.0 and got.tick_wall_s > 0.0
    # One thread's CPU time cannot exceed the wall time around it.
    assert got.tick_cpu_s <= got.tick_wall_s * 1.02
    assert math.isnan(got.others_busy_cores) or got.others_busy_cores >= 0.0
    plan = c.plan_load(got)
    assert plan.agents in (2, 3)
    assert f"costs {got.tick_cpu_s * 1e6:.0f} µs" in plan.lines[0]
    assert plan.loop_share == pytest.approx(c.loops_share(got, plan.agents))
