"""``haptinet replay``: the predictors replayed on recorded packets, checked against hand-worked
trials where the copy each predictor renders can be written down."""

from __future__ import annotations

import dataclasses
import json
import math
from pathlib import Path

import numpy as np
import pytest

from game.state import TerminalState
from haptinet.cli import main as haptinet_main
from haptinet.replay import (
    RecordedTrial,
    ReplayError,
    error_stats,
    link_profiles,
    load_recorded,
    replay_copy,
    replay_trial,
    truth_at,
)
from predictors.base import Channel
from predictors.nmp import NoPredictor
from server.records import LogRow, Store

T0 = 1000.0  # the server clock starts at 1000 s
UP_S = 0.002  # sender → server
N_PACKETS = 101  # k = 0..100, sent at k·10 ms of game time
SECONDS = 1.01


def ramp_rows(speed: tuple[float, ...] = (1.0, -1.0)) -> list[LogRow]:
    """Each slot u moves at ``speed[u]`` m/s from 0: x = speed·t, on the exact 10-ms grid."""
    rows = []
    for k in range(N_PACKETS):
        g = k * 0.010
        for u, v in enumerate(speed):
            rows.append(LogRow(u, k + 1, T0 + g, g, T0 + g + UP_S, v * g, v, 0.0, 0.0, 0.0, 0))
    return rows


def ramp_trial(
    link_delay_ms: float = 33.5, speed: tuple[float, ...] = (1.0, -1.0)
) -> RecordedTrial:
    return RecordedTrial(
        trial_id=7,
        users=len(speed),
        seconds=SECONDS,
        predictor="cvmp",
        trajectory="multisine",
        trajectory_seed=1,
        latency_profile="30ms",
        rows=ramp_rows(speed),
        link_delay_ms=[link_delay_ms] * len(speed),
    )


def test_link_profiles_read_the_room_label_with_pair_overrides() -> None:
    links = link_profiles("10ms;0-1=delay=50,jitter=2,1-2=20ms", 3)
    assert links[(0, 1)] == links[(1, 0)]
    assert (links[(0, 1)].delay_ms, links[(0, 1)].jitter_ms) == (50.0, 2.0)
    assert links[(1, 2)].delay_ms == links[(2, 1)].delay_ms == 20.0
    assert links[(0, 2)].delay_ms == links[(2, 0)].delay_ms == 10.0
    plain = link_profiles("30ms", 2)
    assert sorted(plain) == [(0, 1), (1, 0)]
    assert {(p.delay_ms, p.jitter_ms, p.loss) for p in plain.values()} == {(30.0, 0.0, 0.0)}
    with pytest.raises(ValueError):
        link_profiles("10ms;0-1", 2)


def test_a_packet_is_observed_on_the_first_tick_at_or_after_its_arrival() -> None:
    # x = 1, 2, 3 sent at 0, 10, 20 ms, arriving 30.5 ms later: handed over at 31, 41, 51 ms.
    packets = [
        TerminalState(1, k + 1, k * 0.01, float(k + 1), 0.0, 0.0, 0.0, 0.0) for k in range(3)
    ]
    arrival = [k * 0.01 + 0.0305 for k in range(3)]
    ticks = np.arange(60) * 0.001
    copy = replay_copy(packets, arrival, NoPredictor(Channel.PROXY), ticks)
    expected = [math.nan] * 31 + [1.0] * 10 + [2.0] * 10 + [3.0] * 9
    np.testing.assert_array_equal(copy, np.array(expected))


def test_a_partner_silent_longer_than_the_fade_is_not_scored() -> None:
    packets = [TerminalState(1, 1, 0.0, 0.5, 0.0, 0.0, 0.0, 0.0)]
    ticks = np.arange(200) * 0.001
    copy = replay_copy(packets, [0.0], NoPredictor(Channel.PROXY), ticks)
    # Received at 0; stale from 100 ms on (Terminal's default stale_after_s = 0.1).
    assert np.all(copy[:101] == 0.5) and np.all(np.isnan(copy[101:]))


def test_truth_interpolates_the_partners_packets_and_not_beyond() -> None:
    t = np.array([0.0, 0.01, 0.02])
    x = np.array([0.0, 0.004, 0.002])
    out = truth_at(t, x, np.array([-0.001, 0.0, 0.0025, 0.015, 0.02, 0.021]))
    np.testing.assert_allclose(out[1:5], [0.0, 0.001, 0.003, 0.002])
    assert math.isnan(out[0]) and math.isnan(out[5])


def test_error_stats_by_hand() -> None:
    mean, p95, mx, n = error_stats(np.array([1.0, 2.0, np.nan]), np.array([1.001, 1.998, 0.0]))
    # |errors| 1 mm and 2 mm; numpy's linear 95th percentile of two values: 1 + 0.95·(2 − 1).
    assert n == 2 and mx == pytest.approx(2.0)
    assert mean == pytest.approx(1.5) and p95 == pytest.approx(1.95)
    assert error_stats(np.array([np.nan]), np.array([0.0]))[3] == 0


