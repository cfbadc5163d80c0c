"""End to end on serial boards: a server, two emulated boards (each a process behind a pty,
with a simulated person who watches its slot's patient page), two agents driving them with
``--device serial:<pty>`` (the host side is the real driver a clinic runs), one 20-s haptic
co-op trial with the ILMP at 30 ms.

The emulators run at SCHED_FIFO 81 (``--realtime auto``), above the agents' loops at 80: each
stands for a board with its own microcontroller, which no load on the PC delays. What one 2-core
machine can carry decided the rest (measured 2026-12-24, bench/README.md "the serial trial"):
each board and each loop takes ~25 % of a core, so two of each at real-time priority hold one
core and leave the other to the server and the agents' network processes (partner delay
33–35 ms on the emulated 30 ms, beside a CPU hog per core). Three boards at SCHED_FIFO took
~1.5 cores and the network fell behind by hundreds of ms; three at normal priority beside a hog
per core had their ticks delayed by the hogs and the room's figures left the band (tracking
error +0.55 cm, resultant force −2.9 N).

What is asserted: the trial completes on the two boards, is recorded with their device ids
and serial numbers slot by slot, the motors rendered the coupling within the boards' limit, each
person watched the trial on its slot's page, the link delay the agents measured is the emulated
30 ms plus the measured way up and down, and the room's tracking error and forces agree with
the same two people in the headless runner at that delay (tests/e2e/agreement.py's band, as
tests/e2e/test_network_trial.py holds ``--device sim`` to). The boards render exactly what they
are sent; the host adds back 0.9 of their calibrated belt friction (devices.serial.friction), as
the simulated robot's firmware does for ``sim`` — without it the resultant force ran ~2.3 N over
the band. Figures: bench/README.md, "the serial trial".
"""

from __future__ import annotations

import dataclasses
import os
import re
import signal
import statistics
import subprocess
import sys
from collections.abc import Iterator
from contextlib import ExitStack, contextmanager
from pathlib import Path

import numpy as np
import pytest

from devices.agent.device_spec import DEFAULT_FRICTION
from devices.people.population import sample_group
from devices.simulated_robot import RobotParams
from harness.launch import start_agent
from server.records import Store
from tests.devices.serial.driver_kit import calibration, home, save_calibration_dir
from tests.e2e.agreement import agreement_room, band_limit, headless_band, recorded_figures
from tests.e2e.cluster import cluster, load_log, stop_all, wait_exit

SECONDS = 20.0
#: The emulators' seeds: each one's simulated person is ``sample_group(seed, 1)[0]``.
SEEDS = (1, 2)
SERIALS = (1, 2)
N = len(SEEDS)
#: The emulators' scheduling (see the module's docstring).
EMULATOR_REALTIME = "auto"


@contextmanager
def boards(tmp: Path, view_url: str, patient_tokens: list[str]) -> Iterator[list[str]]:
    """The emulator processes, each watching its slot's patient page; yields their ports,
    each homed at mid travel as ``haptinet device calibrate`` leaves a board."""
    procs: list[subprocess.Popen[str]] = []
    try:
        paths = []
        for i, (seed, serial) in enumerate(zip(SEEDS, SERIALS, strict=True)):
            with open(tmp / f"emu{i}.err", "wb") as err:
                proc = subprocess.Popen(
                    [
                        sys.executable,
                        "-m",
                        "devices.serial.emulator",
                        "--seconds",
                        "240",
                        "--seed",
                        str(seed),
                        "--serial-number",
                        str(serial),
                        "--realtime",
                        EMULATOR_REALTIME,
                        "--person",
                        "healthy",
                        "--watch",
                        view_url,
                        "--watch-token",
                        patient_tokens[i],
                    ],
                    stdout=subprocess.PIPE,
                    stderr=err,
                    text=True,
                )
            procs.append(proc)
            assert proc.stdout is not None
            path = proc.stdout.readline().strip()
            assert path.startswith("/dev/"), (path, (tmp / f"emu{i}.err").read_text())
            paths.append(path)
        for path in paths:
            home(path)
        yield paths
    finally:
        for proc in procs:
            # As Ctrl-C does, it stops and says what it watched (SIGTERM: SIGINT is ignored by
            # a process a non-interactive shell started in the background, as CI may have).
            proc.send_signal(signal.SIGTERM)
        for proc in procs:
            try:
                proc.wait(timeout=10)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait(5)


def _agent(ws_base: str, token: str, path: str, tmp: Path, i: int) -> subprocess.Popen[bytes]:
    """``haptinet agent --device serial:<path>``, its loop pinned to core i mod the cores: an
    agent on a real robot pins its loop to the highest core by default (one robot per PC), and
    several on one test machine would then share that one core."""
    cores = sorted(os.sched_getaffinity(0))
    with open(tmp / f"agent{i}.err", "wb") as err:
        return start_agent(
            ws_base,
            token,
            f"serial:{path}",
            tmp / f"agent{i}",
            exit_after_trials=1,
            quiet=False,
            stderr=err,
            cpu=cores[i % len(cores)],
        )


def _output(tmp: Path) -> str:
    files = sorted([*tmp.glob("agent*.err"), *tmp.glob("emu*.err")])
    return "\n".join(f"--- {f.name}\n{f.read_text()}" for f in files)


