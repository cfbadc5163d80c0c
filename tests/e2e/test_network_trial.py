"""End to end over loopback: a server process and three agent processes (each with its own 1 kHz
loop process) run a 10-s haptic co-op trial at 30 ms emulated delay with the ILMP."""

from __future__ import annotations

import csv
import io
import statistics
from pathlib import Path

import numpy as np
import pytest

from devices.people.population import sample_group
from server.records import Store
from tests.e2e.agreement import agreement_room, band_limit, headless_band, recorded_figures
from tests.e2e.cluster import agent_output, agents, cluster, load_log, stop_all, wait_exit

SEED = 3  # the simulated people: sample_group(3, 3), one per agent (sim:seed=3,member=i)
SECONDS = 10.0


@pytest.mark.asyncio
async def test_networked_trial_is_recorded_and_agrees_with_the_headless_runner(
    tmp_path: Path,
) -> None:
    async with cluster(tmp_path) as (srv, s):
        r = await s.post("/api/rooms", json=agreement_room(SECONDS))
        room = await r.json()
        rid = room["room"]["id"]
        procs = agents(srv, room["tokens"]["terminals"], tmp_path, seed=SEED)
        try:
            codes = await wait_exit(procs, 60.0)
            assert codes == [0, 0, 0], agent_output(tmp_path)
        finally:
            stop_all(procs)
        trials = (await (await s.get(f"/api/rooms/{rid}/trials")).json())["trials"]
        assert [
            (t["status"], t["predictor"], t["latency_profile"], t["condition"]) for t in trials
        ] == [("complete", "ilmp", "30ms", "haptic")]
        tid = trials[0]["id"]
        api = (await (await s.get(f"/api/trials/{tid}")).json())["metrics"]
        csv_text = await (await s.get(f"/api/trials/{tid}/csv")).text()

    # The records, read straight from the SQLite file.
    store = Store(tmp_path / "server" / "haptinet.sqlite")
    try:
        logged = store.trial_log(tid)
        recorded = store.trial_metrics(tid)
        frames = store.trial_frames(tid)
        devices = store.trial_devices(tid)
    finally:
        store.close()
    assert recorded == api
    # Each slot's hardware, as its agent said during the countdown: the simulated unit made by
    # the agent's --device sim:seed=3,member=i, and so in every CSV row of its slot.
    assert {i: (d.device_id, d.serial_number) for i, d in devices.items()} == {
        i: ("sim", f"seed={SEED},member={i}") for i in range(3)
    }
    assert [u["slot"] for u in recorded["users"]] == [0, 1, 2]
    # 100 Hz of game time from each of 3 terminals: one state per 10 ticks its loop stepped
    # (its own 1 kHz log says how many; a stall longer than the catch-up skips ticks, and says
    # so). Every one was recorded in order, none invented, but for the last few still on
    # their way when the server ended the trial (as many as 10-ms states fit in the time the
    # server measured a state takes to arrive, plus one).
    logs = [load_log(tmp_path / f"agent{i}") for i in range(3)]
    for i, log in enumerate(logs):
        rows = [row for row in logged if row.slot == i]
        ages = [row.rx_s - row.t_s for row in rows]
        in_flight = 1 + int(np.ceil(float(np.max(ages)) / 0.010))
        published = (len(log["t_game_s"]) + 9) // 10
        assert [row.seq for row in rows] == list(range(1, len(rows) + 1)), i
        assert published - in_flight <= len(rows) <= published, (i, len(rows), published)
        assert len(rows) >= 0.5 * SECONDS * 100, (i, len(rows))
    assert len(frames) == round(SECONDS * 100)

    # The CSV through the API is exactly what was recorded, row by row.
    rows = list(csv.DictReader(io.StringIO(csv_text)))
    assert len(rows) == len(logged)
    for row, rec in zip(rows, logged, strict=True):
        assert int(row["slot"]) == rec.slot and int(row["seq"]) == rec.seq
        assert float(row["x_m"]) == rec.x_m and float(row["force_n"]) == rec.force_n
        assert float(row["box_x_m"]) == rec.box_x_m and int(row["flags"]) == rec.flags
        assert row["device_serial"] == f"seed={SEED},member={rec.slot}"

    # Each agent's clock agreed with the server's (whose clock starts at 1000 s): packets were
    # stamped on the server clock. None from the future, and the fastest of ~1000 packets took
    # a few ms at most; an offset wrong by more would break one bound or the other.
    up_s = []
    for i in range(3):
        ages = [row.rx_s - row.t_s for row in logged if row.slot == i]
        assert -0.002 <= min(ages) < 0.010, (i, min(ages))
        up_s.append(float(np.mean(ages)))

    # Each agent measured the emulated 30 ms on its partners' packets: at least the 30 ms, and
    # at most that plus the way a packet takes up to the server and down again. The way up is
    # measured here, on this machine in this run (the mean age of the states the server
    # received: loop → pipe → network process → server; a mean, as the agents' figure is a mean
    # too, stalls included); the way down has the same hops plus one more of the same kind (the
    # relay's timer), so it counts as twice the way up.
    for u in recorded["users"]:
        assert 29.0 <= u["link_delay_ms"] <= 30.0 + 3e3 * max(up_s) + 3.0, (u, up_s)

    # Agreement with the headless runner: within 4 SD of its seed-to-seed spread (the networked
    # run differs in noise seeds, real timing and a 100 Hz referee), with a floor per metric for
    # when the spread happens to be tiny. The headless room runs at the partner delay the agents
    # measured in this run (the emulated 30 ms plus this machine's hops, which a loaded machine
    # stretches: tracking error grows with delay, ~2.1 cm at 30 ms to ~2.5 cm at 60 ms), so the
    # comparison is like for like on a fast or a slow machine.
    measured_ms = statistics.fmean(u["link_delay_ms"] for u in recorded["users"])
    people = sample_group(SEED, size=3, kind="healthy")
    band = headless_band(people, measured_ms, SECONDS)
    for key, value in recorded_figures(recorded).items():
        mean, sd = band[key]
        assert abs(value - mean) <= band_limit(key, sd), (key, value, mean, sd)

    # The agents' own 1 kHz logs: the motors rendered force and never exceeded the limit.
    for log in logs:
        assert (
            float(np.mean(np.abs(log["command_n"]))) > 0.5
            and np.max(np.abs(log["command_n"])) <= 60.0
        )
