"""End to end over loopback (issue 18's first acceptance item): a networked trial with two
emulated amplifiers records their streams aligned to the server clock within 2 ms.

A ``haptinet physio emulate`` process publishes two amplifiers' EEG (500 Hz) and sEMG (1 kHz)
LSL streams and, every 1.5 s, a pulse on every channel of every stream at one instant of this
machine's clock; it writes, per stream, the LSL time of the pulse's first sample (the true time
of the event in that stream). Two device agents each record one amplifier (``--physio``) through
a 2-user trial and upload the trial's XDF file. Each pulse found in a recording, on the server
clock, must sit at its true time carried onto the server clock: true LSL time + the server
clock's offset from this machine's monotonic clock, which the test measures itself (the best of
30 ``GET /api/status`` round trips: uncertain by half that round trip, added to the bound).
"""

from __future__ import annotations

import hashlib
import json
import subprocess
import sys
import time
import uuid
from pathlib import Path

import numpy as np
import pytest

from physio.emulate import LSL_CONFIG
from physio.signals import find_events
from physio.xdf import read_xdf
from tests.e2e.agreement import agreement_room
from tests.e2e.cluster import agent_output, agents, cluster, stop_all, wait_exit

SECONDS = 8.0
USERS = 2
#: The acceptance bound (issue 18): event times on the server clock within 2 ms.
BOUND_S = 0.002


async def server_offset(session: object) -> tuple[float, float]:
    """(server clock − this machine's monotonic clock, the round trip it was measured in)."""
    best = (float("inf"), 0.0)
    for _ in range(30):
        t1 = time.monotonic()
        r = await session.get("/api/status")  # type: ignore[attr-defined]
        body = await r.json()
        t2 = time.monotonic()
        rtt = t2 - t1
        if rtt < best[0]:
            best = (rtt, float(body["server_time_s"]) - (t1 + t2) / 2.0)
    return best[1], best[0]


