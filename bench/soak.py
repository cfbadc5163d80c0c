"""``haptinet soak --minutes N``: a server run for long with real agents and churn.

A server process on loopback (``--metrics-token-file``), ``--rooms`` rooms of ``--users`` real
``haptinet agent`` processes (``--device sim``) playing trial after trial, and every
``--churn-s`` seconds one event, in turn:

* **drop**: an agent is killed (SIGKILL: no goodbye) and started again 2 s later — its slot is
  held, its partners fade it, it joins again;
* **stop**: a room's STOP, then its plan started again;
* **close**: a room is closed and a new one created in its place with fresh agents.

Every ``--sample-s`` seconds: the server's resident memory and open file descriptors, the
referee tick's lateness (p99 of its 10-s window), the relay's lateness (its 99th percentile
over the interval, from ``/metrics``' histogram: the bucket it falls in), the agents' reported
loop lateness (the worst terminal's p99), terminals connected, trials ended. The summary is the
drift: least-squares growth of memory (MiB/min) and descriptors (per min), and each lateness'
mean over the last third of the run against the first third. Written to
``bench/results/soak.json``; bounded in time, loopback only, every process it started is gone
when it returns.
"""

from __future__ import annotations

import argparse
import asyncio
import json
import os
import random
import secrets
import signal
import statistics
import subprocess
import tempfile
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import aiohttp

RESULTS = Path(__file__).resolve().parent / "results"
EVENTS = ("drop", "stop", "close")


@dataclass
class _Room:
    id: str
    tokens: list[str]
    agents: list[subprocess.Popen[bytes]] = field(default_factory=list)


def _fds(pid: int) -> int:
    try:
        return len(os.listdir(f"/proc/{pid}/fd"))
    except OSError:
        return -1


def slope_per_min(ts: list[float], ys: list[float]) -> float:
    """Least-squares slope of ``ys`` over ``ts`` (s), per minute; 0 with fewer than 2 points."""
    if len(ts) < 2 or max(ts) == min(ts):
        return 0.0
    return 60.0 * statistics.linear_regression(ts, ys).slope


def relay_p99_s(
    before: list[tuple[float, float]], after: list[tuple[float, float]]
) -> float | None:
    """The upper bound of the bucket holding the 99th percentile of the observations between two
    scrapes of a cumulative histogram ((le, count) pairs, +Inf last); None if there were none."""
    deltas = [(le, a - b) for (le, a), (_, b) in zip(after, before, strict=True)]
    total = deltas[-1][1]
    if total <= 0:
        return None
    for le, n in deltas:
        if n >= 0.99 * total:
            return le
    return deltas[-1][0]


def _histogram(text: str, name: str) -> list[tuple[float, float]]:
    out = []
    for line in text.splitlines():
        if line.startswith(f"{name}_bucket{{"):
            le = line.split('le="', 1)[1].split('"', 1)[0]
            out.append((float("inf") if le == "+Inf" else float(le), float(line.rsplit(" ", 1)[1])))
    return out


def _metric(text: str, name: str) -> float | None:
    for line in text.splitlines():
        if line.startswith(name + " ") or line.startswith(name + "{}"):
            return float(line.rsplit(" ", 1)[1])
    return None


