"""Commissioning a robot board: the link to it, a session over the link, the operator, and probe.

The procedures (probe, calibrate, check and jog, in ``commission_*``) speak the board
protocol (``docs/device-protocol.md``) through a small :class:`BoardLink`: send a message, receive
what arrived until a time on the link's clock. Two links implement it:

* :class:`VirtualLink` over :class:`devices.serial.board.EmulatedBoard` in virtual time: the
  board runs exactly up to the time asked for, so tests are fast and deterministic;
* :class:`SerialLink` over a real port (pyserial; a robot's ``/dev/ttyACM0`` or the emulator's
  pty), in real time.

Nothing here sleeps or reads a clock of its own: time is the link's, so the same procedure runs
in virtual time under test and in real time on a robot. Every procedure that moves the motor
asks the :class:`Operator` first, and a refusal raises before any Enable is sent.
"""

from __future__ import annotations

import select
import time
from collections.abc import Callable
from typing import Final, Protocol

from devices.serial import protocol as p
from devices.serial.board import EmulatedBoard

#: The question asked before any procedure moves the motor.
CLEAR_QUESTION: Final = (
    "The motor is about to move the handle by itself. Is the handle clear of hands, the forearm "
    "support and anything else that could be caught?"
)
#: Type codes of the host messages an Ack answers.
ACK_OF: Final[dict[type, int]] = {
    p.Hello: p.T_HELLO,
    p.Enable: p.T_ENABLE,
    p.Disable: p.T_DISABLE,
    p.Configure: p.T_CONFIGURE,
    p.Home: p.T_HOME,
    p.Tare: p.T_TARE,
    p.ClearFaults: p.T_CLEAR_FAULTS,
}


class CommissionError(Exception):
    """A procedure cannot go on; the message is a sentence for the operator."""


class NotConfirmed(CommissionError):
    """The operator did not confirm the handle is clear: nothing was moved."""


# -- links -----------------------------------------------------------------------------------------
class BoardLink(Protocol):
    """A board at the end of a line: messages out, messages in, and the link's clock (s)."""

    @property
    def stats(self) -> p.DecoderStats: ...

    def now(self) -> float: ...

    def send(self, msg: p.HostMessage) -> None: ...

    def receive_until(self, t_s: float) -> list[p.Message]:
        """Every message that arrives until link time ``t_s`` (returns at ``t_s``)."""

    def reopen(self) -> None:
        """Close the port and open it again: the board sees the host go (DTR drops)."""

    def close(self) -> None: ...


class VirtualLink:
    """An :class:`EmulatedBoard` in virtual time, with no transport delay."""

    def __init__(self, board: EmulatedBoard) -> None:
        self.board = board
        self._t = board.t_s
        self._decoder = p.Decoder()

    @property
    def stats(self) -> p.DecoderStats:
        return self._decoder.stats

    def now(self) -> float:
        return self._t

    def send(self, msg: p.HostMessage) -> None:
        # A hair after the last tick, so that the message arrives before the next one (as bytes
        # on a real line arrive between two of the board's ticks).
        self.board.receive(self._t + 1e-7, msg.encode())

    def receive_until(self, t_s: float) -> list[p.Message]:
        self._t = max(self._t, t_s)
        self.board.advance(self._t)
        return self._decoder.feed(self.board.take_output())

    def reopen(self) -> None:
        self.board.link_lost()
        self._decoder = p.Decoder()

    def close(self) -> None:
        self.board.link_lost()


