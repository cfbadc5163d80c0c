"""The agent's network process: one WebSocket to the server, one pipe to the loop process.

:class:`NetworkAgent` runs on asyncio with the ``websockets`` client. Per connection: ``hello``
(protocol 1, the token, this client's name and the device spec) → ``welcome`` → clock sync (5
pings at once, then one a second; min-RTT filter) → relay: the server's ``partner``/``start``/
``end``/``stop`` go down the pipe, the loop's states, ``stopped`` acks and reports go up the
socket. It reconnects forever with exponential backoff (0.1 s doubling to 2 s), re-sending the
same token, until SIGINT/SIGTERM, ``--exit-after-trials``, or a fatal refusal from the server.

The loop process hears at once about every loss of the connection — a close, an error, or no
frame from the server for 1 s during a trial (a quiet solo trial is probed with an extra ping
after 0.5 s, so only a dead link stays quiet for 1 s) — and gets a heartbeat every 25 ms, so a
crashed or hung network process is noticed there within 200 ms.

A server that is gone (killed, restarting, a cluster node that died) is tried again with the same
backoff; each new reason is said once, then once a minute. Given several servers (the nodes of a
cluster), each failed attempt moves on to the next, and a round through them all waits the
backoff; a node that answers ``unavailable`` (the room is moving off a dead node) is asked again
every 0.5 s. A ``redirect`` is followed at once, unless it names the server that just failed (a
node that has not yet noticed another died, for up to its TTL): then after 0.5 s. A restarted
server reopens its rooms and a cluster adopts a dead node's, so the same token is taken again
(docs/protocol.md). After ``give_up_after_s`` (10 min by default) without a server — counted from
the loss of the last welcomed link, or from the first try — the agent gives up, saying so.

Exit codes of :meth:`NetworkAgent.run`: 0 asked to stop (signal, enough trials); 1 the loop
process died; 2 the server refused the agent (``auth``, ``version``: the token or the program is
wrong, retrying cannot help; ``replaced``: another agent holds this slot, and two agents taking it
from each other in turn would toggle a patient's forces); 4 no server for ``give_up_after_s``.

Why one module of ~555 lines: it is one class, :class:`NetworkAgent`, whose handlers (hello,
clock sync, relay both ways, silence probes, reconnects) share one connection's state.
"""

from __future__ import annotations

import asyncio
import contextlib
import math
import signal
import ssl
import sys
import time
from collections.abc import Callable, Coroutine
from multiprocessing.connection import Connection
from multiprocessing.process import BaseProcess
from typing import Any, Final

from websockets.asyncio.client import ClientConnection, connect
from websockets.exceptions import ConnectionClosed

from devices.agent import messages as m
from devices.agent.config import AgentConfig, agent_version
from devices.agent.partner_plans import PartnerPlans
from devices.agent.physio_link import PhysioLink, physio_link
from game.clock_sync import ClockSync
from game.protocol import (
    OLDEST_PROTOCOL_VERSION,
    PROTOCOL_VERSION,
    End,
    Error,
    Event,
    Hardware,
    Hello,
    Partner,
    Ping,
    Pong,
    ProtocolError,
    Report,
    Start,
    Stop,
    Stopped,
    Welcome,
    decode,
    encode,
    encode_state,
)
from game.state import TerminalState

FATAL_CODES: Final = frozenset({"auth", "version", "replaced"})
#: Exit code after ``AgentConfig.give_up_after_s`` without a server.
EXIT_NO_SERVER: Final = 4
#: Largest server frame accepted (server frames are small; this only bounds a broken server).
SERVER_FRAME_MAX: Final = 1 << 20
HEARTBEAT_S: Final = 0.025
WELCOME_TIMEOUT_S: Final = 5.0
#: Silence that means the link is dead: during a trial (protocol: 1 s), and between trials, when
#: only the 1-Hz pongs come.
SILENCE_TRIAL_S: Final = 1.0
SILENCE_IDLE_S: Final = 10.0
PROBE_AFTER_S: Final = 0.5
BACKOFF_FIRST_S: Final = 0.1
BACKOFF_MAX_S: Final = 2.0
#: How soon a server that answered ``unavailable`` is asked again (a failover takes seconds).
UNAVAILABLE_RETRY_S: Final = 0.5
OUT_QUEUE_MAX: Final = 256
#: The loop process normally reports ready within a second or two of its start.
LOOP_READY_SLOW_S: Final = 20.0
#: A welcome whose clock agrees with the last synced offset to this much is the same server.
SAME_CLOCK_S: Final = 0.25


