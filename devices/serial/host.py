"""The host's side of the board protocol as a sans-IO state machine (``docs/device-protocol.md``).

:class:`BoardHost` is what a driver runs against one board session: bytes in (:meth:`feed`),
bytes out (:meth:`take_output`), the host's clock passed in as ``now_s`` on every call; no I/O.
It opens the session (Hello, repeated every ``hello_retry_s`` until an Info comes, then
Configure), checks the board's protocol version, keeps the latest State, activates and
deactivates the board as the driver asks (each configuration message repeated until its Ack,
since a noisy line loses some), and numbers the force commands.

What it refuses, with a sentence for the operator (:attr:`BoardHost.refusal`; the motor is never
enabled once refused): a board of another protocol version, a board whose every frame fails its
CRC through the whole handshake, and — after a reopen — a different board on the same port.

What it counts (:class:`HostCounters`, beside the decoder's own drop counters): states received,
lost (sequence gaps), out of order (dropped, never used), watchdog trips seen, ports lost.
"""

from __future__ import annotations

import enum
from dataclasses import dataclass, field
from typing import Final

from devices.serial import protocol as p

#: A state of this version opens; any other is refused.
HOST_VERSION: Final = p.PROTOCOL_VERSION


class Phase(enum.Enum):
    CLOSED = "closed"  # no port open
    HELLO = "hello"  # Hello sent, waiting for the Info
    CONFIGURE = "configure"  # Configure sent, waiting for its Ack
    READY = "ready"  # the session is open (the board INACTIVE or ACTIVE)
    REFUSED = "refused"  # never again on this board: see ``refusal``


@dataclass(frozen=True)
class HostConfig:
    #: The board's firmware limits, set by Configure (None: the hardware's, from Info). They are
    #: the second layer: the host's safety layer clips and slew-limits every command first.
    force_limit_n: float | None = None
    slew_limit_n_per_s: float | None = None
    #: The loop's command period and how many may be missed before the board's watchdog cuts the
    #: force. 10 ms: a host tick late by a few periods on a busy PC does not cut the force;
    #: anything longer does, whatever the host does.
    command_period_us: int = 1000
    watchdog_periods: int = 10
    hello_retry_s: float = 0.1
    #: Hellos without an Info before a board whose frames all fail their CRC is refused.
    hello_attempts: int = 10
    #: A configuration message is repeated this often until its Ack comes.
    ack_retry_s: float = 0.02


@dataclass
class HostCounters:
    states: int = 0
    #: Sequence numbers skipped over (states the board sent that never arrived whole).
    states_lost: int = 0
    #: States whose sequence number did not move forward: dropped, never used.
    states_out_of_order: int = 0
    watchdog_trips: int = 0
    ports_lost: int = 0
    sessions: int = 0
    #: Commands the port would not take whole (its buffer full): dropped, never half-sent.
    writes_dropped: int = 0


@dataclass
class _Pending:
    msg: p.HostMessage
    sent_s: float


