"""A host for the emulated board in virtual time: send, run ticks, collect what came back."""

from __future__ import annotations

from collections.abc import Callable

from devices.serial import protocol as p
from devices.serial.board import BoardConfig, EmulatedBoard, FaultKnobs


class VHost:
    def __init__(self, board: EmulatedBoard) -> None:
        self.board = board
        self.decoder = p.Decoder()
        self.k = 0  # board ticks run so far
        self.received: list[p.Message] = []
        self.seq = 0

    @property
    def t(self) -> float:
        # Just after the last tick, so what is sent now arrives before the next one.
        return self.board.tick_time_s(self.k) + 1e-7

    def send(self, *msgs: p.Message) -> None:
        self.board.receive(self.t, b"".join(m.encode() for m in msgs))
        self._collect()

    def force(self, force_n: float) -> int:
        self.seq += 1
        self.send(p.ForceCommand(self.seq, force_n))
        return self.seq

    def run(self, ticks: int, each: Callable[[VHost], None] | None = None) -> None:
        for _ in range(ticks):
            if each is not None:
                each(self)
            self.k += 1
            self.board.advance(self.t)
            self._collect()

    def _collect(self) -> None:
        self.received += self.decoder.feed(self.board.take_output())

    def states(self) -> list[p.State]:
        return [m for m in self.received if isinstance(m, p.State)]

    def acks(self) -> list[p.Ack]:
        return [m for m in self.received if isinstance(m, p.Ack)]

    def last_ack(self) -> p.Ack:
        return self.acks()[-1]

    def clear(self) -> None:
        self.received.clear()

    def handshake(self) -> p.Info:
        self.send(p.Hello(p.PROTOCOL_VERSION))
        self.run(1)
        infos = [m for m in self.received if isinstance(m, p.Info)]
        assert infos, "no Info in answer to Hello"
        return infos[-1]

    def enable(self, flags: int = 0) -> p.Ack:
        self.send(p.Enable(flags))
        return self.last_ack()


def make(knobs: FaultKnobs | None = None, **cfg: object) -> VHost:
    config = BoardConfig(knobs=knobs or FaultKnobs(), **cfg)  # type: ignore[arg-type]
    return VHost(EmulatedBoard(config))
