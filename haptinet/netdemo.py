"""``make demo`` / ``haptinet demo``: the networked system on the embedded defaults.

The game server on 127.0.0.1 (SQLite records under ``data/demo``), a therapist login, one haptic
co-op room with the ILMP over the paper's three intercity links (A–B 34.5, A–C 40.1, B–C 43.8 ms),
and three simulated device agents, each a separate process with its own 1 kHz loop process.
Trials run in a loop; each finished trial prints a line. Ctrl-C stops the agents (their motors
fade to zero), then the server, cleanly.
"""

from __future__ import annotations

import asyncio
import contextlib
import secrets
import signal
import subprocess
import sys
import time
from pathlib import Path

from aiohttp import web

from haptinet.launch import start_agent
from server import auth
from server.app import make_app, open_store
from server.config import RoomConfig
from server.keys import HUB
from server.records import RecordsError

DEMO_USER = "therapist"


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
) -> int:
    password = _ready_login(data_dir)
    try:
        return asyncio.run(_demo(seconds, seed, port, data_dir, trials, password))
    except KeyboardInterrupt:
        return 0


async def _demo(
    seconds: float, seed: int, port: int, data_dir: Path, trials: int, password: str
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
    config = RoomConfig(
        name="demo: haptic co-op, ILMP, intercity links",
        users=3,
        predictor="ilmp",
        latency="intercity-ab",
        pair_latency=((0, 1, "intercity-ab"), (0, 2, "intercity-ac"), (1, 2, "intercity-bc")),
        seconds=seconds,
        trials=trials,
        autostart=True,
        seed=seed,
    )
    room, tokens = hub.create_room(config, None)
    base = f"http://127.0.0.1:{port}"
    print("HaptiNet demo — server, 3 simulated terminals, haptic co-op with the ILMP")
    print(f"  dashboard login   {base}/  user {DEMO_USER!r}  password {password!r}")
    print(f"  room status JSON  {base}/api/rooms/{room.id}?token={tokens.viewer}")
    print(f"  server status     {base}/api/status?token={tokens.viewer}")
    print(f"  records           {data_dir}/haptinet.sqlite")
    print("  Ctrl-C stops everything.\n")
    agents = [
        start_agent(f"ws://127.0.0.1:{port}", tok, f"sim:seed={seed},member={i}", stderr=None)
        for i, tok in enumerate(tokens.terminals)
    ]
    stop = asyncio.Event()
    loop = asyncio.get_running_loop()
    for sig in (signal.SIGINT, signal.SIGTERM):
        loop.add_signal_handler(sig, stop.set)
    printed = 0
    waiting = False
    try:
        while not stop.is_set():
            with contextlib.suppress(TimeoutError):
                await asyncio.wait_for(stop.wait(), 0.5)
            if any(a.poll() is not None for a in agents):
                print("haptinet demo: an agent exited; stopping", file=sys.stderr)
                break
            res = room.last_result
            if res is not None and res["trial"] > printed:
                printed = res["trial"]
                print(_result_line(res), flush=True)
                if trials and printed >= trials:
                    break
            elif printed == 0 and room.trial is None and not room.all_present:
                states = " ".join("up" if s.present else "--" for s in room.slots)
                print(f"\r  waiting for terminals: {states}", end="", flush=True)
                waiting = True
            elif waiting:
                print("\r  all three terminals connected; trial 1 is running", flush=True)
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
        await runner.cleanup()
        print("\nHaptiNet demo stopped: agents faded out and exited, records flushed.")
    return 0


def _result_line(res: dict[str, object]) -> str:
    room_m = res["room"]
    users = res["users"]
    assert isinstance(room_m, dict) and isinstance(users, list)
    forces = " ".join(f"{u.get('applied_force_n', 0.0):5.2f}" for u in users)
    delays = " ".join(
        f"{u['link_delay_ms']:4.1f}" if u.get("link_delay_ms") is not None else "  — "
        for u in users
    )
    lat = max((u.get("loop_p99_ms") or 0.0) for u in users)
    return (
        f"\r  trial {res['trial']:3d} {res['status']:>8}: score {room_m['score']:5.1f} "
        f"({room_m['caught']}/{room_m['dropped']})  MAE {room_m.get('tracking_mae_cm', 0):4.2f} cm"
        f"  |F_h| {forces} N  |ΣF_h| {room_m.get('resultant_force_n', 0):5.2f} N"
        f"  link {delays} ms  loop p99 {lat:4.2f} ms"
    )
