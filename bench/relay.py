"""``haptinet bench relay``: what the networked system costs in time.

1. **Encoding**: a 100-Hz state packet through orjson (compact JSON) and msgpack — the measurement
   behind the protocol's choice (docs/protocol.md).
2. **Relay latency**: the server runs in its own process on loopback; scripted terminals in this
   process send states at 100 Hz in rooms of three, and each relayed packet's latency is its
   arrival at the partner minus its sending, on one clock, minus the room's emulated delay. With
   0 ms emulated this is what the server (plus two loopback hops) adds; with 30 ms it also shows
   how exactly the emulation holds its delay.
3. **Agent loop lateness**: real ``haptinet agent`` processes with simulated robots run one trial;
   each 1 kHz tick's lateness against its absolute deadline comes from the agents' own 1 kHz logs.
   Three cases: one agent alone, three agents beside the server on two cores (the demo), and one
   agent that spins the last 0.5 ms (what a real robot on its own PC would run).
"""

from __future__ import annotations

import argparse
import asyncio
import tempfile
import time
import timeit
from collections.abc import Callable
from functools import partial
from pathlib import Path
from typing import Any

import numpy as np
import orjson
from websockets.asyncio.client import connect

from bench.common import machine_info, publish
from game import protocol as p
from game.latency import parse_profile
from harness.launch import ServerProcess, bench_session, start_agent


def encoding_figures(repeat: int = 5, number: int = 50_000) -> dict[str, Any]:
    import msgpack  # type: ignore[import-untyped]

    state = {
        "type": "state",
        "seq": 123456,
        "t": 1234.5678901,
        "x": 0.0123456789,
        "v": -0.123456789,
        "bx": 0.01234567,
        "bv": -0.1234567,
        "f": 3.456789,
        "flags": 0,
    }
    out: dict[str, Any] = {}
    codecs: dict[str, tuple[Callable[[Any], bytes], Callable[[bytes], Any]]] = {
        "orjson": (orjson.dumps, orjson.loads),
        "msgpack": (msgpack.packb, msgpack.unpackb),
    }
    for name, (enc, dec) in codecs.items():
        data = enc(state)
        t_enc = min(timeit.repeat(partial(enc, state), repeat=repeat, number=number))
        t_dec = min(timeit.repeat(partial(dec, data), repeat=repeat, number=number))
        out[name] = {
            "bytes": len(data),
            "encode_us": round(t_enc / number * 1e6, 3),
            "decode_us": round(t_dec / number * 1e6, 3),
        }
    # Our own validated decode, the path every client frame takes on the server.
    frame = p.encode(p.State(123456, 1234.5678901, 0.0123, -0.123, 0.0123, -0.12, 3.45, 0))
    t_val = min(timeit.repeat(lambda: p.decode(frame), repeat=repeat, number=number))
    out["haptinet_decode_validated_us"] = round(t_val / number * 1e6, 3)
    return out


