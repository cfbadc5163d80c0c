"""A small fake HaptiNet game server for the agent's tests: one terminal at a time.

It speaks wire protocol ``speaks`` (1 by default: what the agent must always be able to talk
to). It negotiates as the real server does (the welcome names the older of its version and the
hello's) unless ``strict``: then it refuses any other version with ``version``, as servers did
before version 2 existed.

It welcomes (or refuses) a hello, answers pings, records every frame with its server-clock
arrival time, and lets a test send ``start``/``stop``/``end``/``partner`` frames. Its clock is
``time.monotonic() + offset_s`` (+1000 s by default), so an agent that does not synchronise its
clock stamps visibly wrong times.

Also runnable for a manual session (and the lateness measurement in the agent's notes)::

    .venv/bin/python -m tests.devices.agent.fake_server --port 8765 --seconds 20
    .venv/bin/python -m devices.agent --server ws://127.0.0.1:8765 --token t --exit-after-trials 1
"""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import time
from collections.abc import Callable
from typing import Any

from websockets.asyncio.server import Server, ServerConnection, serve
from websockets.exceptions import ConnectionClosed

from game.protocol import (
    Error,
    Hello,
    Message,
    Partner,
    Ping,
    Pong,
    Report,
    Start,
    State,
    Stopped,
    Welcome,
    decode,
    encode,
)


class ScriptedFrames:
    """A server connection for ``NetworkAgent._receiver`` without sockets: it hands out the
    frames given, then breaks (``OSError``)."""

    def __init__(self, frames: list[bytes]) -> None:
        self.frames = frames

    async def recv(self, decode: bool = True) -> bytes:
        if not self.frames:
            raise OSError("no more frames")
        return self.frames.pop(0)