class FatalServerError(Exception):
    def __init__(self, code: str, message: str) -> None:
        super().__init__(f"[{code}] {message}")
        self.code = code
        self.message = message


class Redirected(Exception):
    """The server sent us to another node (a cluster's ``redirect`` error)."""


class LinkError(Exception):
    """The connection is unusable (silence, refusal, a reply out of protocol): reconnect."""


class OlderServer(Exception):
    """The server refused the protocol version offered (``version``) and an older one is left
    to offer: connect again at once, offering it (docs/protocol.md, "Versions")."""


class Unavailable(Exception):
    """The server has our room's token but not the room yet (a cluster is moving it off a dead
    node): the same server, again shortly."""


def _describe(exc: BaseException) -> str:
    if isinstance(exc, ConnectionClosed):
        frame = exc.rcvd
        return f"closed by the server ({frame.code})" if frame is not None else "connection dropped"
    text = str(exc) or type(exc).__name__
    return text if len(text) < 120 else text[:117] + "..."


class NetworkAgent:
    def __init__(
        self,
        config: AgentConfig,
        conn: Connection,
        proc: BaseProcess | None = None,
        status: Callable[[str], None] | None = None,
        error: Callable[[str], None] | None = None,
    ) -> None:
        self.config = config
        #: The servers to try in turn (``--server``, repeated); ``url`` is the one in use.
        self._urls = config.urls
        self.url = config.url
        self._conn = conn
        self._proc = proc
        self._status = status or (lambda text: _print(text, config.quiet))
        self._error = error or (lambda text: _print(text, False))
        self._client = f"haptinet-agent/{agent_version()}"
        #: For wss://: the system's trusted authorities, and ``--ca-file``'s; always verified.
        self._tls = ssl.create_default_context(
            cafile=None if config.ca_file is None else str(config.ca_file)
        )
        self._exit: asyncio.Future[int] | None = None
        self._shutting_down = False
        self._pipe_open = True
        self._link_up = False
        self._out: asyncio.Queue[bytes] | None = None
        self._sync = ClockSync()
        self._sent_offset = math.nan
        self._slot = 0
        self._seq = 0
        #: The protocol version the hello offers: the newest, until a server refuses it.
        self._offer = PROTOCOL_VERSION
        #: The version the current connection runs (the welcome's).
        self._version = PROTOCOL_VERSION
        #: (room, slot) of the last welcome: a new seat numbers its states from 1 again.
        self._seat: tuple[str, int] | None = None
        #: Whether the current connection attempt was welcomed (however it ended since).
        self._welcomed = False
        self._ping_id = 0
        self._last_rx = 0.0
        self._last_ping = 0.0
        self._trial_running = False
        #: The ILMP's per-packet step for the running trial's partners (partner_plans), if any.
        self._plans: PartnerPlans | None = None
        self.trials_ended = 0
        self.summary: m.SummaryWire | None = None
        self.loop_pid: int | None = None
        #: The hardware the loop said it drives, as its wire frame (re-sent on each connection).
        self._hardware_frame: bytes | None = None
        self.dropped_frames = 0
        self.bad_frames = 0
        #: Set when the loop process says ``ready`` (warmed up and ticking): only then does the
        #: agent say hello. A terminal that joined while its loop was still importing would be
        #: handed a trial it cannot render from game time 0 (on a slow PC spawning the loop
        #: process takes seconds): the server would see it connected yet silent.
        self._loop_ready = asyncio.Event()
        #: LSL recording and emulated amplifiers (``--physio``, ``--physio-emulate``), if asked.
        self.physio: PhysioLink | None = None
        if config.physio or config.physio_emulate:
            self.physio = physio_link(
                config.physio,
                config.physio_emulate,
                config.physio_dir,
                offset=lambda: self._sent_offset,
                say=self._status,
                warn=self._error,
            )

    # -- lifecycle ------------------------------------------------------------------------------
    async def run(self) -> int:
        loop = asyncio.get_running_loop()
        self._exit = loop.create_future()
        fd = self._conn.fileno()
        loop.add_reader(fd, self._on_pipe)
        signals: list[signal.Signals] = []
        for sig in (signal.SIGINT, signal.SIGTERM):
            try:
                loop.add_signal_handler(sig, self._request_exit, 0)
                signals.append(sig)
            except (ValueError, RuntimeError, NotImplementedError):
                pass  # not the main thread: the caller owns the signals
        heartbeat = asyncio.create_task(self._heartbeat())
        if self.physio is not None:
            await self.physio.start()
        network = asyncio.create_task(self._connect_forever())
        network.add_done_callback(self._network_done)
        try:
            code = await self._exit
        finally:
            # Motors first: the loop process goes quiet before the socket closes.
            await self._stop_loop()
            if self.physio is not None:  # the last trial's recording is uploaded (or kept)
                await self.physio.close()
            for task in (heartbeat, network):
                task.cancel()
            await asyncio.gather(heartbeat, network, return_exceptions=True)
            if self._pipe_open:
                loop.remove_reader(fd)
            for sig in signals:
                loop.remove_signal_handler(sig)
        self._print_summary()
        return code

    def _request_exit(self, code: int) -> None:
        if self._exit is not None and not self._exit.done():
            self._exit.set_result(code)

    def _network_done(self, task: asyncio.Task[None]) -> None:
        if not task.cancelled() and task.exception() is not None:
            self._error(f"network task failed: {task.exception()!r}")
            self._request_exit(1)

    async def _stop_loop(self) -> None:
        self._shutting_down = True
        self._to_loop(m.Quit(m.QUIT))
        proc = self._proc
        if proc is None:
            return
        deadline = time.monotonic() + 5.0
        while proc.is_alive() and time.monotonic() < deadline:
            await asyncio.sleep(0.02)
        if proc.is_alive():
            self._error("the loop process did not exit in 5 s: terminating it")
            proc.terminate()
            proc.join(2.0)
            if proc.is_alive():
                proc.kill()
                proc.join(1.0)
        self._on_pipe()  # the summary it sent on the way out

    def _print_summary(self) -> None:
        s = self.summary
        if s is None:
            self._error("loop lateness: no summary from the loop process")
            return
        _tag, p50, p99, mx, ticks, late, overruns, skipped, realtime = s
        _print(
            f"loop lateness over the run: p50 {p50:.3f} ms, p99 {p99:.3f} ms, max {mx:.2f} ms; "
            f"{late} late tick(s) of {ticks}, {overruns} overrun(s) ({skipped} ticks skipped)"
            f"; {realtime}",
            False,
        )

    # -- the pipe -------------------------------------------------------------------------------
    def _to_loop(self, msg: m.ToLoop) -> None:
        if not self._pipe_open:
            return
        with contextlib.suppress(OSError):  # the reader sees the end of file and handles it
            # As a plain tuple: the same bytes, at a plain tuple's pickling cost (messages).
            self._conn.send(tuple(msg))

    async def _heartbeat(self) -> None:
        while True:
            self._to_loop(m.Hb(m.HB))
            await asyncio.sleep(HEARTBEAT_S)

    def _on_pipe(self) -> None:
        if not self._pipe_open:
            return
        try:
            while self._conn.poll():
                self._from_loop(self._conn.recv())
        except (EOFError, OSError):
            self._pipe_open = False
            with contextlib.suppress(ValueError, OSError):
                asyncio.get_running_loop().remove_reader(self._conn.fileno())
            if self._shutting_down:
                return
            proc = self._proc
            if proc is not None:
                proc.join(1.0)  # it is exiting: its exit code says how
            code = proc.exitcode if proc is not None else None
            if code == 0:
                # It was told to stop (Ctrl-C reaches both processes; it may simply be first).
                self._status("the loop process stopped: stopping")
                self._request_exit(0)
            else:
                self._error(f"the loop process died (exit code {code}): stopping")
                self._request_exit(1)

    def _from_loop(self, msg: m.FromLoopWire) -> None:
        """One message from the loop process: a plain tuple, read by position under its tag."""
        match msg[0]:
            case m.STATE:
                if self._out is None:
                    return  # no link: a state is only worth its freshness
                _, _seq, t_s, x_s, v_s, bx_s, bv_s, f_s, flags, e_s = msg
                t, x, v, bx, bv, f, e = (
                    float(value) for value in (t_s, x_s, v_s, bx_s, bv_s, f_s, e_s)
                )
                if not all(math.isfinite(value) for value in (t, x, v, bx, bv, f, e)):
                    self.bad_frames += 1  # orjson would send NaN as null: never put it on the wire
                    return
                self._seq += 1
                state = TerminalState(self._slot, self._seq, t, x, v, bx, bv, f, int(flags), e)
                self._put(encode_state(state, self._version))
                if self.physio is not None:
                    self.physio.on_state(t, f)
            case m.STOPPED:
                self._put(encode(Stopped(t=float(msg[1]))))
            case m.REPORT:
                _, p50_ms, p99_ms, max_ms, late_ticks, delay_ms, flags, enabled = msg
                rtt_ms = self._sync.rtt_s * 1e3 if self._sync.synced else -1.0
                try:
                    frame = encode(
                        Report(
                            loop_p50_ms=float(p50_ms),
                            loop_p99_ms=float(p99_ms),
                            loop_max_ms=float(max_ms),
                            late_ticks=int(late_ticks),
                            link_delay_ms=float(delay_ms),
                            rtt_ms=rtt_ms,
                            flags=int(flags),
                            enabled=bool(enabled),
                        )
                    )
                except ValueError:
                    return
                self._put(frame)
            case m.ENDED:
                self._trial_running = False
                self.trials_ended += 1
                if self.physio is not None:
                    # The loop may end a trial before the server's ``end`` arrives (it knows
                    # the trial's length): the recording is cut then, before any exit below.
                    self.physio.on_end(
                        int(msg[1]), str(msg[2]), time.monotonic() + self._sent_offset
                    )
                limit = self.config.exit_after_trials
                if limit is not None and self.trials_ended >= limit:
                    self._request_exit(0)
            case m.STATUS:
                _, text, warning = msg
                (self._error if warning else self._status)(str(text))
            case m.SUMMARY:
                self.summary = msg
            case m.HARDWARE:
                _, device_id, serial_number, firmware, calibrated = msg
                hw = Hardware(str(device_id), str(serial_number), str(firmware), str(calibrated))
                self._hardware_frame = encode(hw)
                self._put(self._hardware_frame)
            case m.READY:
                self.loop_pid = int(msg[1])
                self._loop_ready.set()
            case _:
                m.unhandled(msg)

    def _put(self, frame: bytes) -> None:
        q = self._out
        if q is None:
            return
        try:
            q.put_nowait(frame)
        except asyncio.QueueFull:
            self.dropped_frames += 1

    # -- the connection -------------------------------------------------------------------------
    async def _connect_forever(self) -> None:
        # No hello before the loop is ticking; if the loop process dies first, the pipe's end of
        # file ends the agent (``_on_pipe``) and this task is cancelled with it.
        try:
            await asyncio.wait_for(self._loop_ready.wait(), LOOP_READY_SLOW_S)
        except TimeoutError:
            self._status(
                f"the 1 kHz loop process is not ready after {LOOP_READY_SLOW_S:g} s "
                "(a slow or busy PC?); still waiting before connecting"
            )
            await self._loop_ready.wait()
        backoff = BACKOFF_FIRST_S
        failures = 0
        #: The (server, reason) pairs said since the last welcome: each is said once.
        said: set[tuple[str, str]] = set()
        #: Since when there has been no server (the last welcome's link, or the first try).
        down_since = time.monotonic()
        give_up = self.config.give_up_after_s
        #: The server of the last attempt that failed (None after a welcome).
        last_failed: str | None = None
        while True:
            self._welcomed = False
            redirected = unavailable = False
            reason = "?"
            tried = self.url
            try:
                await self._connect_once()
                reason = "closed"
            except FatalServerError:
                self._link_down("refused")
                self._request_exit(2)
                return
            except ssl.SSLCertVerificationError as exc:
                # Not a passing fault: a server this agent cannot trust is never driven for.
                self._link_down("untrusted certificate")
                self._error(
                    f"the server's TLS certificate is not trusted ({exc.verify_message}): give "
                    "--ca-file with the certificate of the authority that signed it (the "
                    "clinic's own, or the proxy's self-signed one); verification is never "
                    "turned off"
                )
                self._request_exit(2)
                return
            except Redirected:
                redirected = True
            except OlderServer:
                continue  # at once, offering the older version
            except Unavailable as exc:
                unavailable = True
                reason = str(exc)
            except (OSError, TimeoutError, ConnectionClosed, LinkError, ProtocolError) as exc:
                reason = _describe(exc)
            except Exception as exc:  # e.g. a refused handshake: retry regardless
                reason = f"{type(exc).__name__}: {_describe(exc)}"
            # A session that was welcomed counts as a server found, however it ended (a
            # dropped link ends it with an exception): the give-up bound starts again now.
            welcomed = self._welcomed
            if redirected:
                # At once to the node that hosts the room; unless that is the server that just
                # failed: the redirecting node has not noticed it died yet (it will within its
                # TTL), so not round the two at full speed, but after a pause (still to it: it
                # may be back).
                if self.url == last_failed:
                    await asyncio.sleep(UNAVAILABLE_RETRY_S)
                continue
            self._link_down(reason)
            if welcomed:
                backoff = BACKOFF_FIRST_S
                failures = 0
                said.clear()
                down_since = time.monotonic()
                last_failed = None
            else:
                last_failed = tried
                down = time.monotonic() - down_since
                if give_up is not None and down >= give_up:
                    self._error(
                        f"no server for {down:.0f} s ({reason}): giving up (the motors are off)"
                    )
                    self._request_exit(EXIT_NO_SERVER)
                    return
                failures += 1
                # One line per new reason, then one a minute: a server down for an hour must
                # not bury the log.
                if (tried, reason) not in said or failures % 30 == 0:
                    counts = [f"{failures} attempts in {down:.0f} s"] if failures > 1 else []
                    if give_up is not None:
                        counts.append(f"giving up after {give_up:g} s")
                    self._status(
                        f"no connection to {tried} ({reason}); retrying every ≤ "
                        f"{BACKOFF_MAX_S:g} s" + (f" ({', '.join(counts)})" if counts else "")
                    )
                    said.add((tried, reason))
            if unavailable:
                # The server is there and the room is coming (its cluster node is being replaced):
                # ask it again soon, not after a growing backoff.
                await asyncio.sleep(UNAVAILABLE_RETRY_S)
                continue
            if not welcomed:
                # The next server of the list; a round through them all waits the backoff.
                self.url = self._next_url(tried)
                if self.url != self._urls[0]:
                    continue
            await asyncio.sleep(backoff)
            backoff = min(BACKOFF_MAX_S, backoff * 2.0)

    def _next_url(self, url: str) -> str:
        """The server to try after ``url`` failed (a redirect's target is not in the list:
        the list from its start)."""
        urls = self._urls
        return urls[(urls.index(url) + 1) % len(urls)] if url in urls else urls[0]

    def _link_down(self, reason: str) -> None:
        self._out = None
        if self._link_up:
            self._link_up = False
            self._to_loop(m.Link(m.LINK, False))  # first: the loop fades the motor out now
            self._status(f"link lost ({reason}); reconnecting")

    async def _connect_once(self) -> bool:
        async with connect(
            self.url,
            open_timeout=WELCOME_TIMEOUT_S,
            close_timeout=0.2,
            ping_interval=None,  # our own pings (clock sync) and watchdog keep the link honest
            compression=None,  # 100 Hz of 140-B frames: deflate would only cost CPU
            max_size=SERVER_FRAME_MAX,
            user_agent_header=self._client,
            ssl=self._tls if self.url.startswith("wss://") else None,
        ) as ws:
            hello = Hello(
                self._offer, self.config.token, self._client, self.config.device.describe()
            )
            await ws.send(encode(hello), text=True)
            raw = await asyncio.wait_for(ws.recv(decode=False), WELCOME_TIMEOUT_S)
            t3 = time.monotonic()
            reply = decode(raw, max_bytes=SERVER_FRAME_MAX)
            if isinstance(reply, Error) and reply.code == "redirect" and reply.url:
                # A cluster node that does not host our room names the one that does.
                self._status(f"redirected: {reply.message} ({reply.url})")
                self.url = reply.url
                raise Redirected(reply.url)
            if isinstance(reply, Error) and reply.code == "unavailable":
                raise Unavailable(f"[unavailable] {reply.message}")
            if (
                isinstance(reply, Error)
                and reply.code == "version"
                and self._offer > OLDEST_PROTOCOL_VERSION
            ):
                # A server older than this agent: speak its version (its rooms then run the
                # paper's channel; the passivity layer and the deadband need version 2).
                self._status(
                    f"the server does not speak protocol {self._offer} ({reply.message}); "
                    f"offering {self._offer - 1}"
                )
                self._offer -= 1
                raise OlderServer(reply.message)
            if isinstance(reply, Error):
                self._server_error(reply)
                raise LinkError(f"server error [{reply.code}]")
            if not isinstance(reply, Welcome):
                raise LinkError(f"expected welcome, got {reply.TYPE}")
            if reply.role != "terminal":
                raise FatalServerError("auth", f"the token is for a {reply.role}, not a terminal")
            if not OLDEST_PROTOCOL_VERSION <= reply.protocol <= self._offer:
                raise LinkError(
                    f"the server welcomed us at protocol {reply.protocol}; we offered "
                    f"{self._offer} (and speak {OLDEST_PROTOCOL_VERSION}–{PROTOCOL_VERSION})"
                )
            self._version = reply.protocol
            self._welcome(reply, t3)
            self._welcomed = True
            self._status(
                f"connected to {self.url}: room {reply.room}, slot {reply.slot} of {reply.users}"
            )
            q: asyncio.Queue[bytes] = asyncio.Queue(maxsize=OUT_QUEUE_MAX)
            self._out = q
            if self._hardware_frame is not None:
                q.put_nowait(self._hardware_frame)  # a new connection is a new slot to the server
            try:
                await _first_done(
                    self._receiver(ws), self._sender(ws, q), self._pinger(ws), self._watchdog(ws)
                )
            except (ConnectionClosed, LinkError, OSError) as exc:
                self._link_down(_describe(exc))  # before the close handshake, not after it
                raise
            return True

    def _welcome(self, w: Welcome, t3: float) -> None:
        # Back in the same room and slot (a reconnect), the states go on numbering where they
        # were: the records hold one state per (trial, slot, seq), a resumed trial included.
        if (w.room, w.slot) != self._seat:
            self._seq = 0
            self._seat = (w.room, w.slot)
        self._slot = w.slot
        self._sync = ClockSync()
        self._last_rx = t3
        self._to_loop(m.Welcome(m.WELCOME, w.room, w.slot, w.users))
        # Until the first pong, the welcome's stamp gives the offset to within the one-way delay.
        # Back on the same server clock the last synced offset is better than that (on an
        # intercity link the coarse one is 20 ms off, a step in game time if a trial resumes).
        coarse = w.t - t3
        if not abs(coarse - self._sent_offset) < SAME_CLOCK_S:  # NaN: never synced yet
            self._sent_offset = coarse
        self._to_loop(m.Offset(m.OFFSET, self._sent_offset))
        self._to_loop(m.Link(m.LINK, True))
        self._link_up = True
        if self.physio is not None:
            self.physio.on_welcome(self.url, self.config.token, self._tls)

    def _server_error(self, err: Error) -> None:
        self._error(f"server error [{err.code}]: {err.message}")
        if err.code in FATAL_CODES:
            raise FatalServerError(err.code, err.message)

    async def _receiver(self, ws: ClientConnection) -> None:
        while True:
            raw = await ws.recv(decode=False)
            now = time.monotonic()
            self._last_rx = now
            try:
                msg = decode(raw, max_bytes=SERVER_FRAME_MAX)
            except ProtocolError as exc:
                self.bad_frames += 1
                if self.bad_frames == 1 or self.bad_frames % 100 == 0:
                    self._error(f"ignoring a bad frame from the server ({self.bad_frames}): {exc}")
                continue
            if isinstance(msg, Partner):
                planner = self._plans
                plans = None
                if planner is not None:
                    packet = TerminalState(
                        msg.slot, msg.seq, msg.t, msg.x, msg.v, msg.bx, msg.bv, msg.f, msg.flags
                    )
                    plans = planner.plans(packet, now, self._sent_offset)
                self._to_loop(
                    m.Partner(
                        m.PARTNER,
                        slot=msg.slot,
                        seq=msg.seq,
                        t=msg.t,
                        x=msg.x,
                        v=msg.v,
                        bx=msg.bx,
                        bv=msg.bv,
                        f=msg.f,
                        flags=msg.flags,
                        e=msg.e,
                        plans=plans,
                    )
                )
            elif isinstance(msg, Pong):
                self._sync.add(msg.t0, msg.t1, msg.t2, now)
                if self._sync.synced and self._sync.offset_s != self._sent_offset:
                    self._sent_offset = self._sync.offset_s
                    self._to_loop(m.Offset(m.OFFSET, self._sent_offset))
            elif isinstance(msg, Stop):
                self._to_loop(m.Stop(m.STOP, msg.reason))
            elif isinstance(msg, Start):
                self._to_loop(
                    m.Start(
                        m.START,
                        trial=msg.trial,
                        t0=msg.t0,
                        seconds=msg.seconds,
                        condition=msg.condition,
                        users=msg.users,
                        slot=msg.slot,
                        resistance_n=msg.resistance_n,
                        predictor=msg.predictor,
                        trajectory=msg.trajectory,
                        trajectory_seed=msg.trajectory_seed,
                        x0=msg.x0,
                        channel=msg.channel,
                        deadband=msg.deadband,
                    )
                )
                self._trial_running = True
                self._plan_for(msg)
                if self.physio is not None:
                    self.physio.on_start(msg.trial, msg.t0, msg.seconds)
            elif isinstance(msg, End):
                self._to_loop(m.End(m.END, msg.trial, msg.reason))
                self._trial_running = False
                if self.physio is not None:
                    self.physio.on_end(msg.trial, msg.reason, now + self._sent_offset)
                if self._plans is not None and self._plans.trial == msg.trial:
                    self._plans = None
            elif isinstance(msg, Event):
                if self.physio is not None:
                    # ``dropped`` counts every item that came down, caught or not.
                    count = msg.caught if msg.kind == "catch" else msg.dropped - msg.caught
                    self.physio.on_event(msg.trial, msg.kind, count, now + self._sent_offset)
            elif isinstance(msg, Error):
                self._server_error(msg)  # the server closes next; recv() then ends the session

    def _plan_for(self, start: Start) -> None:
        """The ILMP planners of a new trial (kept for a re-sent start of the same trial: their
        histories go on). Any other predictor: none, the loop's predictors observe the packets."""
        if not PartnerPlans.wanted(start):
            self._plans = None
            return
        if self._plans is not None and self._plans.same_trial(start):
            return
        try:
            self._plans = PartnerPlans(start)
        except Exception as exc:  # the loop plans for itself then; say why once
            self._plans = None
            self._error(f"ILMP planning stays in the loop for trial {start.trial}: {exc}")

    async def _sender(self, ws: ClientConnection, q: asyncio.Queue[bytes]) -> None:
        while True:
            frame = await q.get()
            await ws.send(frame, text=True)

    async def _ping(self, ws: ClientConnection) -> None:
        self._ping_id += 1
        self._last_ping = time.monotonic()
        await ws.send(encode(Ping(self._ping_id, time.monotonic())), text=True)

    async def _pinger(self, ws: ClientConnection) -> None:
        for _ in range(5):
            await self._ping(ws)
            await asyncio.sleep(0.01)
        while True:
            await asyncio.sleep(1.0)
            await self._ping(ws)

    async def _watchdog(self, ws: ClientConnection) -> None:
        while True:
            await asyncio.sleep(0.05)
            now = time.monotonic()
            quiet = now - self._last_rx
            limit = SILENCE_TRIAL_S if self._trial_running else SILENCE_IDLE_S
            if quiet > limit:
                raise LinkError(f"no frame from the server for {quiet:.1f} s")
            if self._trial_running and quiet > PROBE_AFTER_S and now - self._last_ping > 0.25:
                await self._ping(ws)  # a quiet trial (solo: no partners) is probed


def _print(text: str, quiet: bool) -> None:
    if not quiet:
        print(f"haptinet-agent: {text}", file=sys.stderr, flush=True)


async def _first_done(*coros: Coroutine[Any, Any, None]) -> None:
    """Run the coroutines until the first one ends; cancel the rest; re-raise its error."""
    tasks = [asyncio.create_task(c) for c in coros]
    try:
        done, _ = await asyncio.wait(tasks, return_when=asyncio.FIRST_COMPLETED)
    finally:
        for t in tasks:
            t.cancel()
        await asyncio.gather(*tasks, return_exceptions=True)
    for t in done:
        exc = t.exception()
        if exc is not None:
            raise exc