@pytest.mark.asyncio
async def test_two_emulated_amplifiers_are_recorded_on_the_server_clock_within_2_ms(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    cfg = tmp_path / "lsl_api.cfg"
    cfg.write_text(LSL_CONFIG)
    monkeypatch.setenv("LSLAPICFG", str(cfg))  # the emulator and the agents inherit it
    # Names of this run only: other processes on the machine may publish LSL streams too.
    amps = [f"hn{uuid.uuid4().hex[:8]}a{i}" for i in range(USERS)]
    events_file = tmp_path / "events.jsonl"
    emu_err = (tmp_path / "emulator.err").open("wb")
    emulator = subprocess.Popen(
        [sys.executable, "-m", "haptinet", "physio", "emulate"]
        + [arg for a in amps for arg in ("--amplifier", a)]
        + ["--event-every", "1.5", "--events-file", str(events_file), "--seconds", "90"],
        stderr=emu_err,
    )
    missing = f"{amps[1]}-nothing"

    def physio_args(i: int) -> list[str]:
        names = [f"{amps[i]}-eeg", f"{amps[i]}-emg"] + ([missing] if i == 1 else [])
        return ["--physio", ",".join(names), "--physio-dir", str(tmp_path / f"physio{i}")]

    try:
        # A 3-s countdown: the streams are opened when an agent starts, so the first trial's
        # recording reaches back to 2 s before its start only if they had that long.
        room_cfg = agreement_room(SECONDS, USERS, predictor="cvmp") | {"countdown_s": 3.0}
        async with cluster(tmp_path) as (srv, s):
            room = await (await s.post("/api/rooms", json=room_cfg)).json()
            rid = room["room"]["id"]
            procs = agents(srv, room["tokens"]["terminals"], tmp_path, extra_args=physio_args)
            try:
                codes = await wait_exit(procs, 90.0)
                assert codes == [0] * USERS, agent_output(tmp_path)
            finally:
                stop_all(procs)
            offset, rtt = await server_offset(s)
            trials = (await (await s.get(f"/api/rooms/{rid}/trials")).json())["trials"]
            assert [t["status"] for t in trials] == ["complete"]
            tid = trials[0]["id"]
            physio = await (await s.get(f"/api/trials/{tid}/physio")).json()
            room_m = (await (await s.get(f"/api/trials/{tid}")).json())["metrics"]["room"]
    finally:
        emulator.terminate()
        emulator.wait(10)
        emu_err.close()
    out = agent_output(tmp_path)

    truth: dict[str, list[float]] = {}
    for line in events_file.read_text().splitlines():
        e = json.loads(line)
        truth.setdefault(e["stream"], []).append(float(e["lsl_time"]) + offset)

    bound = BOUND_S + rtt / 2.0
    residuals: dict[int, list[float]] = {}
    for i in range(USERS):
        info, streams = read_xdf(tmp_path / f"physio{i}" / "trial-1.xdf")
        t0, seconds = float(info["t0"]), float(info["seconds"])
        by_name = {st.name: st for st in streams}
        assert set(by_name) == {f"{amps[i]}-eeg", f"{amps[i]}-emg", "haptinet-trial"}, out
        labels = [str(v[0]) for v in by_name["haptinet-trial"].samples]
        marks_t = by_name["haptinet-trial"].timestamps
        # The trial's start and end, and between them every catch and miss the referee
        # recorded, counted in order, heard within the trial (a last-tick one just after).
        assert labels[0] == "trial_start" and "trial_end:complete" in labels[-2:], labels
        events = [lab for lab in labels if lab.split(":")[0] in ("catch", "miss")]
        # (``dropped``: every item that came down, caught or missed.)
        caught, missed = int(room_m["caught"]), int(room_m["dropped"] - room_m["caught"])
        assert caught + missed >= 1, room_m
        assert [e for e in events if e.startswith("catch")] == [
            f"catch:{k}" for k in range(1, caught + 1)
        ], (labels, room_m)
        assert [e for e in events if e.startswith("miss")] == [
            f"miss:{k}" for k in range(1, missed + 1)
        ], (labels, room_m)
        assert t0 < float(marks_t[1]) and float(marks_t[-1]) <= t0 + seconds + 0.1, marks_t
        assert marks_t[0] == pytest.approx(t0, abs=1e-9)
        for kind in ("eeg", "emg"):
            st = by_name[f"{amps[i]}-{kind}"]
            assert st.synthetic
            # The recording covers the trial (2 s before to 1 s after), nothing lost.
            assert st.timestamps[0] <= t0 - 1.9 and st.timestamps[-1] >= t0 + seconds + 0.9
            gaps = np.diff(st.timestamps)
            assert float(np.max(gaps)) < 1.5 / st.nominal_srate
            found = find_events(st.samples, st.timestamps)
            inside = [
                t for t in truth[st.name] if st.timestamps[0] + 0.01 < t < st.timestamps[-1] - 0.01
            ]
            assert len(inside) >= 6, (st.name, inside, found)
            # Every event inside the recording is found, and everything found is an event
            # (each one matched to the nearest true time).
            near = [min(truth[st.name], key=lambda t, f=f: abs(t - f)) for f in found]
            assert set(inside) <= set(near) and len(set(near)) == len(found), (found, inside)
            res = [f - t for f, t in zip(found, near, strict=True)]
            assert max(abs(r) for r in res) <= bound, (st.name, res, rtt)
            residuals.setdefault(i, []).extend(res)
    # The two agents' clock mappings agree with each other within the bound too (no test
    # uncertainty in this one: both sides are the agents').
    assert abs(float(np.mean(residuals[0])) - float(np.mean(residuals[1]))) <= BOUND_S

    # The server took both uploads: the records hold both terminals' files, the stream the
    # second agent could not find is said, and the report analyses both.
    rows = {r["slot"]: r for r in physio["recordings"]}
    assert sorted(rows) == [0, 1], physio
    assert rows[0]["missing"] == [] and rows[1]["missing"] == [missing]
    for i in range(USERS):
        local = (tmp_path / f"physio{i}" / "trial-1.xdf").read_bytes()
        assert rows[i]["sha256"] == hashlib.sha256(local).hexdigest()
    report = physio["report"]
    assert report["synthetic"] is True
    assert sorted(report["engagement"]) == ["0", "1"]
    assert "0-1" in report["coherence"]