@dataclass
class BoardHost:
    config: HostConfig = field(default_factory=HostConfig)
    port_name: str = "the port"

    def __post_init__(self) -> None:
        self.phase = Phase.CLOSED
        self.refusal: str | None = None
        self.info: p.Info | None = None
        #: The first session's Info: a later session must be the same board.
        self.first_info: p.Info | None = None
        self.state: p.State | None = None
        #: Host time the latest state arrived (−∞: none this session).
        self.state_rx_s = -float("inf")
        self.counters = HostCounters()
        self.decoder = p.Decoder()
        #: Drop counts of the decoders of earlier port openings (a reopen starts a new one).
        self._old_corrupt = 0
        self._out = bytearray()
        self._seq = 0
        self._hellos = 0
        self._hello_s = 0.0
        self._pending: _Pending | None = None
        #: What the driver wants: the board ACTIVE (armed) or not; faults cleared once.
        self.want_active = False
        self._want_clear = False
        #: The board's answer to the last Enable, if it refused one (Ack FAULT); retried only when
        #: the faults change.
        self._enable_refused_faults: int | None = None
        self.last_ack: p.Ack | None = None
        #: Sentences for the operator since the last :meth:`take_events`.
        self._events: list[str] = []
        #: Configuration messages (Home) the driver asked for, sent in turn while INACTIVE.
        self.requests: list[p.HostMessage] = []
        self._said_on_stop = False
        #: When a list: every state accepted (for tests and benchmarks; None in the agent).
        self.record: list[p.State] | None = None

    # -- the port ---------------------------------------------------------------------------------
    def opened(self, now_s: float) -> None:
        """A port was opened: start a session with a Hello."""
        if self.phase is Phase.REFUSED:
            return
        self._old_corrupt += self.decoder.stats.corrupt
        self.decoder = p.Decoder()
        self.phase = Phase.HELLO
        self.info = None
        self.state = None
        self.state_rx_s = -float("inf")
        self._pending = None
        self._enable_refused_faults = None
        self._said_on_stop = False
        self._hellos = 0
        self._send_hello(now_s)

    def port_lost(self) -> None:
        if self.phase is Phase.REFUSED:
            return
        if self.phase is not Phase.CLOSED:
            self.counters.ports_lost += 1
        self.phase = Phase.CLOSED
        self.state = None
        self._pending = None
        self._out.clear()

    @property
    def corrupt_frames(self) -> int:
        return self._old_corrupt + self.decoder.stats.corrupt

    def take_output(self) -> bytes:
        out = bytes(self._out)
        self._out.clear()
        return out

    def take_events(self) -> list[str]:
        ev, self._events = self._events, []
        return ev

    # -- what the driver asks ---------------------------------------------------------------------
    def command(self, force_n: float) -> None:
        """Queue a force command (numbered); only within a session. The caller has clipped it."""
        if self.phase is not Phase.READY:
            return
        seq = self._seq = (self._seq % 0xFFFFFFFF) + 1  # 0 is never sent
        self._out += p.ForceCommand(seq, force_n).encode()

    @property
    def command_seq(self) -> int:
        return self._seq

    def clear_faults(self) -> None:
        """A person decided the latched faults may be cleared: one ClearFaults, when INACTIVE."""
        self._want_clear = True

    @property
    def clearing(self) -> bool:
        """A clear of the latched faults was asked for and the board has not answered it yet."""
        return self._want_clear

    @property
    def ready(self) -> bool:
        return self.phase is Phase.READY

    @property
    def board_active(self) -> bool:
        """The board says it is ACTIVE (the latest state, or an Enable's Ack since)."""
        st = self.state
        return self.phase is Phase.READY and st is not None and bool(st.status & p.ST_ACTIVE)

    @property
    def faults(self) -> int:
        st = self.state
        return st.faults if st is not None else 0

    # -- bytes from the board ---------------------------------------------------------------------
    def feed(self, now_s: float, data: bytes) -> None:
        if self.phase in (Phase.CLOSED, Phase.REFUSED) or not data:
            return
        for msg in self.decoder.feed(data):
            t = type(msg)
            if t is p.State:
                self._on_state(msg, now_s)  # type: ignore[arg-type]
            elif t is p.Info:
                self._on_info(msg)  # type: ignore[arg-type]
            elif t is p.Ack:
                self._on_ack(msg, now_s)  # type: ignore[arg-type]
            # Host messages echoed back are not for us.

    def _on_state(self, st: p.State, now_s: float) -> None:
        if self.phase is not Phase.READY:
            return  # states from before this session's handshake
        last = self.state
        if last is not None:
            step = (st.seq - last.seq) & 0xFFFFFFFF
            if step == 0 or step >= 0x80000000:
                self.counters.states_out_of_order += 1
                return
            self.counters.states_lost += step - 1
            if st.status & p.ST_WATCHDOG and not last.status & p.ST_WATCHDOG:
                self.counters.watchdog_trips += 1
            if st.faults & ~last.faults:
                self._events.append(
                    f"the board latched a fault ({p.fault_text(st.faults & ~last.faults)}): "
                    "its motor is off and stays off until the fault is cleared on purpose"
                )
        elif st.faults:
            self._events.append(
                f"the board has a latched fault ({p.fault_text(st.faults)}): its motor stays off "
                "until the fault is cleared on purpose"
            )
        if self._enable_refused_faults is not None and st.faults != self._enable_refused_faults:
            self._enable_refused_faults = None
        self.counters.states += 1
        self.state = st
        if self.record is not None:
            self.record.append(st)
        self.state_rx_s = now_s

    def _on_info(self, info: p.Info) -> None:
        if self.phase is not Phase.HELLO:
            return
        if info.protocol_version != HOST_VERSION:
            self._refuse_version(info.protocol_version)
            return
        first = self.first_info
        if first is not None and (first.device_id, first.serial_number) != (
            info.device_id,
            info.serial_number,
        ):
            self._refuse(
                f"another board came back on {self.port_name}: {info.device_id} serial "
                f"{info.serial_number}, not {first.device_id} serial {first.serial_number}. "
                "Restart the agent for the new board; its motor was not enabled"
            )
            return
        self.info = info
        if first is None:
            self.first_info = info
        self.decoder.reset_sequence()
        cfg = self.config
        force = info.force_limit_n if cfg.force_limit_n is None else cfg.force_limit_n
        slew = info.slew_limit_n_per_s if cfg.slew_limit_n_per_s is None else cfg.slew_limit_n_per_s
        self.phase = Phase.CONFIGURE
        self._pending = _Pending(
            p.Configure(
                min(force, info.force_limit_n),
                min(slew, info.slew_limit_n_per_s),
                cfg.command_period_us,
                cfg.watchdog_periods,
            ),
            -float("inf"),
        )

    def _refuse_version(self, board_version: int) -> None:
        # One sentence whichever side noticed first: the board's INFO (its version) or its NACK
        # of our HELLO (its version in the detail) can arrive first, and the technician's fix is
        # the same.
        self._refuse(
            f"the board on {self.port_name} speaks device protocol version {board_version}; "
            f"this host speaks version {HOST_VERSION}. Update the host or the board's firmware "
            "so that they agree; the motor was never enabled"
        )

    def _on_ack(self, ack: p.Ack, now_s: float) -> None:
        self.last_ack = ack
        if ack.of_type == p.T_HELLO and ack.result == p.ACK_VERSION:
            self._refuse_version(ack.detail)
            return
        pend = self._pending
        if pend is None or p.MESSAGE_TYPES[ack.of_type][0] is not type(pend.msg):
            return
        self._pending = None
        if ack.of_type == p.T_CONFIGURE:
            if ack.result != p.ACK_OK:
                self._refuse(f"the board refused its configuration ({ack.text()})")
                return
            self.phase = Phase.READY
            self.counters.sessions += 1
        elif self.requests and type(self.requests[0]) is type(pend.msg):
            self.requests.pop(0)
            if ack.result != p.ACK_OK:
                self._events.append(f"the board refused a request ({ack.text()})")
        elif ack.of_type == p.T_ENABLE and ack.result == p.ACK_FAULT:
            self._enable_refused_faults = ack.detail
        elif ack.of_type == p.T_CLEAR_FAULTS:
            self._want_clear = False
            if ack.result != p.ACK_OK:
                self._events.append(
                    f"the board kept faults it cannot clear yet ({p.fault_text(ack.detail)}): "
                    "their condition is still present"
                )
            else:
                self._events.append("the board's latched faults were cleared")

    # -- time -------------------------------------------------------------------------------------
    def poll(self, now_s: float) -> None:
        """Retries and lifecycle requests due at ``now_s``; queues what must be sent."""
        phase = self.phase
        if phase is Phase.HELLO:
            if now_s - self._hello_s >= self.config.hello_retry_s:
                if self._hellos >= self.config.hello_attempts and self.decoder.stats.bad_crc:
                    self._refuse(
                        f"the board on {self.port_name} answers, but its frames fail their CRC "
                        f"check ({self.decoder.stats.bad_crc} of them, no valid answer to "
                        f"{self._hellos} Hellos): a wrong baud rate, a bad cable or a firmware "
                        "that does not follow docs/device-protocol.md. The motor was never enabled"
                    )
                    return
                self._send_hello(now_s)
            return
        if phase not in (Phase.CONFIGURE, Phase.READY):
            return
        pend = self._pending
        if pend is None and phase is Phase.READY:
            pend = self._next_request(now_s)
        if pend is not None and now_s - pend.sent_s >= self.config.ack_retry_s:
            pend.sent_s = now_s
            self._out += pend.msg.encode()

    def _next_request(self, now_s: float) -> _Pending | None:
        st = self.state
        if st is None:
            return None
        active = bool(st.status & p.ST_ACTIVE)
        msg: p.HostMessage | None = None
        on_stop = bool(st.status & (p.ST_AT_MIN_STOP | p.ST_AT_MAX_STOP))
        if not active and self.requests:
            msg = self.requests[0]  # configuration first (Home): one at a time, each to its Ack
        elif self.want_active and not active:
            if self._want_clear and st.faults:
                msg = p.ClearFaults()
            elif on_stop:
                # Enabled there, the closed switch would latch END_STOP at once: wait for the
                # person to move the handle off the stop.
                if not self._said_on_stop:
                    self._events.append(
                        "the carriage rests on an end stop: move the handle off it and the motor "
                        "comes on"
                    )
                    self._said_on_stop = True
            elif not st.faults and self._enable_refused_faults is None:
                msg = p.Enable()
        elif not self.want_active and active:
            msg = p.Disable()
        elif self._want_clear and not active and st.faults:
            msg = p.ClearFaults()
        if msg is None:
            return None
        self._pending = _Pending(msg, -float("inf"))
        return self._pending

    def disable_now(self) -> None:
        """Motor off: a Disable goes out at once (and is repeated by :meth:`poll` until heard)."""
        self.want_active = False
        if self.phase is Phase.READY:
            self._out += p.Disable().encode()
            self._pending = None

    def _send_hello(self, now_s: float) -> None:
        self._hellos += 1
        self._hello_s = now_s
        self._out += p.Hello(HOST_VERSION).encode()

    def _refuse(self, why: str) -> None:
        if self.phase is Phase.REFUSED:
            return  # the first reason stands and is said once (a NACK may follow the INFO)
        self.phase = Phase.REFUSED
        self.refusal = why
        self.want_active = False
        self._pending = None
        self._events.append(why)