@pytest.mark.asyncio
async def test_a_trial_on_two_serial_boards_is_recorded_with_their_ids(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    cal_dir = save_calibration_dir(tmp_path / "calibration", *(calibration(n) for n in SERIALS))
    monkeypatch.setenv("HAPTINET_CALIBRATION_DIR", str(cal_dir))
    async with cluster(tmp_path) as (srv, s):
        r = await s.post("/api/rooms", json=agreement_room(SECONDS, users=N))
        room = await r.json()
        rid = room["room"]["id"]
        with ExitStack() as stack:
            paths = stack.enter_context(
                boards(tmp_path, f"{srv.ws_base}/ws/view", room["tokens"]["patients"])
            )
            terminals = room["tokens"]["terminals"]
            procs = [
                _agent(srv.ws_base, tok, path, tmp_path, i)
                for i, (path, tok) in enumerate(zip(paths, terminals, strict=True))
            ]
            stack.callback(stop_all, procs)
            codes = await wait_exit(procs, 120.0)
            assert codes == [0] * N, _output(tmp_path)
        # Each emulator's person watched its own slot's page, and saw the trial there: at
        # least a tenth of the 30-Hz frames of its 20 s (the emulators have stopped by now and
        # said so on exit), and how much later than the fastest the frames came on average:
        # what the page's stream added to that person's visual delay.
        screen_late_s = []
        for i in range(N):
            said = (tmp_path / f"emu{i}.err").read_text()
            assert f"--watch: watching slot {i} on " in said, said
            seen = re.search(
                r"--watch: (\d+) frames seen, (\d+) of them in a trial \(arriving ([\d.]+) ms mean",
                said,
            )
            assert seen is not None, said
            assert int(seen.group(2)) >= 0.1 * SECONDS * 30, said  # it watched (30-Hz frames)
            screen_late_s.append(float(seen.group(3)) / 1e3)
        trials = (await (await s.get(f"/api/rooms/{rid}/trials")).json())["trials"]
        assert [
            (t["status"], t["predictor"], t["latency_profile"], t["condition"]) for t in trials
        ] == [("complete", "ilmp", "30ms", "haptic")], _output(tmp_path)
        tid = trials[0]["id"]

    store = Store(tmp_path / "server" / "haptinet.sqlite")
    try:
        recorded = store.trial_metrics(tid)
        devices = store.trial_devices(tid)
        logged = store.trial_log(tid)
    finally:
        store.close()
    # Each slot's board, as its agent read it from the board's Info: the emulator's device id
    # and the serial number it was started with, on the slot whose terminal token drove it.
    assert {i: (d.device_id, d.serial_number) for i, d in devices.items()} == {
        i: ("HN-LIN600", str(SERIALS[i])) for i in range(N)
    }
    assert [u["slot"] for u in recorded["users"]] == list(range(N))
    for i in range(N):
        assert len([row for row in logged if row.slot == i]) >= 0.5 * SECONDS * 100, i

    # The motors rendered the haptic coupling through the boards, within the boards' limit.
    logs = [load_log(tmp_path / f"agent{i}") for i in range(N)]
    for log in logs:
        assert float(np.mean(np.abs(log["command_n"]))) > 0.5
        assert float(np.max(np.abs(log["command_n"]))) <= 60.0

    # Each agent measured the emulated 30 ms on its partners' packets, plus at most the way up
    # and down as this run's records measured it (as tests/e2e/test_network_trial.py bounds it):
    # a machine too busy to carry the boards, their loops and the server fails here, with the
    # reason, rather than in the agreement below.
    up_s = [
        float(np.mean([row.rx_s - row.t_s for row in logged if row.slot == i])) for i in range(N)
    ]
    for u in recorded["users"]:
        assert 29.0 <= u["link_delay_ms"] <= 30.0 + 3e3 * max(up_s) + 3.0, (u, up_s)

    # Agreement with the same two people in the headless runner (the simulated terminal and
    # robots, whose firmware compensates the belt), at the partner delay the agents measured
    # and each person's visual delay plus what the page's stream added to it: within
    # tests/e2e/agreement.py's band, as the networked trial on ``--device sim`` is.
    measured_ms = statistics.fmean(u["link_delay_ms"] for u in recorded["users"])
    people = [
        dataclasses.replace(p, visual_delay_s=p.visual_delay_s + late)
        for p, late in zip(
            (sample_group(seed, size=1, kind="healthy")[0] for seed in SEEDS),
            screen_late_s,
            strict=True,
        )
    ]
    # On robots that compensate the share of the belt's friction the host does (the boards
    # render what they are sent, the host adds back DEFAULT_FRICTION of the calibrated friction,
    # which here is the belt's own), not the simulated firmware's full compensation: what
    # the 10 % left adds to the forces is the rig's, not a disagreement.
    rig = RobotParams(friction_comp_fraction=DEFAULT_FRICTION, friction_comp_error=0.0)
    band = headless_band(people, measured_ms, SECONDS, robot=rig)
    figures = recorded_figures(recorded)
    # Not the score: it counts 13 catches, and a person here catches through the patient page
    # (30-Hz frames, interpolated) where the headless person sees the target itself. Live it
    # misses one to three more (scores 77-100 against the headless 98, bench/README.md "the
    # serial trial"): a difference of the visual path, which the continuous figures below
    # (tracking error, forces) are not held hostage to. tests/e2e/test_network_trial.py, whose
    # people see the target as the headless ones do, holds the score too.
    del figures["score"]
    for key, value in figures.items():
        mean, sd = band[key]
        assert abs(value - mean) <= band_limit(key, sd), (key, value, mean, sd, _output(tmp_path))