def _drift(samples: list[dict[str, Any]], key: str) -> dict[str, float | None]:
    vals = [(s["t_s"], s[key]) for s in samples if s[key] is not None]
    if len(vals) < 3:
        return {"first_third": None, "last_third": None}
    k = max(1, len(vals) // 3)
    return {
        "first_third": round(statistics.fmean(v for _, v in vals[:k]), 6),
        "last_third": round(statistics.fmean(v for _, v in vals[-k:]), 6),
    }


async def soak(args: argparse.Namespace, work: Path) -> dict[str, Any]:
    from harness.launch import ServerProcess, bench_session, start_agent

    token = secrets.token_urlsafe(24)
    token_file = work / "metrics-token"
    token_file.write_text(token)
    srv = ServerProcess(work / "server", extra_args=["--metrics-token-file", str(token_file)])
    rng = random.Random(args.seed)
    rooms: list[_Room] = []
    events: dict[str, int] = dict.fromkeys(EVENTS, 0)
    samples: list[dict[str, Any]] = []
    pending: list[tuple[float, _Room, int]] = []  # (when, room, slot): agents to start again
    n_agent = 0

    def agent(room: _Room, slot: int) -> subprocess.Popen[bytes]:
        nonlocal n_agent
        n_agent += 1
        device = f"sim:seed={args.seed + n_agent},member={slot}"
        return start_agent(srv.ws_base, room.tokens[slot], device, None, 0, None)

    async def new_room(s: aiohttp.ClientSession, k: int) -> _Room:
        config = {
            "users": args.users, "latency": "30ms", "seconds": args.trial_seconds, "rest_s": 1.0,
            "countdown_s": 1.0, "predictor": "ilmp", "autostart": True, "name": f"soak-{k}",
            "trials": 1000,
        }  # fmt: skip
        r = await s.post("/api/rooms", json=config)
        body = await r.json()
        if r.status != 201:
            raise RuntimeError(f"create room: {body.get('error', body)}")
        room = _Room(body["room"]["id"], body["tokens"]["terminals"])
        room.agents = [agent(room, i) for i in range(args.users)]
        return room

    try:
        await srv.wait_ready()
        s = await bench_session(srv.base)
        scrape = aiohttp.ClientSession(srv.base, headers={"Authorization": f"Bearer {token}"})
        try:
            for k in range(args.rooms):
                rooms.append(await new_room(s, k))
            # The descriptors with every agent connected, before any churn: the end's are
            # measured the same way, so a leak per event shows as their difference.
            await _wait_connected(s, args.rooms * args.users, 30.0)
            fds_start = _fds(srv.proc.pid)
            t0 = time.monotonic()
            end = t0 + args.minutes * 60.0
            next_sample = t0
            next_churn = t0 + args.churn_s
            turn = 0
            last_hist: list[tuple[float, float]] | None = None
            while True:
                now = time.monotonic()
                if now >= end:
                    break
                for item in [x for x in pending if x[0] <= now]:
                    pending.remove(item)
                    _, room, slot = item
                    if room in rooms:
                        room.agents[slot] = agent(room, slot)
                if now >= next_churn:
                    kind = EVENTS[turn % len(EVENTS)]
                    turn += 1
                    room = rng.choice(rooms)
                    if kind == "drop":
                        slot = rng.randrange(args.users)
                        room.agents[slot].send_signal(signal.SIGKILL)
                        room.agents[slot].wait(10)
                        pending.append((now + 2.0, room, slot))
                    elif kind == "stop":
                        await s.post(f"/api/rooms/{room.id}/stop", json={})
                        await asyncio.sleep(2.0)
                        await s.post(
                            f"/api/rooms/{room.id}/start", json={"skip_questionnaires": True}
                        )
                    else:
                        await s.post(f"/api/rooms/{room.id}/close", json={})
                        _stop_agents(room.agents)
                        rooms[rooms.index(room)] = await new_room(s, turn)
                    events[kind] += 1
                    next_churn += args.churn_s
                if now >= next_sample:
                    status = await (await s.get("/api/status")).json()
                    text = await (await scrape.get("/metrics")).text()
                    hist = _histogram(text, "haptinet_relay_lateness_seconds")
                    loop = [
                        t["report"]["loop_p99_ms"]
                        for r in status["rooms"]
                        for t in r["terminals"]
                        if t["connected"] and t.get("report")
                    ]
                    samples.append(
                        {
                            "t_s": round(now - t0, 3),
                            "rss_mib": round(srv.rss_bytes() / 2**20, 2),
                            "fds": _fds(srv.proc.pid),
                            "tick_p99_ms": status["tick"].get("p99_ms"),
                            "relay_p99_ms": (
                                None if last_hist is None else _ms(relay_p99_s(last_hist, hist))
                            ),
                            "agent_loop_p99_ms": max(loop) if loop else None,
                            "terminals_connected": sum(
                                t["connected"] for r in status["rooms"] for t in r["terminals"]
                            ),
                            "trials_done": sum(r["trials_done"] for r in status["rooms"]),
                            "room_crashes": status["room_crashes"],
                        }
                    )
                    last_hist = hist
                    next_sample += args.sample_s
                await asyncio.sleep(0.1)
            # Every pending restart done, then a last look once all are back.
            for _, room, slot in pending:
                if room in rooms:
                    room.agents[slot] = agent(room, slot)
            pending.clear()
            connected_end = await _wait_connected(s, args.rooms * args.users, 30.0)
            await asyncio.sleep(1.0)  # the last reconnects' old sockets closed
            fds_end = _fds(srv.proc.pid)
        finally:
            await scrape.close()
            await s.close()
    finally:
        for room in rooms:
            _stop_agents(room.agents)
        srv.stop()
    ts = [x["t_s"] for x in samples]
    return {
        "args": {k: getattr(args, k) for k in
                 ("minutes", "rooms", "users", "churn_s", "sample_s", "trial_seconds", "seed")},
        "events": events,
        "samples": samples,
        "summary": {
            "rss_growth_mib_per_min": round(slope_per_min(ts, [x["rss_mib"] for x in samples]), 3),
            "fds_growth_per_min": round(slope_per_min(ts, [float(x["fds"]) for x in samples]), 3),
            "fds_first_last": [samples[0]["fds"], samples[-1]["fds"]] if samples else None,
            "fds_all_connected_start_end": [fds_start, fds_end],
            "rss_first_last_mib": (
                [samples[0]["rss_mib"], samples[-1]["rss_mib"]] if samples else None
            ),
            "tick_p99_ms": _drift(samples, "tick_p99_ms"),
            "relay_p99_ms": _drift(samples, "relay_p99_ms"),
            "agent_loop_p99_ms": _drift(samples, "agent_loop_p99_ms"),
            "trials_done_end": samples[-1]["trials_done"] if samples else 0,
            "room_crashes": samples[-1]["room_crashes"] if samples else 0,
            "terminals_connected_end": connected_end,
            "terminals_expected": args.rooms * args.users,
        },
    }  # fmt: skip


def _ms(s: float | None) -> float | None:
    return None if s is None else (1e9 if s == float("inf") else round(s * 1e3, 3))


def _stop_agents(agents: list[subprocess.Popen[bytes]]) -> None:
    for a in agents:
        if a.poll() is None:
            a.send_signal(signal.SIGINT)
    for a in agents:
        try:
            a.wait(10)
        except subprocess.TimeoutExpired:
            a.kill()
            a.wait(5)


async def _wait_connected(s: aiohttp.ClientSession, n: int, timeout_s: float) -> int:
    deadline = time.monotonic() + timeout_s
    got = 0
    while time.monotonic() < deadline:
        status = await (await s.get("/api/status")).json()
        got = sum(t["connected"] for r in status["rooms"] for t in r["terminals"])
        if got >= n:
            return got
        await asyncio.sleep(0.25)
    return got


def add_parser(sub: Any) -> None:
    q = sub.add_parser(
        "soak",
        help="a long run with real agents and churn: memory, descriptors, lateness over time",
        description=__doc__.split("\n\n", 1)[1] if __doc__ else None,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    q.add_argument("--minutes", type=float, default=30.0, help="how long (default 30)")
    q.add_argument("--rooms", type=int, default=2, help="rooms at a time (default 2)")
    q.add_argument("--users", type=int, default=2, help="agents per room (default 2)")
    q.add_argument("--churn-s", type=float, default=20.0, help="seconds between events (20)")
    q.add_argument("--sample-s", type=float, default=5.0, help="seconds between samples (5)")
    q.add_argument("--trial-seconds", type=float, default=20.0, help="each trial (default 20)")
    q.add_argument("--seed", type=int, default=1)
    q.add_argument("--json", action="store_true", help="print the result JSON")
    q.add_argument("--out", type=Path, default=None, help="results dir (default bench/results)")
    q.add_argument("--no-write", action="store_true", help="write no soak.json")
    q.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    if args.minutes <= 0 or args.rooms < 1 or not 1 <= args.users <= 6:
        raise SystemExit("haptinet soak: --minutes > 0, --rooms ≥ 1, --users 1–6")
    with tempfile.TemporaryDirectory(prefix="haptinet-soak-") as tmp:
        result = asyncio.run(soak(args, Path(tmp)))
    summary = sm = result["summary"]
    print(
        f"soak {args.minutes:g} min, {args.rooms} rooms of {args.users}: "
        f"events {result['events']}; memory {sm['rss_first_last_mib']} MiB "
        f"({sm['rss_growth_mib_per_min']:+.2f}/min), "
        f"fds {summary['fds_first_last']} ({summary['fds_growth_per_min']:+.2f}/min); "
        f"tick p99 {summary['tick_p99_ms']}, relay p99 {summary['relay_p99_ms']}, "
        f"agent loop p99 {summary['agent_loop_p99_ms']} ms (first → last third); "
        f"{summary['trials_done_end']} trials, {summary['room_crashes']} crashes, "
        f"{summary['terminals_connected_end']}/{summary['terminals_expected']} connected at the end"
    )
    if args.json:
        print(json.dumps(result))
    if not args.no_write:
        out = args.out or RESULTS
        out.mkdir(parents=True, exist_ok=True)
        (out / "soak.json").write_text(json.dumps(result, indent=1) + "\n")
    return 0
