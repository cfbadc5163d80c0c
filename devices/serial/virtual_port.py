"""A board on a port in virtual time: :class:`~devices.serial.board.EmulatedBoard` as a
:class:`~devices.serial.port.Port`, with a clock the caller moves.

What the pty emulator does in real time, exactly repeatable: the driver's conformance check
(:func:`devices.driver_check.check_driver` compares two runs reading for reading) and the
driver's own tests run the real driver and the real firmware on it with no wall clock involved.
Bytes written arrive at the board at once; :meth:`VirtualPort.read` runs the board's ticks up to
the clock's time and returns what it sent; :meth:`VirtualPort.wait` moves the clock on.
"""

from __future__ import annotations

from devices.serial.board import EmulatedBoard
from devices.serial.port import PortGone


class VirtualClock:
    def __init__(self, t_s: float = 0.0) -> None:
        self.t_s = t_s

    def __call__(self) -> float:
        return self.t_s

    def advance(self, dt_s: float) -> None:
        self.t_s += dt_s


class VirtualPort:
    def __init__(self, board: EmulatedBoard, clock: VirtualClock, origin_s: float = 0.0) -> None:
        """``origin_s``: the clock's time at the board's true time 0 (when it was powered up)."""
        self.board = board
        self.clock = clock
        self.origin_s = origin_s
        if not board.plugged(self.t_s):
            raise PortGone("the board's cable is out")
        self.closed = False
        #: Everything the host wrote, for tests.
        self.written = bytearray()

    @property
    def t_s(self) -> float:
        """The board's true time."""
        return self.clock.t_s - self.origin_s

    def _check(self) -> None:
        if self.closed:
            raise PortGone("the port is closed")
        if not self.board.plugged(self.t_s):
            self.board.advance(self.t_s)
            raise PortGone("the board's cable is out")

    def read(self) -> bytes:
        self._check()
        self.board.advance(self.t_s)
        return self.board.take_output()

    def write(self, data: bytes) -> bool:
        self._check()
        self.written += data
        self.board.receive(self.t_s, data)
        return True

    def wait(self, timeout_s: float) -> None:
        self.clock.advance(timeout_s)

    def close(self) -> None:
        if not self.closed:
            self.closed = True
            self.board.link_lost()
