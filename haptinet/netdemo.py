"""``make demo`` / ``haptinet demo``: the networked system on the embedded defaults.

The game server on 127.0.0.1 (SQLite records under ``data/demo``), a therapist login, one haptic
co-op room with the ILMP over the paper's three intercity links (A–B 34.5, A–C 40.1, B–C 43.8 ms),
and three simulated device agents, each a separate process with its own 1 kHz loop process.
Trials run in a loop; each finished trial prints a line. Ctrl-C stops the agents (their motors
fade to zero), then the server, cleanly.

The demo must not pass off a machine that cannot keep the loops' deadlines as a success: it first
measures what one terminal's tick costs here and runs fewer agents (a 2-user room, same ILMP and
links) if three would not fit (:mod:`haptinet.capacity`); while trials run it reads the lobby and
says at once when a terminal's loop falls behind; and if the first judged trial was mostly behind
it steps down to fewer agents itself, saying so. ``--agents N`` pins the number.
"""

from __future__ import annotations

import asyncio
import contextlib
import secrets
import signal
import subprocess
import sys
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Final

from aiohttp import web

from game.latency import parse_profile
from haptinet import capacity
from harness.launch import start_agent
from server import auth
from server.app import make_app, open_store
from server.config import RoomConfig
from server.hub import Hub
from server.keys import HUB
from server.records import RecordsError

DEMO_USER = "therapist"
#: The paper's three intercity links between the three terminals (A, B, C); fewer agents keep
#: the links among the first ones.
LINKS: Final = ((0, 1, "intercity-ab"), (0, 2, "intercity-ac"), (1, 2, "intercity-bc"))
WANTED_AGENTS: Final = 3
#: How often the demo reads the lobby: twice per 1-s report, so no report goes unseen.
POLL_S: Final = 0.5


def _ready_login(data_dir: Path) -> str:
    """A fresh password for the demo therapist each run (printed; only its hash is stored)."""
    password = secrets.token_urlsafe(9)
    store = open_store(data_dir)
    try:
        hashed = auth.hash_password(password)
        try:
            store.add_therapist(DEMO_USER, hashed, time.time())
        except RecordsError:
            store.set_password(DEMO_USER, hashed)
        store.abort_unfinished(time.time())
    finally:
        store.close()
    return password


def run_network_demo(
    seconds: float = 20.0,
    seed: int = 1,
    port: int = 8080,
    data_dir: Path = Path("data/demo"),
    trials: int = 0,
    agents: int | None = None,
) -> int:
    """The demo; ``agents``: run exactly this many (2 or 3) instead of what this PC can carry."""
    if agents is not None and not capacity.MIN_AGENTS <= agents <= WANTED_AGENTS:
        print(
            f"haptinet demo: --agents must be {capacity.MIN_AGENTS} or {WANTED_AGENTS} "
            f"(a haptic co-op needs two people; the paper's links join three), got {agents}",
            file=sys.stderr,
        )
        return 2
    password = _ready_login(data_dir)
    try:
        return asyncio.run(_demo(seconds, seed, port, data_dir, trials, password, agents))
    except KeyboardInterrupt:
        return 0


def room_config(agents: int, seconds: float, trials: int, seed: int) -> RoomConfig:
    """The demo's room for ``agents`` terminals: haptic co-op, ILMP, the paper's links."""
    pairs = tuple((i, j, link) for i, j, link in LINKS if i < agents and j < agents)
    return RoomConfig(
        name=f"demo: haptic co-op, ILMP, intercity links, {agents} terminals",
        users=agents,
        predictor="ilmp",
        latency="intercity-ab",
        pair_latency=pairs,
        seconds=seconds,
        trials=trials,
        autostart=True,
        seed=seed,
    )


def emulated_delays_ms(config: RoomConfig) -> list[float | None]:
    """Each slot's emulated one-way delay, the mean over its partners (what its report measures)."""
    out: list[float | None] = []
    for k in range(config.users):
        pair = {(i, j): text for i, j, text in config.pair_latency}
        ms = []
        for other in range(config.users):
            if other == k:
                continue
            text = pair.get((min(k, other), max(k, other)), config.latency)
            ms.append(parse_profile(text).delay_ms)
        out.append(sum(ms) / len(ms) if ms else None)
    return out


@dataclass
class _Run:
    """One room of the demo: how many agents it had and what the watch saw."""

    agents: int
    watch: capacity.LoopWatch
    emulated_ms: list[float | None]


async def _demo(
    seconds: float,
    seed: int,
    port: int,
    data_dir: Path,
    trials: int,
    password: str,
    agents: int | None,
) -> int:
    app = make_app(data_dir)
    runner = web.AppRunner(app, handle_signals=False, shutdown_timeout=2.0)
    await runner.setup()
    site = web.TCPSite(runner, "127.0.0.1", port)
    try:
        await site.start()
    except OSError as exc:
        await runner.cleanup()
        print(
            f"haptinet demo: cannot listen on 127.0.0.1:{port}: {exc.strerror} "
            "(another server running? try --port)",
            file=sys.stderr,
        )
        return 1
    hub = app[HUB]
    stop = asyncio.Event()
    loop = asyncio.get_running_loop()
    for sig in (signal.SIGINT, signal.SIGTERM):
        loop.add_signal_handler(sig, stop.set)
    base = f"http://127.0.0.1:{port}"
    print("HaptiNet demo — server, simulated terminals, haptic co-op with the ILMP")
    print("  measuring what this PC can carry (one terminal's tick, in virtual time) …", flush=True)
    # Nothing is connected yet: the ~1-s measurement blocks no client.
    cap = capacity.measure()
    plan = capacity.plan_load(cap, agents or WANTED_AGENTS, forced=agents is not None)
    for line in plan.lines:
        print(f"  {line}")
    print(f"  dashboard login   {base}/  user {DEMO_USER!r}  password {password!r}")
    print(f"  records           {data_dir}/haptinet.sqlite")
    print("  Ctrl-C stops everything.\n", flush=True)
    n = plan.agents
    runs: list[_Run] = []
    done = 0
    try:
        while not stop.is_set():
            config = room_config(n, seconds, max(0, trials - done) if trials else 0, seed)
            emulated = emulated_delays_ms(config)
            run = _Run(n, capacity.LoopWatch(emulated), emulated)
            runs.append(run)
            outcome, printed = await _run_room(hub, config, run, base, port, seed, stop, agents)
            done += printed
            if outcome != "step_down":
                break
            n -= 1
    finally:
        await runner.cleanup()
        for run in runs:
            for line in capacity.summary_lines(run.watch.run, run.emulated_ms):
                print(line)
        print("\nHaptiNet demo stopped: agents faded out and exited, records flushed.")
    return 0


