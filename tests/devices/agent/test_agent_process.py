"""The agent as it runs: real processes (``python -m devices.agent``) against a fake server.

Each test starts one agent process (which spawns its loop process) and plays a short trial with
the fake server in ``fake_server.py``, whose clock runs 1000 s ahead of this machine's. The
1 kHz ``.npz`` logs the agent writes are read back to check what the motor did.
"""

from __future__ import annotations

import asyncio
import contextlib
import itertools
import os
import re
import socket
import sys
import time
from collections.abc import AsyncIterator, Callable
from pathlib import Path

import numpy as np
import pytest
import pytest_asyncio

from bench.loop_procs import loop_pid
from devices.interface import DeviceLimits
from devices.safety import Flag
from game.protocol import End, State, Stop, Stopped
from tests.devices.agent.fake_server import FakeServer

REPO = Path(__file__).resolve().parents[3]
pytestmark = pytest.mark.asyncio

#: How long an agent may take to start (spawn its loop process, import, warm up) and to exit. Not
#: a property: a bound that only keeps a broken run from hanging, generous for a slow, busy PC.
STARTUP_S = 60.0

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
        """The spawned loop process (the finder ``haptinet bench loop`` uses too)."""
        pid = loop_pid(self.proc.pid)
        assert pid is not None, "no loop process found"
        return pid


