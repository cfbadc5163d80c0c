"""End to end: ``haptinet replay`` on a real recorded networked trial reproduces the position
error of the copies the live terminals rendered.

A server process and three agent processes run an 8-s haptic co-op trial at 30 ms emulated delay
with the ILMP. Each agent's 1 kHz log holds the copies its terminal rendered (``copy_x_m``, with
``copy_weight``; devices/agent/trial_log.py): the live position error.

The live figure is then computed with the replay's own definition of the truth (the partner's
recorded packets, interpolated) on the live ticks, so the two differ only by the copies: the
live one from the packets as they really arrived, the replay's from the arrival it rebuilds out
of the records (server receive time + emulated 30 ms + the calibrated way down). Given the
arrivals as the live loop took them (the log's ``rx``), the replay renders the identical copy on
every tick: that is asserted exactly, since it holds however late a busy machine delivers the
packets. The rebuilt arrivals miss one thing: a packet the receiving PC read late (a stall of its
network or loop process; the records cannot see it), after which the live copy is worse than the
replay's. So the replay from the records alone is held never to be worse than the live figure
by more than the stated tolerance, and the replay from the records with only those late reads put
back (each packet the log shows taken more than LATE_READ_S after its rebuilt arrival) is held to
it both ways. On a quiet PC the two are the same replay; on a loaded one (a 32-ms stall of one
receiver, live p95 3.0 mm where the records' replay gave 2.4) only the second is.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from game.trial_metrics import WARMUP_S
from game.trial_plan import trial_trajectory
from haptinet.cli import main as haptinet_main
from haptinet.replay import (
    TOLERANCE_MM,
    TOLERANCE_REL,
    as_state,
    downstream_s,
    error_stats,
    game_t0,
    link_profiles,
    load_recorded,
    packets_of,
    replay_copy,
    truth_at,
)
from predictors.base import Channel
from predictors.dataset import load_dataset
from predictors.ilmp import TrajectoryWindow
from predictors.registry import make_predictor
from server.records import Store
from tests.e2e.agreement import agreement_room
from tests.e2e.cluster import agent_output, agents, cluster, load_log, stop_all, wait_exit

SECONDS = 8.0
#: Beyond the way down's own spread (the rebuilt arrival − the tick the live loop took a packet
#: on a quiet PC: 1st–99th percentile −1.5 … +3.4 ms), a read is late.
LATE_READ_S = 4e-3


@pytest.mark.asyncio
async def test_replay_reproduces_the_live_copies_position_error(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    async with cluster(tmp_path) as (srv, s):
        r = await s.post("/api/rooms", json=agreement_room(SECONDS))
        room = await r.json()
        procs = agents(srv, room["tokens"]["terminals"], tmp_path, seed=3)
        try:
            codes = await wait_exit(procs, 45.0)
            assert codes == [0, 0, 0], agent_output(tmp_path)
        finally:
            stop_all(procs)
        tid = (await (await s.get(f"/api/rooms/{room['room']['id']}/trials")).json())["trials"][0][
            "id"
        ]

    records = tmp_path / "server" / "haptinet.sqlite"
    store = Store(records)
    try:
        trial = load_recorded(store, tid)
    finally:
        store.close()
    assert (trial.users, trial.predictor, trial.latency_profile) == (3, "ilmp", "30ms")

    # The command, as a lab runs it.
    out = tmp_path / "replay.json"
    assert haptinet_main(["replay", str(tid), "--records", str(records), "--out", str(out)]) == 0
    printed = capsys.readouterr().out
    report = json.loads(out.read_text())
    assert len(report["pairs"]) == 3 * 2 * 3 and "receiver  partner  predictor" in printed

    rows = trial.rows
    t0 = game_t0(rows)
    links = link_profiles(trial.latency_profile, trial.users)
    target = TrajectoryWindow(
        trial_trajectory(trial.trajectory, trial.trajectory_seed, trial.seconds)
    )
    live_means: list[float] = []
    fixed_means: list[float] = []
    replay_means: list[float] = []
    on_live_ticks: list[float] = []
    for i in range(3):
        log = load_log(tmp_path / f"agent{i}")
        remotes = [int(j) for j in log["partner_slots"]]
        g = log["t_game_s"]
        delta = downstream_s(rows, i, links, trial.link_delay_ms[i])
        for s_idx, j in enumerate(remotes):
            pk = packets_of(rows, j)
            states = [as_state(row) for row in pk]
            t_sent = np.array([st.t_sent_s for st in states])
            true_x = truth_at(t_sent, np.array([st.proxy_x_m for st in states]), g)
            true_x[g < WARMUP_S] = np.nan
            live_x = np.where(log["copy_weight"][:, s_idx] > 0.0, log["copy_x_m"][:, s_idx], np.nan)
            live_mean, live_p95, _, live_n = error_stats(live_x, true_x)
            assert live_n > 0.8 * (SECONDS - WARMUP_S) * 1000, (i, j, live_n)
            # The replay's machinery, given the arrivals as the live loop took them (the log's
            # rx: the tick of each packet, and when its ILMP plan judged the packet's age): the
            # very copy the live terminal rendered, tick by tick. This holds on any machine,
            # however late its packets came.
            rx = log["rx"][log["rx"][:, 1] == j]
            seqs = rx[:, 2].astype(int).tolist()
            taken = dict(zip(seqs, rx[:, 0].tolist(), strict=True))
            judged_at = dict(zip(seqs, rx[:, 3].tolist(), strict=True))
            live_arrival = [taken.get(st.seq, np.inf) for st in states]
            judged = [judged_at.get(st.seq, np.inf) for st in states]
            pred = make_predictor("ilmp", Channel.PROXY, target=target)
            exact_x = replay_copy(states, live_arrival, pred, g, judged_s=judged)
            on = np.isfinite(live_x) & (g >= WARMUP_S)
            assert np.isfinite(exact_x[on]).all(), (i, j)
            exact = float(np.mean(np.abs(exact_x[on] - live_x[on]) < 1e-9))
            # The replay's copy on the very ticks the live loop ran, from the arrivals it
            # rebuilds out of the records: it differs from the live one near the packets the
            # receiving PC took late (a stall the records cannot see), so the share of identical
            # ticks is this machine's, reported; the error figures are held to the tolerance.
            arrival = [row.rx_s - t0 + links[(j, i)].delay_ms * 1e-3 + delta for row in pk]
            pred = make_predictor("ilmp", Channel.PROXY, target=target)
            rep_x = replay_copy(states, arrival, pred, g)
            rep_mean, rep_p95, _, _ = error_stats(rep_x, true_x)
            # The same, with the packets this PC read late put back at the tick it took them.
            late = [
                took if np.isfinite(took) and took - at > LATE_READ_S else at
                for took, at in zip(live_arrival, arrival, strict=True)
            ]
            n_late = sum(a != b for a, b in zip(late, arrival, strict=True))
            fix_mean, fix_p95 = rep_mean, rep_p95  # the same replay when nothing was late
            if n_late:
                pred = make_predictor("ilmp", Channel.PROXY, target=target)
                fix_mean, fix_p95, _, _ = error_stats(replay_copy(states, late, pred, g), true_x)
            both = np.isfinite(rep_x) & np.isfinite(live_x) & np.isfinite(true_x)
            diff_mm = np.abs(rep_x[both] - live_x[both]) * 1e3
            same = float(np.mean(diff_mm < 1e-6))
            pair = next(
                p
                for p in report["pairs"]
                if (p["receiver"], p["partner"], p["predictor"]) == (i, j, "ilmp")
            )
            live_means.append(live_mean)
            replay_means.append(pair["mean_mm"])
            on_live_ticks.append(rep_mean)
            fixed_means.append(fix_mean)
            late_ms = float(np.max(log["lateness_s"])) * 1e3
            why = (i, j, live_mean, live_p95, rep_mean, rep_p95, fix_p95, n_late, pair, exact)
            print(why, same, late_ms)
            assert exact == 1.0, why
            # The stated tolerance (haptinet/replay.py) on a pair's p95: both ways once the late
            # reads are put back; from the records alone, the replay is never the worse.
            tol_p95 = 2 * TOLERANCE_MM + TOLERANCE_REL * live_p95
            assert abs(fix_p95 - live_p95) <= tol_p95, why
            assert rep_p95 - live_p95 <= tol_p95, why
    # The trial's figure (the mean over its pairs, the headless runner's position_error_mm),
    # from the command (its own 1-ms grid) and from the replay on the live ticks.
    live_fig = float(np.mean(live_means))
    tol = TOLERANCE_MM + TOLERANCE_REL * live_fig
    assert report["position_error_mm"]["ilmp"] - live_fig <= tol, (live_means, replay_means)
    assert float(np.mean(on_live_ticks)) - live_fig <= tol, (live_means, on_live_ticks)
    assert abs(float(np.mean(fixed_means)) - live_fig) <= tol, (live_means, fixed_means)
    # And the other predictors were replayed too: on a 30 ms link NMP's lag is the worst.
    pe = report["position_error_mm"]
    assert pe["nmp"] > pe["cvmp"] and pe["nmp"] > pe["ilmp"], pe

    # The same recorded trial as ILMP training data, in the format ``haptinet train`` reads.
    ds = tmp_path / "dataset"
    argv = ["dataset", "--from-records", str(records), "--trials", str(tid), "--out", str(ds)]
    assert haptinet_main(argv) == 0
    (rec,) = load_dataset(ds)
    assert rec.series["proxy_x_m"].shape[1] == 3
    assert len(rec.t_s) >= 0.9 * SECONDS * 100, len(rec.t_s)
    # On its grid, slot 0's column is slot 0's recorded motion (to interpolation over ≤ 10 ms).
    own = packets_of(rows, 0)
    t_own = np.array([row.game_t_s for row in own])
    x_own = np.array([row.x_m for row in own])
    k = np.searchsorted(t_own, rec.t_s).clip(1, len(t_own) - 1)
    between = np.minimum(x_own[k - 1], x_own[k]) - 1e-12, np.maximum(x_own[k - 1], x_own[k]) + 1e-12
    assert np.all(
        (rec.series["proxy_x_m"][:, 0] >= between[0])
        & (rec.series["proxy_x_m"][:, 0] <= between[1])
    )