def test_nmp_and_cvmp_on_a_steady_partner_match_the_hand_worked_ages() -> None:
    """Partners at ±1 m/s on a 30 ms link. The agent measured a mean age of 33.5 ms; the records
    explain 2 ms up + 30 ms emulated, and the hand-over adds half a tick on average, so the way
    down is 1.0 ms and packet k reaches the loop at exactly 10k + 33 ms."""
    report = replay_trial(ramp_trial(), ["nmp", "cvmp"], warmup_s=0.1)
    for a in report["arrival"]:
        assert a["downstream_ms"] == pytest.approx(1.0, abs=1e-9)
        assert a["replayed_link_delay_ms"] == pytest.approx(33.0, abs=1e-6)
    # NMP shows the latest packet: its error at tick t (ms) is the packet's age t − 10k (mm at
    # 1 m/s), for the newest k with 10k + 33 ≤ t. Scored ticks: 100 ms (warm-up) to 1000 ms
    # (the last packet, beyond which there is no truth).
    ages = []
    for t in range(100, 1001):
        k = max(kk for kk in range(N_PACKETS) if 10 * kk + 33 <= t)
        ages.append(float(t - 10 * k))
    assert min(ages) == 33.0 and max(ages) == 42.0
    pairs = {(p["receiver"], p["partner"], p["predictor"]): p for p in report["pairs"]}
    assert set(pairs) == {(i, j, n) for i, j in ((0, 1), (1, 0)) for n in ("nmp", "cvmp")}
    for i, j in ((0, 1), (1, 0)):
        nmp = pairs[(i, j, "nmp")]
        assert nmp["ticks"] == len(ages) == 901
        assert nmp["mean_mm"] == pytest.approx(float(np.mean(ages)), abs=1e-6)
        assert nmp["mean_mm"] == pytest.approx((90 * 375 + 40) / 901, abs=1e-6)
        assert nmp["p95_mm"] == pytest.approx(float(np.percentile(ages, 95)), abs=1e-6)
        assert nmp["max_mm"] == pytest.approx(42.0, abs=1e-6)
        # CVMP extrapolates x + v·age: on a constant-velocity partner it is exact.
        assert pairs[(i, j, "cvmp")]["max_mm"] < 1e-6
    assert report["position_error_mm"]["nmp"] == pytest.approx((90 * 375 + 40) / 901, abs=1e-6)


def test_a_fixed_way_down_replaces_the_calibration() -> None:
    # 5 ms down: packet k arrives at 10k + 37 ms; NMP's ages run 37..46 ms, mean 41.5 over cycles.
    report = replay_trial(ramp_trial(), ["nmp"], downstream_ms=5.0, warmup_s=0.1)
    ages = []
    for t in range(100, 1001):
        k = max(kk for kk in range(N_PACKETS) if 10 * kk + 37 <= t)
        ages.append(float(t - 10 * k))
    assert report["pairs"][0]["mean_mm"] == pytest.approx(float(np.mean(ages)), abs=1e-6)
    assert report["arrival"][0]["downstream_ms"] == pytest.approx(5.0)


def test_the_ilmp_stays_within_its_guard_of_cvmp_on_a_steady_partner() -> None:
    """The guard (predictors/ilmp.py) keeps the ILMP within r(age) = r₀ + ½·a_g·age² of the CVMP
    state (soft-clipped: strictly inside). CVMP is exact here, so the ILMP's error is below
    r at the oldest age replayed, 42 ms: 0.5 mm + ½·1 m/s²·(0.042 s)² = 0.500882 mm."""
    report = replay_trial(ramp_trial(speed=(0.1, -0.1)), ["ilmp"], warmup_s=0.1)
    bound_mm = (0.0005 + 0.5 * 1.0 * 0.042**2) * 1e3
    for p in report["pairs"]:
        assert p["ticks"] == 901 and p["max_mm"] < bound_mm, p


def test_a_solo_trial_has_nothing_to_replay() -> None:
    with pytest.raises(ReplayError, match="solo"):
        replay_trial(ramp_trial(speed=(1.0,)), ["nmp"])
    solo = dataclasses.replace(ramp_trial(), condition="solo")  # solo phase, several seats
    with pytest.raises(ReplayError, match="solo"):
        replay_trial(solo, ["nmp"])


def make_store(path: Path, rows: list[LogRow], link_delay_ms: float = 33.5) -> int:
    store = Store(path)
    try:
        store.add_room("r1", "room", {"users": 2}, None, T0)
        tr = store.start_trial(
            "r1", 1, "haptic", 10.0, "cvmp", "30ms", 2, SECONDS, "multisine", 1, T0, []
        )
        store.append_log(tr.id, rows)
        store.finish_trial(tr.id, T0 + 2, "complete", {}, [{"link_delay_ms": link_delay_ms}] * 2)
        return tr.id
    finally:
        store.close()


def test_the_command_reads_the_records_and_writes_json(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    db = tmp_path / "haptinet.sqlite"
    tid = make_store(db, ramp_rows())
    store = Store(db)
    try:
        trial = load_recorded(store, tid)
    finally:
        store.close()
    assert (trial.users, trial.latency_profile, list(trial.link_delay_ms)) == (
        2,
        "30ms",
        [33.5, 33.5],
    )
    out = tmp_path / "r.json"
    argv = ["replay", str(tid), "--records", str(db), "--predictors", "nmp", "--json"]
    assert haptinet_main([*argv, "--out", str(out)]) == 0
    printed = json.loads(capsys.readouterr().out)
    assert printed == json.loads(out.read_text())
    # The default warm-up scores from 1000 ms, and the last packet (the last truth) is at
    # 1000 ms: exactly one tick, whose NMP age is 1000 − 960 = 40 ms.
    assert [(p["ticks"], round(p["mean_mm"], 6)) for p in printed["pairs"]] == [(1, 40.0)] * 2
    assert haptinet_main(["replay", str(tid), "--records", str(db), "--predictors", "nmp"]) == 0
    text = capsys.readouterr().out
    assert "receiver  partner  predictor" in text and "40.00" in text
    with pytest.raises(SystemExit, match="no trial 99"):
        haptinet_main(["replay", "99", "--records", str(db)])
    with pytest.raises(SystemExit, match="no records file"):
        haptinet_main(["replay", "1", "--records", str(tmp_path / "missing.sqlite")])