async def _run_room(
    hub: Hub,
    config: RoomConfig,
    run: _Run,
    base: str,
    port: int,
    seed: int,
    stop: asyncio.Event,
    forced: int | None,
) -> tuple[str, int]:
    """One room until Ctrl-C, the trial count, an agent's exit or a step down; (why, trials)."""
    room, tokens = hub.create_room(config, None)
    n = config.users
    print(
        f"  room with {n} terminals, links "
        + ", ".join(f"{i}–{j} {t}" for i, j, t in config.pair_latency)
    )
    print(f"  room status JSON  {base}/api/rooms/{room.id}?token={tokens.viewer}", flush=True)
    agents = [
        start_agent(f"ws://127.0.0.1:{port}", tok, f"sim:seed={seed},member={i}", stderr=None)
        for i, tok in enumerate(tokens.terminals)
    ]
    printed = 0
    waiting = False
    outcome = "stop"
    try:
        while not stop.is_set():
            with contextlib.suppress(TimeoutError):
                await asyncio.wait_for(stop.wait(), POLL_S)
            if any(a.poll() is not None for a in agents):
                print("haptinet demo: an agent exited; stopping", file=sys.stderr)
                outcome = "agent_exited"
                break
            now = hub.clock.now()
            for line in run.watch.feed(room.status(now), now):
                print(f"\r{line}", flush=True)
            res = room.last_result
            if res is not None and res["trial"] > printed:
                printed = res["trial"]
                tallies = run.watch.trial_tallies(printed)
                print(_result_line(res, tallies), flush=True)
                if config.trials and printed >= config.trials:
                    outcome = "done"
                    break
                if forced is None and capacity.step_down(tallies, n):
                    print(_step_down_line(tallies, n), flush=True)
                    outcome = "step_down"
                    break
            elif printed == 0 and room.trial is None and not room.all_present:
                states = " ".join("up" if s.present else "--" for s in room.slots)
                print(f"\r  waiting for terminals: {states}", end="", flush=True)
                waiting = True
            elif waiting:
                print(f"\r  all {n} terminals connected; trial 1 is running", flush=True)
                waiting = False
    finally:
        for a in agents:
            if a.poll() is None:
                a.send_signal(signal.SIGTERM)
        for a in agents:
            try:
                await asyncio.to_thread(a.wait, 10)
            except subprocess.TimeoutExpired:
                a.kill()
        # Closed either way: a room left open would be reopened by the next server on these
        # records (a restart keeps its rooms), with no agents to fill it.
        reason = "the demo lowered its load" if outcome == "step_down" else "the demo ended"
        hub.close_room(room, reason)
    return outcome, printed


def _step_down_line(tallies: list[capacity.Tally], n: int) -> str:
    bad = sum(t.behind for t in tallies)
    windows = sum(t.windows for t in tallies)
    return (
        f"  !! with {n} agents the loops were behind in {bad} of {windows} report windows: "
        f"lowering the load to {n - 1} agents in a {n - 1}-user room (same ILMP, the paper's "
        f"first link); `haptinet demo --agents {n}` keeps {n}."
    )


def _result_line(res: dict[str, object], tallies: list[capacity.Tally]) -> str:
    room_m = res["room"]
    users = res["users"]
    assert isinstance(room_m, dict) and isinstance(users, list)
    forces = " ".join(f"{u.get('applied_force_n', 0.0):5.2f}" for u in users)
    delays = " ".join(
        f"{u['link_delay_ms']:4.1f}" if u.get("link_delay_ms") is not None else "  — "
        for u in users
    )
    lat = max((u.get("loop_p99_ms") or 0.0) for u in users)
    # The late-tick share sits beside the lateness: a p99 alone hides how often forces were late.
    late = " ".join(f"{t.late_share * 100:3.0f}" if t.windows else "  —" for t in tallies)
    behind = sum(t.behind for t in tallies)
    verdict = f"  << behind in {behind} window(s): not a valid measurement" if behind else ""
    return (
        f"\r  trial {res['trial']:3d} {res['status']:>8}: score {room_m['score']:5.1f} "
        f"({room_m['caught']}/{room_m['dropped']})  MAE {room_m.get('tracking_mae_cm', 0):4.2f} cm"
        f"  |F_h| {forces} N  |ΣF_h| {room_m.get('resultant_force_n', 0):5.2f} N"
        f"  link {delays} ms  loop p99 {lat:4.2f} ms, late {late} %{verdict}"
    )
