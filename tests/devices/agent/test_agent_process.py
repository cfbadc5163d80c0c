"""The agent as it runs: real processes (``python -m devices.agent``) against a fake server.

Each test starts one agent process (which spawns its loop process) and plays a short trial with
the fake server in ``fake_server.py``, whose clock runs 1000 s ahead of this machine's. The
1 kHz ``.npz`` logs the agent writes are read back to check what the motor did.
"""

from __future__ import annotations

import asyncio
import contextlib
import os
import sys
import time
from collections.abc import AsyncIterator, Callable
from pathlib import Path

import numpy as np
import pytest
import pytest_asyncio

from devices.safety import Flag
from game.protocol import End, Stop
from tests.devices.agent.fake_server import FakeServer

REPO = Path(__file__).resolve().parents[3]
pytestmark = pytest.mark.asyncio

AgentFactory = Callable[..., "asyncio.Future[asyncio.subprocess.Process]"]


class Agent:
    def __init__(self, proc: asyncio.subprocess.Process) -> None:
        self.proc = proc
        self.stderr = ""

    async def wait(self, timeout_s: float) -> int:
        assert self.proc.stderr is not None
        err = await asyncio.wait_for(self.proc.stderr.read(), timeout_s)
        self.stderr = err.decode()
        return await asyncio.wait_for(self.proc.wait(), timeout_s)

    def loop_pid(self) -> int:
        """The spawned loop process (not the resource tracker multiprocessing also starts)."""
        for entry in os.listdir("/proc"):
            if not entry.isdigit():
                continue
            try:
                stat = Path(f"/proc/{entry}/stat").read_text()
                cmdline = Path(f"/proc/{entry}/cmdline").read_bytes()
            except OSError:
                continue
            ppid = int(stat.rsplit(")", 1)[1].split()[1])
            if ppid == self.proc.pid and b"spawn_main" in cmdline:
                return int(entry)
        raise AssertionError("no loop process found")


@pytest_asyncio.fixture
async def agents(tmp_path: Path) -> AsyncIterator[Callable[..., object]]:
    started: list[Agent] = []

    async def start(server: FakeServer, *args: str, token: str = "tok-1") -> Agent:
        proc = await asyncio.create_subprocess_exec(
            sys.executable,
            "-m",
            "devices.agent",
            "--server",
            server.url,
            "--token",
            token,
            "--log-dir",
            str(tmp_path),
            *args,
            cwd=REPO,
            stdout=asyncio.subprocess.DEVNULL,
            stderr=asyncio.subprocess.PIPE,
        )
        agent = Agent(proc)
        started.append(agent)
        return agent

    yield start
    for agent in started:
        if agent.proc.returncode is None:
            with contextlib.suppress(ProcessLookupError):
                agent.proc.terminate()  # SIGTERM: motors off, logs, exit
            try:
                await asyncio.wait_for(agent.proc.wait(), 5.0)
            except TimeoutError:
                agent.proc.kill()
                await agent.proc.wait()


def load_log(directory: Path, trial: int = 1) -> dict[str, np.ndarray]:
    path = directory / f"trial-R1-{trial}-slot0.npz"
    with np.load(path) as data:
        return {k: data[k] for k in data.files}


async def test_hello_then_states_at_100_hz_on_the_server_clock(agents, tmp_path: Path) -> None:
    async with FakeServer() as server:
        agent = await agents(server, "--exit-after-trials", "1")
        await server.wait_for(lambda: server.ws is not None, 10.0)
        hello = server.hellos[0]
        assert hello.protocol == 1
        assert hello.token == "tok-1"
        assert hello.client.startswith("haptinet-agent/")
        assert hello.device.startswith("sim:seed=1")
        start = server.start_msg(seconds=1.6)
        await server.send(start)
        assert await agent.wait(15.0) == 0, agent.stderr

    states = server.states()
    # The agent's clock is 1000 s behind the server's: unsynced stamps would be 1000 s off.
    ages = [arrival - s.t for arrival, s in states]
    assert max(abs(a) for a in ages) < 0.020, (min(ages), max(ages))
    assert min(ages) > -0.002  # never stamped from the future
    seqs = [s.seq for _, s in states]
    assert seqs == list(range(1, len(seqs) + 1))
    steady = [s for _, s in states if start.t0 + 0.2 <= s.t < start.t0 + 1.2]
    assert 90 <= len(steady) <= 110  # 100 Hz
    assert all(start.t0 <= s.t < start.t0 + start.seconds for _, s in states)
    reports = server.reports()
    assert reports and any(r.enabled for _, r in reports)
    assert all(r.rtt_ms >= 0.0 for _, r in reports)

    log = load_log(tmp_path)
    n = len(log["t_game_s"])
    # Ticks at game times in [0, 1.6 s): 1600, or 1601 when the first one falls within float
    # rounding of 0 and the last within rounding of 1.6 s.
    assert 1550 <= n <= 1601
    assert np.all(np.diff(log["t_game_s"]) > 0.0009)
    assert np.allclose(log["t_server_s"] - log["t_game_s"], start.t0)
    assert log["copy_weight"].shape == (n, 0)
    assert str(log["end_reason"]) == "complete"
    assert np.max(np.abs(log["command_n"])) > 1.0  # the person pushed the resisted box
    assert "loop lateness over the run" in agent.stderr