class SerialLink:
    """A real serial port (a robot's CDC-ACM device, or the emulator's pty) via pyserial."""

    def __init__(self, port: str, baud: int = 921600) -> None:
        import serial  # type: ignore[import-untyped]  # pyserial ships no type information

        self.port = port
        self.baud = baud
        self._serial_mod = serial
        self._decoder = p.Decoder()
        try:
            self._ser = serial.Serial(port, baud, timeout=0, write_timeout=1.0)
        except (OSError, serial.SerialException) as e:
            raise CommissionError(
                f"Cannot open {port}: {e}. Is the robot plugged in, and may this user open it "
                "(the 'dialout' group on Linux)?"
            ) from None

    @property
    def stats(self) -> p.DecoderStats:
        return self._decoder.stats

    def now(self) -> float:
        return time.monotonic()

    def send(self, msg: p.HostMessage) -> None:
        try:
            self._ser.write(msg.encode())
        except (OSError, self._serial_mod.SerialException) as e:
            raise CommissionError(
                f"Writing to {self.port} failed ({e}): was it unplugged?"
            ) from None

    def receive_until(self, t_s: float) -> list[p.Message]:
        out: list[p.Message] = []
        fd = self._ser.fileno()
        while True:
            wait = t_s - time.monotonic()
            r, _, _ = select.select([fd], [], [], max(0.0, wait))
            if r:
                try:
                    data = self._ser.read(65536)
                except (OSError, self._serial_mod.SerialException) as e:
                    raise CommissionError(
                        f"Reading {self.port} failed ({e}): was it unplugged?"
                    ) from None
                out += self._decoder.feed(data)
            if wait <= 0.0:
                return out

    def reopen(self) -> None:
        self._ser.close()
        # Long enough for the board (or the emulator, polling every 1 ms) to see the port closed.
        time.sleep(0.05)
        self._ser.open()
        # What the kernel buffered from before the close is not the board's answer to anything.
        self._ser.reset_input_buffer()
        self._decoder = p.Decoder()

    def close(self) -> None:
        self._ser.close()


# -- the operator ----------------------------------------------------------------------------------
class Operator(Protocol):
    """The person at the robot: confirms, acts when asked, and sees progress."""

    def confirm(self, question: str) -> bool: ...

    def act(self, instruction: str, key: str) -> bool:
        """Ask the person to do something (``key`` names it for scripted operators); True: done."""

    def progress(self, text: str) -> None: ...


class ConsoleOperator:
    """A person at a terminal; ``yes`` answers every question with yes (the emulator, tests)."""

    def __init__(self, yes: bool = False, out: Callable[[str], None] = print) -> None:
        self.yes = yes
        self.out = out

    def confirm(self, question: str) -> bool:
        if self.yes:
            self.out(f"{question} yes (--yes)")
            return True
        try:
            answer = input(f"{question} Type 'yes' to go on: ")
        except EOFError:
            self.out("")
            return False
        return answer.strip().lower() in ("y", "yes")

    def act(self, instruction: str, key: str) -> bool:
        if self.yes:
            self.out(f"{instruction} (--yes: not waiting)")
            return True
        try:
            input(f"{instruction} Then press Enter: ")
        except EOFError:
            return False
        return True

    def progress(self, text: str) -> None:
        self.out(text)


class EmulatorOperator:
    """Stands in for the technician at an emulated board: says yes, and hangs the known load
    on the board's handle when asked (``act(..., "load")``) and takes it off (``"unload"``)."""

    def __init__(
        self,
        board: EmulatedBoard | None,
        load_n: float = 9.81,
        yes: bool = True,
        out: Callable[[str], None] | None = None,
    ) -> None:
        self.board = board
        self.load_n = load_n
        self.yes = yes
        self.out = out
        self.asked: list[str] = []

    def confirm(self, question: str) -> bool:
        self.asked.append(question)
        return self.yes

    def act(self, instruction: str, key: str) -> bool:
        self.asked.append(instruction)
        if self.board is not None:
            if key == "load":
                self.board.known_load_n = self.load_n
            elif key == "unload":
                self.board.known_load_n = 0.0
        return self.yes

    def progress(self, text: str) -> None:
        if self.out is not None:
            self.out(text)