class FakeServer:
    def __init__(
        self,
        *,
        offset_s: float = 1000.0,
        room: str = "R1",
        slot: int = 0,
        users: int = 1,
        refuse: tuple[str, str] | tuple[str, str, str] | None = None,
        speaks: int = 1,
        strict: bool = False,
    ) -> None:
        self.speaks = speaks
        self.strict = strict
        #: The version of the current connection (the welcome's).
        self.version = speaks
        self.offset_s = offset_s
        self.room = room
        self.slot = slot
        self.users = users
        #: (code, message[, url]) of an ``error`` sent in reply to every hello, then closed (a
        #: test may set or clear it at any time).
        self.refuse = refuse
        #: The server-clock time of each hello.
        self.hello_times: list[float] = []
        self.port = 0
        self.hellos: list[Hello] = []
        self.received: list[tuple[float, Message]] = []
        self.ws: ServerConnection | None = None
        self.connections = 0
        self._server: Server | None = None
        #: Called (awaited) right after each welcome: e.g. to re-send a running trial's start.
        self.on_welcome: Callable[[FakeServer], Any] | None = None

    def now(self) -> float:
        return time.monotonic() + self.offset_s

    @property
    def url(self) -> str:
        return f"ws://127.0.0.1:{self.port}"

    async def start(self) -> None:
        self._server = await serve(
            self._handler, "127.0.0.1", self.port, compression=None, ping_interval=None
        )
        self.port = self._server.sockets[0].getsockname()[1]

    async def stop(self) -> None:
        """Close the listening socket and every connection (as a server shutting down)."""
        server, self._server = self._server, None
        if server is not None:
            server.close()
            with contextlib.suppress(asyncio.TimeoutError):
                await asyncio.wait_for(server.wait_closed(), 2.0)
        self.ws = None

    async def __aenter__(self) -> FakeServer:
        await self.start()
        return self

    async def __aexit__(self, *exc: object) -> None:
        await self.stop()

    async def _handler(self, ws: ServerConnection) -> None:
        try:
            hello = decode(await ws.recv())
        except ConnectionClosed:
            return
        assert isinstance(hello, Hello), hello
        self.hellos.append(hello)
        self.hello_times.append(self.now())
        if self.refuse is not None:
            code, message, *url = self.refuse
            await ws.send(encode(Error(code, message, *url)))
            await ws.close(1008, code)
            return
        if self.strict and hello.protocol != self.speaks:
            await ws.send(encode(Error("version", f"this server speaks protocol {self.speaks}")))
            await ws.close(1002, "version")
            return
        self.connections += 1
        self.ws = ws
        self.version = min(hello.protocol, self.speaks)
        welcome = Welcome(self.version, self.room, "terminal", self.slot, self.users, self.now())
        await ws.send(encode(welcome, self.version))
        if self.on_welcome is not None:
            result = self.on_welcome(self)
            if asyncio.iscoroutine(result):
                await result
        try:
            async for raw in ws:
                t = self.now()
                msg = decode(raw, version=self.version)
                self.received.append((t, msg))
                if isinstance(msg, Ping):
                    await ws.send(encode(Pong(msg.id, msg.t0, t, self.now())))
        except ConnectionClosed:
            pass
        finally:
            if self.ws is ws:
                self.ws = None

    # -- sending -----------------------------------------------------------------------------
    async def send(self, msg: Message) -> None:
        ws = self.ws
        assert ws is not None, "no agent connected"
        await ws.send(encode(msg, self.version))

    def start_msg(
        self,
        trial: int = 1,
        seconds: float = 3.0,
        countdown_s: float = 0.3,
        *,
        condition: str = "solo",
        users: int | None = None,
        slot: int | None = None,
        resistance_n: float = 10.0,
        predictor: str = "cvmp",
        trajectory: str = "multisine",
        trajectory_seed: int = 7,
        x0: float = 0.0,
        channel: str = "gain",
        deadband: bool = False,
    ) -> Start:
        return Start(
            trial,
            self.now() + countdown_s,
            seconds,
            condition,
            self.users if users is None else users,
            self.slot if slot is None else slot,
            resistance_n,
            predictor,
            trajectory,
            trajectory_seed,
            x0,
            channel,
            deadband,
        )

    async def partners(
        self, slot: int, until_s: float, *, age_s: float = 0.03, x_m: float = 0.0
    ) -> None:
        """Send a still partner's state every 10 ms, stamped ``age_s`` old, until server time
        ``until_s`` (its packets then stop, as when the partner drops out)."""
        seq = 0
        while self.now() < until_s:
            seq += 1
            t = self.now()
            with contextlib.suppress(AssertionError, ConnectionClosed):
                await self.send(Partner(slot, seq, t - age_s, x_m, 0.0, x_m, 0.0, 0.0, 0, t))
            await asyncio.sleep(0.01)

    # -- reading -----------------------------------------------------------------------------
    def of(self, kind: type[Any]) -> list[tuple[float, Any]]:
        return [(t, msg) for t, msg in self.received if isinstance(msg, kind)]

    def states(self) -> list[tuple[float, State]]:
        return self.of(State)

    def stoppeds(self) -> list[tuple[float, Stopped]]:
        return self.of(Stopped)

    def reports(self) -> list[tuple[float, Report]]:
        return self.of(Report)

    async def wait_for(self, predicate: Callable[[], bool], timeout_s: float) -> None:
        deadline = time.monotonic() + timeout_s
        while not predicate():
            if time.monotonic() > deadline:
                raise AssertionError(f"timed out after {timeout_s} s waiting for {predicate}")
            await asyncio.sleep(0.01)


async def _serve(port: int, seconds: float, trials: int, users: int) -> None:
    server = FakeServer(users=users)
    server.port = port
    await server.start()
    print(f"fake server on {server.url} (server clock = monotonic + {server.offset_s:g} s)")
    await server.wait_for(lambda: server.ws is not None, 3600.0)
    condition = "solo" if users == 1 else "haptic"
    for trial in range(1, trials + 1):
        await server.send(server.start_msg(trial, seconds, 1.0, condition=condition))
        await asyncio.sleep(seconds + 1.2)
    await asyncio.sleep(1.0)
    for _t, r in server.reports():
        print(
            f"report: p50 {r.loop_p50_ms:.3f} p99 {r.loop_p99_ms:.3f} max {r.loop_max_ms:.3f} "
            f"late {r.late_ticks} rtt {r.rtt_ms:.2f} ms flags {r.flags} enabled {r.enabled}"
        )
    await server.stop()


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--port", type=int, default=8765)
    p.add_argument("--seconds", type=float, default=20.0)
    p.add_argument("--trials", type=int, default=1)
    p.add_argument("--users", type=int, default=1)
    a = p.parse_args()
    asyncio.run(_serve(a.port, a.seconds, a.trials, a.users))


if __name__ == "__main__":
    main()