async def test_stop_is_acked_at_once_and_the_motor_stays_at_zero(agents, tmp_path: Path) -> None:
    async with FakeServer() as server:
        agent = await agents(server, "--exit-after-trials", "1")
        await server.wait_for(lambda: server.ws is not None, 10.0)
        start = server.start_msg(seconds=3.0)
        await server.send(start)
        await server.wait_for(lambda: server.now() > start.t0 + 0.8, 5.0)
        sent = server.now()
        await server.send(Stop("therapist"))
        await server.wait_for(lambda: bool(server.stoppeds()), 2.0)
        arrival, ack = server.stoppeds()[0]
        assert arrival - sent < 0.05
        assert sent - 0.005 <= ack.t <= arrival + 0.001
        await asyncio.sleep(0.2)
        later = [s for t, s in server.states() if t > arrival + 0.02]
        assert later and all(s.flags & Flag.STOPPED for s in later)
        await server.send(End(start.trial, "stopped"))
        assert await agent.wait(10.0) == 0, agent.stderr

    log = load_log(tmp_path)
    before = log["t_server_s"] < ack.t
    after = log["t_server_s"] > ack.t + 0.001
    assert np.max(np.abs(log["command_n"][before])) > 0.5
    assert after.sum() > 100
    assert np.all(log["command_n"][after] == 0.0)
    assert np.all(log["stopped"][after] == 1)
    assert str(log["end_reason"]) == "stopped"


async def test_lost_server_fades_the_motor_and_the_agent_reconnects(agents, tmp_path: Path) -> None:
    server = FakeServer()
    await server.start()
    try:
        agent = await agents(server, "--exit-after-trials", "1")
        await server.wait_for(lambda: server.ws is not None, 10.0)
        start = server.start_msg(seconds=4.0)
        await server.send(start)
        await server.wait_for(lambda: server.now() > start.t0 + 1.0, 5.0)
        await server.stop()  # mid-trial
        await asyncio.sleep(0.3)
        await server.start()  # same port; a restarted server does not resume the trial
        await server.wait_for(lambda: len(server.hellos) >= 2, 5.0)
        assert server.hellos[1].token == "tok-1"
        # The trial ends locally once the server has not resumed it for 1 s.
        assert await agent.wait(10.0) == 0, agent.stderr
    finally:
        await server.stop()

    assert "link lost" in agent.stderr
    log = load_log(tmp_path)
    t, cmd, ok = log["t_game_s"], log["command_n"], log["link_ok"]
    i0 = int(np.argmax(ok == 0))
    assert ok[0] == 1 and i0 > 0
    t_drop = t[i0]
    assert 0.9 < t_drop < 1.3
    assert np.max(np.abs(cmd[(t > t_drop - 0.3) & (t < t_drop)])) > 1.0
    late = (t >= t_drop + 0.1) & (ok == 0)
    assert late.sum() > 200
    assert np.all(cmd[late] == 0.0)
    assert np.max(np.abs(np.diff(cmd))) <= 2.0 + 1e-9  # the fade is slew-limited, never a step
    assert np.all(log["flags"][late] & Flag.LINK_LOST)
    assert str(log["end_reason"]) == "link_lost"


async def test_auth_error_is_fatal_with_the_servers_message(agents) -> None:
    async with FakeServer(refuse=("auth", "token expired for room R1")) as server:
        agent = await agents(server, token="old-token")
        code = await agent.wait(10.0)
        await asyncio.sleep(0.3)
    assert code == 2
    assert "[auth]" in agent.stderr and "token expired for room R1" in agent.stderr
    assert len(server.hellos) == 1  # no retry


async def test_loop_process_sleeps_when_not_spinning(agents) -> None:
    async with FakeServer() as server:
        agent = await agents(server, "--spin-us", "0", "--exit-after-trials", "1")
        await server.wait_for(lambda: server.ws is not None, 10.0)
        start = server.start_msg(seconds=3.0)
        await server.send(start)
        await server.wait_for(lambda: server.now() > start.t0 + 0.3, 5.0)
        pid = agent.loop_pid()
        cpu0, wall0 = _cpu_s(pid), time.monotonic()
        await asyncio.sleep(2.0)
        cpu1, wall1 = _cpu_s(pid), time.monotonic()
        assert server.now() < start.t0 + start.seconds  # measured while the trial ran
        assert await agent.wait(10.0) == 0, agent.stderr
    # A spinning loop burns its core: ≈ 2 s of CPU in 2 s. Sleeping, one sim terminal takes
    # ~10 % here; 30 % leaves room for a loaded machine and still tells the two apart.
    assert cpu1 - cpu0 < 0.3 * (wall1 - wall0), cpu1 - cpu0