# -- a session -------------------------------------------------------------------------------------
class Session:
    """One host session with a board: handshake, acknowledged requests, commands, states."""

    def __init__(self, link: BoardLink, operator: Operator) -> None:
        self.link = link
        self.operator = operator
        self.info: p.Info | None = None
        self.last: p.State | None = None
        self.seq = 0
        self._acks: list[p.Ack] = []
        self._infos: list[p.Info] = []
        #: When each command was sent (link time), by sequence number, for round trips.
        self.sent_at: dict[int, float] = {}
        #: States as they came, with the link time they were received at.
        self.log: list[tuple[float, p.State]] = []
        self.logging = False

    def pump(self, until_s: float) -> list[p.State]:
        states: list[p.State] = []
        for m in self.link.receive_until(until_s):
            if type(m) is p.State:
                states.append(m)
            elif type(m) is p.Ack:
                self._acks.append(m)
            elif type(m) is p.Info:
                self._infos.append(m)
        if states:
            self.last = states[-1]
            if self.logging:
                t = self.link.now()
                self.log += [(t, s) for s in states]
        return states

    def wait(self, seconds: float) -> list[p.State]:
        return self.pump(self.link.now() + seconds)

    def handshake(self, attempts: int = 5) -> p.Info:
        """Hello until an Info of our version answers; refuses (raises) any other answer."""
        for _ in range(attempts):
            self._infos.clear()
            self._acks.clear()
            self.link.send(p.Hello(p.PROTOCOL_VERSION))
            self.wait(0.1)
            if self._infos:
                info = self._infos[-1]
                if info.protocol_version != p.PROTOCOL_VERSION:
                    raise CommissionError(
                        f"The board speaks protocol version {info.protocol_version}; this host "
                        f"speaks version {p.PROTOCOL_VERSION}. Its motor was not enabled: update "
                        "the board's firmware or this software so that they match."
                    )
                self.info = info
                self.wait(0.02)
                if self.last is not None:
                    # Number our commands on from the board's last one (perhaps a previous
                    # session's), so that a state never seems to carry a command it did not get.
                    self.seq = max(self.seq, self.last.cmd_seq)
                return info
        stats = self.link.stats
        if stats.bad_crc:
            raise CommissionError(
                f"The board answers, but {stats.bad_crc} of its frames failed their CRC and none "
                "passed: a wrong baud rate, a bad cable or a board that does not speak this "
                "protocol (docs/device-protocol.md). Its motor was not enabled."
            )
        if stats.corrupt:
            raise CommissionError(
                f"The port carries bytes ({stats.corrupt} broken frames) but no Info answered "
                "Hello: check the baud rate and that this is a HaptiNet board."
            )
        raise CommissionError(
            "No answer to Hello: is this the robot's port, is the board powered, and is no other "
            "program (an agent?) holding the port?"
        )

    def request(self, msg: p.HostMessage, timeout_s: float = 2.0, attempts: int = 4) -> p.Ack:
        """Send ``msg`` and wait for its Ack, resending when none comes (a lost frame).

        Resending is safe: Configure, Home and Tare set absolute values, ClearFaults is
        idempotent, and a repeated Enable or Disable is judged by the state it should produce.
        """
        code = ACK_OF[type(msg)]
        for attempt in range(attempts):
            self._acks.clear()
            self.link.send(msg)
            deadline = self.link.now() + timeout_s / attempts
            while self.link.now() < deadline:
                self.pump(min(deadline, self.link.now() + 0.005))
                for a in self._acks:
                    if a.of_type != code:
                        continue
                    if (
                        attempt
                        and type(msg) is p.Enable
                        and a.result == p.ACK_BAD_STATE
                        and a.detail & p.ST_ACTIVE
                    ):
                        return p.Ack(code, p.ACK_OK, 0)  # the first Enable did it; its Ack was lost
                    return a
        raise CommissionError(
            f"The board did not acknowledge {type(msg).__name__} within {timeout_s * 1000:.0f} ms "
            f"({attempts} tries): the link may be failing."
        )

    def require(self, msg: p.HostMessage) -> None:
        ack = self.request(msg)
        if ack.result != p.ACK_OK:
            raise CommissionError(f"The board refused {type(msg).__name__}: {ack.text()}.")

    def command(self, force_n: float) -> int:
        self.seq = (self.seq % 0xFFFFFFFF) + 1
        self.sent_at[self.seq] = self.link.now()
        self.link.send(p.ForceCommand(self.seq, force_n))
        return self.seq

    def confirm_clear(self) -> None:
        if not self.operator.confirm(CLEAR_QUESTION):
            raise NotConfirmed(
                "Not confirmed that the handle is clear: the motor was not enabled and nothing "
                "moved. Clear the handle and run again (answer 'yes')."
            )

    def safe_stop(self) -> None:
        """Disable, best effort (the procedure's ``finally``): the board zeroes force at once."""
        try:
            self.link.send(p.Disable())
            self.wait(0.01)
        except CommissionError:
            pass
