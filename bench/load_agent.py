"""``haptinet loadtest``'s light agents: packet generators that speak the real terminal protocol.

Each worker process (:func:`worker_main`) is one asyncio loop holding many raw WebSocket clients
(a minimal RFC 6455 client on ``asyncio.Protocol``: a generic client library would cost more CPU
per packet than the server does, and the generator must not be the bottleneck). A client says
hello, then sends a ``state`` every 10 ms that follows the room's target
(``game.trial_plan.trial_trajectory`` from the trial's ``start``) with noise, and a ``ping`` and
a ``report`` about once a second; it times every partner packet it is relayed against the
monotonic send time its room's sender recorded (a room's terminals live in one worker).
"""

from __future__ import annotations

import asyncio
import base64
import contextlib
import math
import os
import random
import time
from array import array
from dataclasses import dataclass, field
from multiprocessing.connection import Connection
from typing import Any

import orjson

from game.trajectory import Trajectory
from game.trial_plan import trial_trajectory

T_NET_S = 0.010
#: Partner packets still in flight at the end of the send window get this long to arrive.
DRAIN_S = 0.5
#: With consecutive trials, states go out this far inside a trial's start and end only: a state
#: crossing the server's end of the trial is not relayed, and is not a drop.
IN_TRIAL_MARGIN_S = 0.05


def client_frame(payload: bytes) -> bytes:
    """One masked text frame. RFC 6455 requires a client to mask; an all-zero key is a valid key
    (the server cannot tell) and makes the masked payload equal the payload."""
    n = len(payload)
    if n < 126:
        return bytes((0x81, 0x80 | n, 0, 0, 0, 0)) + payload
    return bytes((0x81, 0x80 | 126, n >> 8, n & 0xFF, 0, 0, 0, 0)) + payload


@dataclass
class RoomLoad:
    index: int
    tokens: list[str]
    #: sent[slot][seq - 1] = monotonic send time of that state.
    sent: list[array[float]] = field(default_factory=list)
    traj: Trajectory | None = None
    t0_server: float = 0.0
    resistance: float = 10.0
    #: Server time the running trial ends (inf: until the run ends, as one long trial does).
    t_end_server: float = math.inf
    #: Consecutive trials (``loadtest --trial-seconds``): states only inside a trial, where the
    #: server relays them; between trials it ignores them and they would count as dropped.
    only_in_trials: bool = False


class LightTerminal(asyncio.Protocol):
    def __init__(self, w: Worker, room: RoomLoad, slot: int, port: int) -> None:
        self.w = w
        self.room = room
        self.slot = slot
        self.port = port
        self.transport: asyncio.Transport | None = None
        self.buf = bytearray()
        self.upgraded = False
        self.welcomed = asyncio.get_running_loop().create_future()
        self.offset = 0.0  # server clock − monotonic, from the welcome
        self.seq = 0
        self.closed = False
        self.rng = random.Random(room.index * 100 + slot)
        self.noise = 0.0

    def connection_made(self, transport: asyncio.BaseTransport) -> None:
        assert isinstance(transport, asyncio.Transport)
        self.transport = transport
        key = base64.b64encode(os.urandom(16)).decode()
        transport.write(
            (
                f"GET /ws/terminal HTTP/1.1\r\nHost: 127.0.0.1:{self.port}\r\n"
                "Upgrade: websocket\r\nConnection: Upgrade\r\n"
                f"Sec-WebSocket-Key: {key}\r\nSec-WebSocket-Version: 13\r\n\r\n"
            ).encode()
        )

    def connection_lost(self, exc: Exception | None) -> None:
        self.closed = True
        if not self.welcomed.done():
            self.welcomed.set_exception(ConnectionError("closed before welcome"))

    def send(self, payload: bytes) -> None:
        if self.transport is not None and not self.closed:
            self.transport.write(client_frame(payload))

    def data_received(self, data: bytes) -> None:
        now = time.monotonic()
        buf = self.buf
        buf += data
        if not self.upgraded:
            end = buf.find(b"\r\n\r\n")
            if end < 0:
                return
            if b" 101 " not in buf[: buf.find(b"\r\n")]:
                self.welcomed.set_exception(ConnectionError(bytes(buf[:80]).decode("latin1")))
                return
            del buf[: end + 4]
            self.upgraded = True
            tok = self.room.tokens[self.slot]
            self.send(orjson.dumps({"type": "hello", "protocol": 1, "token": tok}))
        pos = 0
        n = len(buf)
        while n - pos >= 2:
            b0, b1 = buf[pos], buf[pos + 1]
            ln = b1 & 0x7F
            head = 2
            if ln == 126:
                if n - pos < 4:
                    break
                ln = (buf[pos + 2] << 8) | buf[pos + 3]
                head = 4
            elif ln == 127:
                if n - pos < 10:
                    break
                ln = int.from_bytes(buf[pos + 2 : pos + 10], "big")
                head = 10
            if n - pos < head + ln:
                break
            payload = bytes(buf[pos + head : pos + head + ln])
            pos += head + ln
            op = b0 & 0x0F
            if op == 1:
                self._text(payload, now)
            elif op == 9 and self.transport is not None:  # ping → pong (masked, zero key)
                self.transport.write(bytes((0x8A, 0x80 | len(payload), 0, 0, 0, 0)) + payload)
            elif op == 8:
                self.closed = True
        if pos:
            del buf[:pos]

    def _text(self, payload: bytes, now: float) -> None:
        head = payload[:20]
        if b'"partner"' in head:
            m = orjson.loads(payload)
            sent = self.room.sent[m["slot"]]
            i = m["seq"] - 1
            if 0 <= i < len(sent):
                self.w.arrived(now - sent[i], sent[i])
            return
        m = orjson.loads(payload)
        kind = m.get("type")
        if kind == "welcome":
            self.offset = m["t"] - now
            if not self.welcomed.done():
                self.welcomed.set_result(None)
        elif kind == "start":
            self.room.traj = trial_trajectory(m["trajectory"], m["trajectory_seed"], m["seconds"])
            self.room.t0_server = m["t0"]
            self.room.t_end_server = m["t0"] + m["seconds"]
            self.room.resistance = m["resistance_n"]
            self.w.started += 1
        elif kind == "error":
            self.w.errors.append(f"room {self.room.index} slot {self.slot}: {m}")

    def send_state(self) -> None:
        """One state packet: the target's motion at this game time plus a slow random walk."""
        room = self.room
        now = time.monotonic()
        t = now + self.offset
        if room.only_in_trials and not (
            room.traj is not None
            and room.t0_server + IN_TRIAL_MARGIN_S <= t < room.t_end_server - IN_TRIAL_MARGIN_S
        ):
            return
        traj = room.traj
        gt = max(0.0, t - room.t0_server)
        x = traj.position(gt) if traj is not None else 0.0
        x2 = traj.position(gt + 0.001) if traj is not None else 0.0
        self.noise = 0.98 * self.noise + self.rng.gauss(0.0, 0.0005)
        v = (x2 - x) * 1000.0
        self.seq += 1
        frame = orjson.dumps(
            {
                "type": "state",
                "seq": self.seq,
                "t": t,
                "x": x + self.noise,
                "v": v,
                "bx": x,
                "bv": v,
                "f": room.resistance / len(room.tokens) + self.rng.gauss(0.0, 0.3),
                "flags": 0,
            }
        )
        room.sent[self.slot].append(time.monotonic())
        self.send(frame)

    def send_ping_report(self) -> None:
        t = time.monotonic()
        self.send(orjson.dumps({"type": "ping", "id": self.seq, "t0": t}))
        self.send(
            orjson.dumps(
                {
                    "type": "report",
                    "loop_p50_ms": 0.1,
                    "loop_p99_ms": 0.4,
                    "loop_max_ms": 1.0,
                    "late_ticks": 0,
                    "link_delay_ms": -1.0,
                    "rtt_ms": -1.0,
                    "flags": 0,
                    "enabled": True,
                }
            )
        )