async def test_partner_packets_couple_and_a_dropped_partner_fades_smoothly(
    agents, tmp_path: Path
) -> None:
    async with FakeServer(users=2) as server:
        agent = await agents(server, "--exit-after-trials", "1")
        await server.wait_for(lambda: server.ws is not None, 10.0)
        start = server.start_msg(seconds=3.0, condition="haptic", users=2, slot=0)
        await server.send(start)
        # A still partner at the start position, its packets 30 ms old; it drops at game t=1.5 s.
        await server.partners(1, start.t0 + 1.5, age_s=0.030, x_m=start.x0)
        assert await agent.wait(10.0) == 0, agent.stderr

    delays = [r.link_delay_ms for t, r in server.reports() if start.t0 + 0.3 < t < start.t0 + 1.5]
    assert delays and all(25.0 < d < 37.0 for d in delays), delays
    log = load_log(tmp_path)
    t, w, cmd = log["t_game_s"], log["copy_weight"][:, 0], log["command_n"]
    assert log["partner_slots"].tolist() == [1]
    assert np.max(w[(t > 0.5) & (t < 1.5)]) > 0.99  # coupled while it talks
    assert np.all(w[t > 1.5 + 0.1 + 0.25 + 0.05] == 0.0)  # stale after 100 ms, gone 250 ms later
    # The weight ramps down through a smoothstep over 250 ms: steepest slope 1.5 / 250 per ms.
    fade = (t > 1.5) & (t < 2.0)
    assert np.max(np.abs(np.diff(w[fade]))) <= 1.5 / 250 + 1e-9
    # So the fade adds no force step of its own: the motor's steps while the partner fades stay
    # within those of coupled play (the simulated person tugging on a still partner).
    coupled = (t > 0.5) & (t < 1.5)
    assert np.max(np.abs(np.diff(cmd[fade]))) <= 1.1 * np.max(np.abs(np.diff(cmd[coupled])))
    assert np.all(log["flags"][(t > 1.7) & (t < 2.5)] & Flag.STALE_REMOTE)


def _cpu_s(pid: int) -> float:
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    ticks = os.sysconf("SC_CLK_TCK")
    return (int(fields[11]) + int(fields[12])) / ticks  # utime + stime


async def test_sigterm_mid_trial_turns_off_saves_the_log_and_exits_0(
    agents, tmp_path: Path
) -> None:
    async with FakeServer() as server:
        agent = await agents(server)
        await server.wait_for(lambda: server.ws is not None, 10.0)
        start = server.start_msg(seconds=10.0)
        await server.send(start)
        await server.wait_for(lambda: server.now() > start.t0 + 0.5, 5.0)
        agent.proc.terminate()
        assert await agent.wait(10.0) == 0, agent.stderr
    log = load_log(tmp_path)
    assert str(log["end_reason"]) == "exit"
    assert 0.45 < log["t_game_s"][-1] < 1.5
    assert "loop lateness over the run" in agent.stderr


async def test_the_loop_process_turns_off_and_exits_when_the_network_process_dies(
    agents, tmp_path: Path
) -> None:
    async with FakeServer() as server:
        agent = await agents(server)
        await server.wait_for(lambda: server.ws is not None, 10.0)
        start = server.start_msg(seconds=10.0)
        await server.send(start)
        await server.wait_for(lambda: server.now() > start.t0 + 0.5, 5.0)
        loop_pid = agent.loop_pid()
        agent.proc.kill()  # SIGKILL: no goodbye to the loop process
        await agent.proc.wait()
        deadline = time.monotonic() + 3.0
        while _alive(loop_pid) and time.monotonic() < deadline:
            await asyncio.sleep(0.02)
        assert not _alive(loop_pid)
    log = load_log(tmp_path)
    assert str(log["end_reason"]) == "parent_gone"


def _alive(pid: int) -> bool:
    try:
        state = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
    except OSError:
        return False
    return state != "Z"  # an orphan's zombie is dead, only not yet reaped


async def test_a_dropped_connection_resumes_the_trial_when_the_server_resends_start(
    agents, tmp_path: Path
) -> None:
    async with FakeServer() as server:
        agent = await agents(server, "--exit-after-trials", "1")
        await server.wait_for(lambda: server.ws is not None, 10.0)
        start = server.start_msg(seconds=2.5)
        await server.send(start)
        await server.wait_for(lambda: server.now() > start.t0 + 0.8, 5.0)

        async def resend(s: FakeServer) -> None:
            await s.send(start)  # what a server does for a terminal rejoining a running trial

        server.on_welcome = resend
        ws = server.ws
        assert ws is not None
        await ws.close(1011, "going away for a moment")
        assert await agent.wait(10.0) == 0, agent.stderr

    assert len(server.hellos) == 2
    log = load_log(tmp_path)
    t, ok, cmd = log["t_game_s"], log["link_ok"], log["command_n"]
    lost = t[ok == 0]
    assert lost.size and lost[0] > 0.8 and lost[-1] - lost[0] < 0.5  # back within the backoff
    assert np.all(ok[t > lost[-1]] == 1)
    assert np.max(np.abs(cmd[t > lost[-1] + 0.3])) > 1.0  # the motor renders again
    assert np.all(np.diff(t) > 0.0009)  # the re-welcome did not step game time back
    assert str(log["end_reason"]) == "complete"
    assert "resumed" in agent.stderr