@pytest_asyncio.fixture
async def agents(tmp_path: Path) -> AsyncIterator[Callable[..., object]]:
    started: list[Agent] = []

    async def start(
        server: FakeServer, *args: str, token: str = "tok-1", url: str | None = None
    ) -> Agent:
        """An agent for ``server`` (``url``: for another first server than it, e.g. a dead
        one; ``args`` may add more ``--server``)."""
        proc = await asyncio.create_subprocess_exec(
            sys.executable,
            "-m",
            "devices.agent",
            "--server",
            server.url if url is None else url,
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


def _skipped_ticks(stderr: str) -> int:
    """The ticks the loop skipped over the run, from the summary it prints at exit."""
    found = re.search(r"\((\d+) ticks skipped\)", stderr)
    assert found, stderr
    return int(found.group(1))


def load_log(directory: Path, trial: int = 1) -> dict[str, np.ndarray]:
    path = directory / f"trial-R1-{trial}-slot0.npz"
    with np.load(path) as data:
        return {k: data[k] for k in data.files}


async def test_hello_then_states_at_100_hz_on_the_server_clock(agents, tmp_path: Path) -> None:
    async with FakeServer() as server:
        agent = await agents(server, "--exit-after-trials", "1")
        await server.wait_for(lambda: server.ws is not None, STARTUP_S)
        hello = server.hellos[0]
        assert hello.protocol == 2  # the newest it speaks; this server welcomes it at 1
        assert server.version == 1
        assert hello.token == "tok-1"
        assert hello.client.startswith("haptinet-agent/")
        assert hello.device.startswith("sim:seed=1")
        start = server.start_msg(seconds=1.6)
        await server.send(start)
        assert await agent.wait(STARTUP_S) == 0, agent.stderr

    states = server.states()
    # The agent's clock is 1000 s behind the server's: unsynced stamps would be 1000 s off.
    # Stamps are never from the future, and the fastest of ~160 packets took a few ms at most:
    # an offset wrong by more than that would show in one bound or the other, however slow
    # the machine (the typical packet's transit is this machine's speed, not a property).
    ages = [arrival - s.t for arrival, s in states]
    assert -0.002 < min(ages) < 0.010, (min(ages), max(ages))
    seqs = [s.seq for _, s in states]
    assert seqs == list(range(1, len(seqs) + 1))
    assert all(start.t0 <= s.t < start.t0 + start.seconds for _, s in states)
    reports = server.reports()
    assert reports and any(r.enabled for _, r in reports)
    assert all(r.rtt_ms >= 0.0 for _, r in reports)

    log = load_log(tmp_path)
    n = len(log["t_game_s"])
    # Ticks at game times in [0, 1.6 s): 1600 on a 1-ms grid, one more or less where float
    # rounding puts an end tick on either side of its boundary or the clock offset is slewed
    # (≤ 10 µs per tick) during the trial; fewer only by the ticks the loop says it skipped (a
    # stall longer than its catch-up), never silently.
    assert 1599 - _skipped_ticks(agent.stderr) <= n <= 1601
    # One state every 10 stepped ticks (100 Hz of game time), each stamped with its tick's own
    # server time, and every one of them reached the server.
    assert len(states) == (n + 9) // 10
    assert [s.t for _, s in states] == log["t_server_s"][::10].tolist()
    assert np.all(np.diff(log["t_game_s"]) > 0.0009)
    assert np.allclose(log["t_server_s"] - log["t_game_s"], start.t0)
    assert log["copy_weight"].shape == (n, 0)
    assert str(log["end_reason"]) == "complete"
    assert np.max(np.abs(log["command_n"])) > 1.0  # the person pushed the resisted box
    assert "loop lateness over the run" in agent.stderr


async def test_stop_is_acked_at_once_and_the_motor_stays_at_zero(agents, tmp_path: Path) -> None:
    async with FakeServer() as server:
        agent = await agents(server, "--exit-after-trials", "1")
        await server.wait_for(lambda: server.ws is not None, STARTUP_S)
        start = server.start_msg(seconds=3.0)
        await server.send(start)
        await server.wait_for(lambda: server.now() > start.t0 + 0.8, 5.0)
        sent = server.now()
        await server.send(Stop("therapist"))
        await server.wait_for(lambda: bool(server.stoppeds()), 2.0)
        arrival, ack = server.stoppeds()[0]
        # The ack carries the server time the loop read the STOP: after it was sent (to within
        # the clock sync, which the agent's measured round trip bounds) and before it came back.
        rtt_s = max((r.rtt_ms for _, r in server.reports()), default=0.0) * 1e-3
        assert sent - max(0.002, rtt_s) <= ack.t <= arrival + 0.001
        # Frames keep their order on the way up: every state behind the ack is a stopped one
        # (waited for: 20 states behind it, one per 10 of the loop's ticks, so the log below
        # holds 200 stopped ticks or so, however busy the machine).
        i_ack = next(i for i, (_, msg) in enumerate(server.received) if isinstance(msg, Stopped))

        def behind() -> list[State]:
            return [msg for _, msg in server.received[i_ack:] if isinstance(msg, State)]

        await server.wait_for(lambda: len(behind()) >= 20, 10.0)
        later = behind()
        assert later and all(s.flags & Flag.STOPPED for s in later)
        await server.send(End(start.trial, "stopped"))
        assert await agent.wait(STARTUP_S) == 0, agent.stderr

    log = load_log(tmp_path)
    stopped = np.flatnonzero(log["stopped"])
    assert stopped.size > 100
    first = stopped[0]
    # STOP acts on the next tick the loop runs after reading it: that tick ran (its deadline
    # plus its lateness, on the server clock) after the read, the tick before it ran before.
    ran_at = log["t_server_s"] + log["lateness_s"]
    assert ran_at[first - 1] <= ack.t + 1e-4 <= ran_at[first] + 2e-4
    assert np.all(log["stopped"][first:] == 1)
    assert np.all(log["command_n"][first:] == 0.0)
    assert np.max(np.abs(log["command_n"][:first])) > 0.5  # it was rendering force before
    assert str(log["end_reason"]) == "stopped"


async def test_lost_server_fades_the_motor_and_the_agent_reconnects(agents, tmp_path: Path) -> None:
    server = FakeServer()
    await server.start()
    try:
        agent = await agents(server, "--exit-after-trials", "1")
        await server.wait_for(lambda: server.ws is not None, STARTUP_S)
        start = server.start_msg(seconds=4.0)
        await server.send(start)
        await server.wait_for(lambda: server.now() > start.t0 + 1.0, 5.0)
        t_stop = server.now() - start.t0
        await server.stop()  # mid-trial
        await asyncio.sleep(0.3)
        await server.start()  # same port; a restarted server does not resume the trial
        await server.wait_for(lambda: len(server.hellos) >= 2, STARTUP_S)
        assert server.hellos[1].token == "tok-1"
        # The trial ends locally once the server has not resumed it for 1 s.
        assert await agent.wait(STARTUP_S) == 0, agent.stderr
    finally:
        await server.stop()

    assert "link lost" in agent.stderr
    log = load_log(tmp_path)
    t, cmd, ok = log["t_game_s"], log["command_n"], log["link_ok"]
    i0 = int(np.argmax(ok == 0))
    assert ok[0] == 1 and i0 > 0
    t_drop = t[i0]
    # The link dropped only once the server went away (to within the clock sync).
    assert t_drop > t_stop - 0.005
    assert np.max(np.abs(cmd[(t > t_drop - 0.3) & (t < t_drop)])) > 1.0
    # Faded to zero within 80 ticks of the loop learning of the loss (100 with a margin),
    # counted in the loop's own ticks: a stall's skipped ticks move game time, not the fade.
    late = (np.arange(len(t)) >= i0 + 100) & (ok == 0)
    # The server was away ≥ 0.3 s (its restart came after that sleep), so ~200 ticks or more
    # are down past the fade; a loaded machine's loop may run fewer (a stall's catch-up skips
    # ticks), so the bound asks only for enough of them to see the motor stay at zero.
    assert late.sum() > 50
    assert np.all(cmd[late] == 0.0)
    assert np.max(np.abs(np.diff(cmd))) <= 2.0 + 1e-9  # the fade is slew-limited, never a step
    assert np.all(log["flags"][late] & Flag.LINK_LOST)
    assert str(log["end_reason"]) == "link_lost"


async def test_a_server_gone_for_good_is_retried_with_backoff_then_given_up(agents) -> None:
    server = FakeServer()
    await server.start()
    try:
        agent = await agents(server, "--give-up-after", "2")
        await server.wait_for(lambda: server.ws is not None, STARTUP_S)
        await server.stop()  # and it never comes back
        t_gone = time.monotonic()
        code = await agent.wait(STARTUP_S)
        waited = time.monotonic() - t_gone
    finally:
        await server.stop()
    assert code == 4, agent.stderr
    # It tried for the whole bound (backoff 0.1 s doubling to 2 s: a handful of attempts), said
    # so, and then said why it stopped; it never took the lost server for a refusal.
    assert waited >= 2.0
    assert "link lost" in agent.stderr and "retrying every ≤ 2 s" in agent.stderr
    said = r"retrying every ≤ 2 s \((\d+ attempts in \d+ s, )?giving up after 2 s\)"
    assert re.search(said, agent.stderr), agent.stderr
    assert re.search(r"no server for \d+ s \(.*\): giving up", agent.stderr), agent.stderr
    assert "[auth]" not in agent.stderr


async def test_the_give_up_bound_counts_from_the_loss_not_from_the_welcome(agents) -> None:
    # A link that lived longer than the bound, then lost: the agent still tries for the whole
    # bound after the loss (it does not count the time it was connected).
    server = FakeServer()
    await server.start()
    try:
        agent = await agents(server, "--give-up-after", "2")
        await server.wait_for(lambda: server.ws is not None, STARTUP_S)
        await asyncio.sleep(3.0)
        await server.stop()
        t_gone = time.monotonic()
        code = await agent.wait(STARTUP_S)
        waited = time.monotonic() - t_gone
    finally:
        await server.stop()
    assert code == 4, agent.stderr
    assert waited >= 2.0, agent.stderr


def _dead_url() -> str:
    """A loopback address where nothing listens (a cluster node that died)."""
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    return f"ws://127.0.0.1:{port}"


async def test_several_servers_are_tried_in_turn_and_unavailable_is_asked_again_shortly(
    agents,
) -> None:
    # The first server is dead; the second has the token but not the room yet (a cluster moving
    # it off a dead node): asked again every 0.5 s, not after a growing backoff, until it
    # welcomes.
    dead = _dead_url()
    async with FakeServer(refuse=("unavailable", "the room is moving")) as server:
        agent = await agents(FakeServer(), "--server", server.url, url=dead)
        await server.wait_for(lambda: len(server.hellos) >= 4, STARTUP_S)
        server.refuse = None
        await server.wait_for(lambda: server.ws is not None, 5.0)
        gaps = [b - a for a, b in itertools.pairwise(server.hello_times)]
        agent.proc.terminate()
        assert await agent.wait(STARTUP_S) == 0
    assert f"no connection to {dead}/ws/terminal" in agent.stderr
    assert "[unavailable] the room is moving" in agent.stderr
    # Every 0.5 s while unavailable (the dead server tried in between), never faster, and not
    # backing off to 2 s either.
    assert all(0.5 <= g < 1.5 for g in gaps), gaps


async def test_a_redirect_to_the_server_that_just_failed_is_followed_after_a_pause(
    agents,
) -> None:
    # A node that has not noticed yet that the room's node died keeps naming it: the agent
    # goes round the two every 0.5 s, not as fast as the sockets allow.
    dead = _dead_url()
    async with FakeServer(refuse=("redirect", "hosted by node a", f"{dead}/ws/terminal")) as s:
        agent = await agents(FakeServer(), "--server", s.url, url=dead)
        await s.wait_for(lambda: len(s.hellos) >= 1, STARTUP_S)
        t0 = s.now()
        await asyncio.sleep(3.0)
        asked = [t for t in s.hello_times if t0 <= t < t0 + 3.0]
        s.refuse = None  # the node learnt the room is its own now
        await s.wait_for(lambda: s.ws is not None, 5.0)
        agent.proc.terminate()
        assert await agent.wait(STARTUP_S) == 0
    assert 3 <= len(asked) <= 7, asked  # ~6 in 3 s at one round each 0.5 s
    assert "redirected: hosted by node a" in agent.stderr


async def test_auth_error_is_fatal_with_the_servers_message(agents) -> None:
    async with FakeServer(refuse=("auth", "token expired for room R1")) as server:
        agent = await agents(server, token="old-token")
        code = await agent.wait(STARTUP_S)
        await asyncio.sleep(0.3)
    assert code == 2
    assert "[auth]" in agent.stderr and "token expired for room R1" in agent.stderr
    assert len(server.hellos) == 1  # no retry


async def test_loop_process_sleeps_when_not_spinning(agents) -> None:
    # Two agents side by side on the same machine at the same moment, one told to spin the last
    # 0.9 ms before each deadline: the spinner is the baseline that says what "burning the
    # core" costs here, whatever this machine's speed or load.
    servers = (FakeServer(), FakeServer())
    for server in servers:
        await server.start()
    try:
        # Both at normal priority: a spinning loop at SCHED_FIFO would starve this test (and
        # the machine) of a core; the property is about spinning, not about scheduling.
        common = ("--realtime", "off", "--exit-after-trials", "1")
        quiet = await agents(servers[0], "--spin-us", "0", *common)
        spinner = await agents(servers[1], "--spin-us", "900", *common)
        for server in servers:
            await server.wait_for(lambda s=server: s.ws is not None, STARTUP_S)
        starts = [server.start_msg(seconds=8.0, countdown_s=0.5) for server in servers]
        for server, start in zip(servers, starts, strict=True):
            await server.send(start)
        await servers[0].wait_for(lambda: servers[0].now() > starts[0].t0 + 0.3, 5.0)
        pids = [quiet.loop_pid(), spinner.loop_pid()]
        cpu0 = [_cpu_s(pid) for pid in pids]
        await asyncio.sleep(2.0)
        cpu1 = [_cpu_s(pid) for pid in pids]
        for server, start in zip(servers, starts, strict=True):
            assert server.now() < start.t0 + start.seconds  # measured while both trials ran
        assert await quiet.wait(STARTUP_S) == 0, quiet.stderr
        assert await spinner.wait(STARTUP_S) == 0, spinner.stderr
    finally:
        for server in servers:
            await server.stop()
    used_quiet, used_spin = (after - before for before, after in zip(cpu0, cpu1, strict=True))
    assert used_quiet < 0.5 * used_spin, (used_quiet, used_spin)


async def test_partner_packets_couple_and_a_dropped_partner_fades_smoothly(
    agents, tmp_path: Path
) -> None:
    async with FakeServer(users=2) as server:
        agent = await agents(server, "--exit-after-trials", "1")
        await server.wait_for(lambda: server.ws is not None, STARTUP_S)
        start = server.start_msg(seconds=3.0, condition="haptic", users=2, slot=0)
        await server.send(start)
        # A still partner at the start position, its packets 30 ms old; it drops at game t=1.5 s.
        await server.partners(1, start.t0 + 1.5, age_s=0.030, x_m=start.x0)
        assert await agent.wait(STARTUP_S) == 0, agent.stderr

    # The loop measures the age the packets were stamped with (30 ms) plus their way from the
    # fake server to its tick; that way is the reverse of the one the agent's own states take
    # to the server, measured here on the same machine in the same run.
    up_s = float(np.median([arrival - st.t for arrival, st in server.states()]))
    delays = [r.link_delay_ms for t, r in server.reports() if start.t0 + 0.3 < t < start.t0 + 1.5]
    assert delays and all(29.0 < d < 30.0 + 2e3 * up_s + 3.0 for d in delays), (delays, up_s)
    log = load_log(tmp_path)
    t, w, cmd = log["t_game_s"], log["copy_weight"][:, 0], log["command_n"]
    assert log["partner_slots"].tolist() == [1]
    assert np.max(w[(t > 0.5) & (t < 1.5)]) > 0.99  # coupled while it talks
    # The partner goes stale 100 ms after its last packet (sent at game time 1.5 s, read at or
    # after it): the weight leaves 1 no earlier than that and reaches 0 within the 250-ms fade.
    i_fall = int(np.flatnonzero((t > 0.5) & (w < 0.99))[0])
    t_fall = float(t[i_fall])
    assert t_fall > 1.5 + 0.1 - 0.005
    assert np.all(w[t > t_fall + 0.25 + 0.002] == 0.0)
    # The weight ramps down through a smoothstep over 250 ms: steepest slope 1.5 / 250 per ms.
    fade = (t > t_fall - 0.01) & (t < t_fall + 0.26)
    assert np.max(np.abs(np.diff(w[fade]))) <= 1.5 / 250 + 1e-9
    # The motor never steps faster than its limit, through the fade and the rest of the trial,
    # stalls and their catch-up ticks included (the wall-clock guard holds a catch-up burst back,
    # then the command catches up at one tick's worth per tick). That the fade adds no step of
    # its own is a property of the terminal step, held against a hard cut in virtual time
    # (tests/devices/test_terminal.py): here the person's own tugging sets the steps.
    per_tick_n = DeviceLimits().max_force_rate_n_per_s * 0.001
    assert np.max(np.abs(np.diff(cmd))) <= per_tick_n * (1 + 1e-6)
    assert np.all(log["flags"][t > t_fall + 0.01] & Flag.STALE_REMOTE)


def _cpu_s(pid: int) -> float:
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    ticks = os.sysconf("SC_CLK_TCK")
    return (int(fields[11]) + int(fields[12])) / ticks  # utime + stime


async def test_sigterm_mid_trial_turns_off_saves_the_log_and_exits_0(
    agents, tmp_path: Path
) -> None:
    async with FakeServer() as server:
        agent = await agents(server)
        await server.wait_for(lambda: server.ws is not None, STARTUP_S)
        start = server.start_msg(seconds=10.0)
        await server.send(start)
        await server.wait_for(lambda: server.now() > start.t0 + 0.5, 5.0)
        agent.proc.terminate()
        assert await agent.wait(STARTUP_S) == 0, agent.stderr
    log = load_log(tmp_path)
    assert str(log["end_reason"]) == "exit"
    # It stopped where it was told to, mid-trial (the trial would have run 10 s).
    assert 0.45 < log["t_game_s"][-1] < start.seconds - 2.0
    assert "loop lateness over the run" in agent.stderr


async def test_the_loop_process_turns_off_and_exits_when_the_network_process_dies(
    agents, tmp_path: Path
) -> None:
    async with FakeServer() as server:
        agent = await agents(server)
        await server.wait_for(lambda: server.ws is not None, STARTUP_S)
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
        await server.wait_for(lambda: server.ws is not None, STARTUP_S)
        start = server.start_msg(seconds=2.5)
        await server.send(start)
        await server.wait_for(lambda: server.now() > start.t0 + 0.8, 5.0)

        async def resend(s: FakeServer) -> None:
            await s.send(start)  # what a server does for a terminal rejoining a running trial

        server.on_welcome = resend
        ws = server.ws
        assert ws is not None
        await ws.close(1011, "going away for a moment")
        assert await agent.wait(STARTUP_S) == 0, agent.stderr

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
    # Its states went on numbering across the reconnect: one record per (trial, slot, seq).
    seqs = [st.seq for _t, st in server.states()]
    assert len(seqs) > 100 and all(b > a for a, b in itertools.pairwise(seqs)), seqs


async def test_a_server_that_speaks_only_version_1_gets_version_1(agents) -> None:
    # A server from before version 2 refused any other version (``version``): the agent asks
    # again at once offering 1, and then sends nothing version 1 does not have (this server's
    # decoder, strict at version 1, would refuse the energy field).
    async with FakeServer(speaks=1, strict=True) as server:
        agent = await agents(server, "--exit-after-trials", "1")
        await server.wait_for(lambda: server.ws is not None, STARTUP_S)
        await server.send(server.start_msg(seconds=1.0))
        assert await agent.wait(STARTUP_S) == 0, agent.stderr
    assert [h.protocol for h in server.hellos] == [2, 1]
    assert "offering 1" in agent.stderr
    assert len(server.states()) >= 50 and all(s.e == 0.0 for _, s in server.states())


async def test_a_passivity_start_with_the_deadband_is_run_as_asked(agents, tmp_path: Path) -> None:
    async with FakeServer(users=2, speaks=2) as server:
        agent = await agents(server, "--exit-after-trials", "1")
        await server.wait_for(lambda: server.ws is not None, STARTUP_S)
        start = server.start_msg(
            seconds=2.0, condition="haptic", users=2, slot=0, channel="passivity", deadband=True
        )
        await server.send(start)
        await server.partners(1, start.t0 + 2.0, age_s=0.030, x_m=start.x0)
        assert await agent.wait(STARTUP_S) == 0, agent.stderr
    assert server.version == 2
    log = load_log(tmp_path)
    assert str(log["channel"]) == "passivity" and bool(log["deadband"])
    states = [s for _, s in server.states()]
    # The hand's energy rides along, cumulative: it never decreases, and the hand pushing the
    # box against its 10-N resistance has put some in.
    energy = [s.e for s in states]
    assert all(b >= a for a, b in itertools.pairwise(energy)) and energy[-1] > 0.0
    # The deadband: fewer than a state per 10 ms of the ticks stepped, never silent for more
    # than its 50 ms (on the tick clock the states are stamped with), numbered without gaps.
    n_ticks = len(log["t_game_s"])
    assert len(states) < (n_ticks + 9) // 10
    # (A stall beyond the catch-up skips ticks, and says so; a clock correction the loop jumps
    # rather than slews shows in its log as a tick longer than 1 ms.)
    jump = max(0.0, float(np.max(np.diff(log["t_game_s"]))) - 0.001)
    if _skipped_ticks(agent.stderr) == 0:
        assert max(b.t - a.t for a, b in itertools.pairwise(states)) <= 0.0511 + jump
    assert [s.seq for s in states] == list(range(1, len(states) + 1))