class Worker:
    def __init__(
        self, port: int, rooms: list[tuple[int, list[str]]], only_in_trials: bool = False
    ) -> None:
        self.port = port
        self.rooms = [RoomLoad(i, toks, only_in_trials=only_in_trials) for i, toks in rooms]
        for r in self.rooms:
            r.sent = [array("d") for _ in r.tokens]
        self.terms: list[LightTerminal] = []
        self.lat = array("d")
        self.measure_from = math.inf
        self.received = 0
        self.started = 0
        self.errors: list[str] = []

    def arrived(self, latency_s: float, sent_at: float) -> None:
        self.received += 1
        if sent_at >= self.measure_from:
            self.lat.append(latency_s)

    async def connect(self) -> None:
        loop = asyncio.get_running_loop()
        for room in self.rooms:
            for slot in range(len(room.tokens)):
                _tr, proto = await loop.create_connection(
                    lambda room=room, slot=slot: LightTerminal(self, room, slot, self.port),  # type: ignore[misc]
                    "127.0.0.1",
                    self.port,
                )
                self.terms.append(proto)
        await asyncio.gather(*(t.welcomed for t in self.terms))

    async def run(self, t_start: float, t_measure: float, t_end: float) -> None:
        """Every terminal sends a state each 10 ms from t_start to t_end, phases spread evenly;
        a ping and a report once a second."""
        # Independent terminals: each its own 10-ms phase (1-ms buckets), drawn at random.
        rng = random.Random(len(self.terms))
        buckets: list[list[LightTerminal]] = [[] for _ in range(10)]
        for t in self.terms:
            buckets[rng.randrange(10)].append(t)
        self.measure_from = t_measure
        k = 0
        nxt = t_start
        while nxt < t_end:
            delay = nxt - time.monotonic()
            if delay > 0:
                await asyncio.sleep(delay)
            tick = k // 10
            for term in buckets[k % 10]:
                term.send_state()
                if tick % 100 == (term.slot * 37 + term.room.index) % 100:
                    term.send_ping_report()
            k += 1
            nxt = t_start + k * (T_NET_S / 10)
        await asyncio.sleep(DRAIN_S)

    def result(self) -> dict[str, Any]:
        sent = sum(len(s) for r in self.rooms for s in r.sent)
        expected = sum(len(s) * (len(r.tokens) - 1) for r in self.rooms for s in r.sent)
        return {
            "sent": sent,
            "expected": expected,
            "received": self.received,
            "lat": self.lat.tobytes(),
            "errors": self.errors[:10],
            "closed": sum(t.closed for t in self.terms),
            "starts": self.started,
        }


def worker_main(
    port: int,
    rooms: list[tuple[int, list[str]]],
    pipe: Connection,
    cpus: Any,
    only_in_trials: bool = False,
) -> None:
    if cpus:
        with contextlib.suppress(OSError):
            os.sched_setaffinity(0, cpus)

    async def main() -> None:
        w = Worker(port, rooms, only_in_trials)
        try:
            await w.connect()
        except Exception as exc:  # report to the parent instead of hanging it
            pipe.send({"error": f"connect: {exc!r}"})
            return
        pipe.send({"connected": len(w.terms)})
        t_start, t_measure, t_end = pipe.recv()
        await w.run(t_start, t_measure, t_end)
        pipe.send(w.result())
        for t in w.terms:
            if t.transport is not None:
                t.transport.close()

    asyncio.run(main())