async def relay_latency(
    srv: ServerProcess, terminals: int, seconds: float, latency: str
) -> dict[str, Any]:
    """Scripted terminals in rooms of 3 send at 100 Hz; latency of every relayed packet."""
    rooms = max(1, terminals // 3)
    emulated_s = parse_profile(latency).delay_ms * 1e-3
    s = await bench_session(srv.base)
    sent: dict[tuple[int, int, int], float] = {}
    lat: list[float] = []
    received = 0
    try:
        conns = []
        for r in range(rooms):
            resp = await s.post(
                "/api/rooms",
                json={
                    "users": 3,
                    "latency": latency,
                    "seconds": seconds + 30.0,
                    "countdown_s": 0.0,
                    "predictor": "cvmp",
                    "name": f"bench-{r}",
                },
            )
            room = await resp.json()
            for slot, tok in enumerate(room["tokens"]["terminals"]):
                ws = await connect(f"{srv.ws_base}/ws/terminal", compression=None)
                await ws.send(p.encode(p.Hello(1, tok, "bench", "scripted")).decode())
                await ws.recv()
                conns.append((r, slot, ws))
            await s.post(f"/api/rooms/{room['room']['id']}/start", json={})
        cpu0 = srv.cpu_s()
        t_end = time.monotonic() + seconds

        async def sender(r: int, slot: int, ws: Any) -> None:
            seq = 0
            nxt = time.monotonic()
            while nxt < t_end:
                seq += 1
                now = time.monotonic()
                sent[(r, slot, seq)] = now
                await ws.send(p.encode(p.State(seq, 1000.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0)).decode())
                nxt += 0.01
                await asyncio.sleep(max(0.0, nxt - time.monotonic()))

        async def receiver(r: int, ws: Any) -> None:
            nonlocal received
            while True:
                data = await ws.recv()
                now = time.monotonic()
                if data[:20].find('"partner"') < 0:
                    continue
                m = orjson.loads(data)
                t0 = sent.get((r, m["slot"], m["seq"]))
                if t0 is not None:
                    received += 1
                    lat.append(now - t0 - emulated_s)

        recv_tasks = [asyncio.create_task(receiver(r, ws)) for r, _, ws in conns]
        await asyncio.gather(*(sender(r, slot, ws) for r, slot, ws in conns))
        await asyncio.sleep(emulated_s + 0.2)
        cpu1 = srv.cpu_s()
        for t in recv_tasks:
            t.cancel()
        for _, _, ws in conns:
            await ws.close()
    finally:
        await s.close()
    expected = len(sent) * 2  # each packet goes to two partners
    a = np.array(lat) * 1e3
    return {
        "terminals": len(conns),
        "latency": latency,
        "seconds": seconds,
        "relayed": received,
        "expected": expected,
        "dropped": expected - received,
        "p50_ms": round(float(np.percentile(a, 50)), 3) if a.size else None,
        "p99_ms": round(float(np.percentile(a, 99)), 3) if a.size else None,
        "max_ms": round(float(a.max()), 3) if a.size else None,
        "server_cpu_pct": round((cpu1 - cpu0) / seconds * 100.0, 1),
    }


async def agent_lateness(
    srv: ServerProcess, agents: int, seconds: float, spin_us: int, work: Path
) -> dict[str, Any]:
    s = await bench_session(srv.base)
    try:
        cfg: dict[str, Any] = {
            "users": agents,
            "seconds": seconds,
            "countdown_s": 1.0,
            "trials": 1,
            "autostart": True,
            "name": f"lateness-{agents}",
        }
        if agents == 1:
            cfg["condition"] = "solo"
        else:
            cfg.update(predictor="ilmp", latency="intercity-ab")
        room = await (await s.post("/api/rooms", json=cfg)).json()
    finally:
        await s.close()
    dirs = [work / f"agents{agents}-spin{spin_us}-{i}" for i in range(agents)]
    procs = [
        start_agent(srv.ws_base, tok, f"sim:seed=3,member={i}", d, spin_us, 1)
        for i, (tok, d) in enumerate(zip(room["tokens"]["terminals"], dirs, strict=True))
    ]
    for pr in procs:
        await asyncio.to_thread(pr.wait, seconds + 60)
    late: list[np.ndarray] = []
    for d in dirs:
        for f in sorted(d.glob("*.npz")):
            with np.load(f) as z:
                late.append(np.asarray(z["lateness_s"], dtype=float))
    if not late:
        raise RuntimeError(f"no agent logs in {dirs[0].parent}")
    a = np.concatenate(late) * 1e3
    return {
        "agents": agents,
        "spin_us": spin_us,
        "ticks": int(a.size),
        "p50_ms": round(float(np.percentile(a, 50)), 3),
        "p99_ms": round(float(np.percentile(a, 99)), 3),
        "max_ms": round(float(a.max()), 3),
        "late_over_1ms_pct": round(float(np.mean(a > 1.0)) * 100.0, 3),
    }


async def _run_all(args: argparse.Namespace, work: Path) -> dict[str, Any]:
    srv = ServerProcess(work / "server")
    try:
        await srv.wait_ready()
        relay = []
        for n in [int(x) for x in args.terminals.split(",")]:
            relay.append(await relay_latency(srv, n, args.seconds, "0ms"))
        relay.append(await relay_latency(srv, 3, args.seconds, "30ms"))
        loops = [
            await agent_lateness(srv, 1, args.seconds, 0, work),
            await agent_lateness(srv, 3, args.seconds, 0, work),
            await agent_lateness(srv, 1, args.seconds, 500, work),
        ]
    finally:
        srv.stop()
    return {"relay": relay, "agent_loop": loops}


def run(args: argparse.Namespace) -> int:
    t0 = time.time()
    enc = encoding_figures()
    with tempfile.TemporaryDirectory(prefix="haptinet-bench-relay-") as tmp:
        parts = asyncio.run(_run_all(args, Path(tmp)))
    result: dict[str, Any] = {
        "benchmark": "relay",
        "machine": machine_info(),
        "encoding": enc,
        **parts,
        "wall_s": round(time.time() - t0, 1),
        "command": "haptinet bench relay "
        + " ".join(
            f"--{k} {v}" for k, v in (("terminals", args.terminals), ("seconds", args.seconds))
        ),
    }

    def table() -> None:
        o, m = enc["orjson"], enc["msgpack"]
        print("encoding of a state packet (bytes, encode µs, decode µs)")
        print(f"  orjson  {o['bytes']:4d} B  {o['encode_us']:.2f}  {o['decode_us']:.2f}")
        print(f"  msgpack {m['bytes']:4d} B  {m['encode_us']:.2f}  {m['decode_us']:.2f}")
        print(f"  validated decode (game.protocol.decode) {enc['haptinet_decode_validated_us']} µs")
        print("\nrelay latency added (arrival − send − emulated delay), loopback")
        print(
            f"  {'terminals':>9} {'emulated':>8} {'p50 ms':>7} {'p99 ms':>7} {'max ms':>7} "
            f"{'dropped':>7} {'server CPU':>10}"
        )
        for r in parts["relay"]:
            print(
                f"  {r['terminals']:9d} {r['latency']:>8} {r['p50_ms']:7.3f} {r['p99_ms']:7.3f} "
                f"{r['max_ms']:7.3f} {r['dropped']:7d} {r['server_cpu_pct']:9.1f}%"
            )
        print("\nagent 1 kHz loop lateness vs absolute deadlines")
        print(
            f"  {'agents':>6} {'spin µs':>7} {'p50 ms':>7} {'p99 ms':>7} {'max ms':>7} {'>1 ms':>7}"
        )
        for r in parts["agent_loop"]:
            print(
                f"  {r['agents']:6d} {r['spin_us']:7d} {r['p50_ms']:7.3f} {r['p99_ms']:7.3f} "
                f"{r['max_ms']:7.3f} {r['late_over_1ms_pct']:6.2f}%"
            )

    publish("relay", result, args.out, args.json, None, table)
    return 0
