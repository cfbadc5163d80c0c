"""``haptinet bench device`` in virtual time: the host's exact work per frame, and its round trip.

The driver runs over a replay of what a :class:`~devices.serial.virtual_port.VirtualPort` board
sent it in a first, recorded run: the host's work is then exactly the work of a real session
tick for tick, and the board's own simulation is not charged to the host. The replay is checked
to make the host write, byte for byte, what it wrote to the recorded board.
"""

from __future__ import annotations

import time
from array import array
from collections.abc import Callable
from typing import Any

from bench.device_host import (
    PERIOD_S,
    TIMED,
    Meter,
    TimedPort,
    force,
    instrument,
    load_calibration,
    parts_table,
    round_trips,
    rtt_figures,
)
from devices.agent.device_spec import parse_device_spec
from devices.driver_check import check_setup
from devices.serial import protocol as p
from devices.serial.board import BoardConfig, EmulatedBoard
from devices.serial.driver import SerialDriver
from devices.serial.port import Port
from devices.serial.virtual_port import VirtualClock, VirtualPort


def homed_board(config: BoardConfig) -> EmulatedBoard:
    """A board homed at mid travel, its session closed again (as ``calibrate`` leaves it)."""
    board = EmulatedBoard(config)
    board.receive(0.0, p.Hello(p.PROTOCOL_VERSION).encode())
    board.advance(0.0015)
    board.receive(0.0015, p.Home(0).encode())
    board.advance(0.002)
    board.take_output()
    board.link_lost()
    return board


class RecordingPort:
    """A virtual board's port that keeps what each read returned and what the host wrote."""

    def __init__(self, port: VirtualPort) -> None:
        self.port = port
        self.reads: list[bytes] = []
        self.written = bytearray()

    def read(self) -> bytes:
        data = self.port.read()
        self.reads.append(data)
        return data

    def write(self, data: bytes) -> bool:
        self.written += data
        return self.port.write(data)

    def wait(self, timeout_s: float) -> None:
        self.port.wait(timeout_s)

    def close(self) -> None:
        self.port.close()


class ReplayPort:
    """The recorded reads again, in order; writes are kept to compare, and go nowhere."""

    def __init__(self, reads: list[bytes], clock: VirtualClock) -> None:
        self._reads = iter(reads)
        self.clock = clock
        self.written = bytearray()

    def read(self) -> bytes:
        data = next(self._reads, None)
        if data is None:
            raise RuntimeError("the replayed driver read more often than the recorded one")
        return data

    def write(self, data: bytes) -> bool:
        self.written += data
        return True

    def wait(self, timeout_s: float) -> None:
        self.clock.advance(timeout_s)

    def close(self) -> None:
        pass


def _virtual_driver(clock: VirtualClock, open_port: Callable[[], Port]) -> SerialDriver:
    driver = SerialDriver(
        parse_device_spec("serial:/dev/virtual"),
        open_port=open_port,
        clock=clock,
        sleep=clock.advance,
        calibration=load_calibration,
        warn=lambda _text: None,
    )
    driver.prepare(check_setup())
    if not driver.motor_on:
        raise RuntimeError(f"the virtual board's motor did not come on: {driver.refusal}")
    return driver


def virtual_cost(ticks: int, repeats: int, warm: int = 200) -> dict[str, Any]:
    """Host CPU per tick over a replayed virtual session; the round trip in virtual time."""
    clock = VirtualClock()
    board = homed_board(BoardConfig())
    rec: list[RecordingPort] = []

    def open_recorded() -> Port:
        rec.append(RecordingPort(VirtualPort(board, clock, -0.0025)))
        return rec[-1]

    driver = _virtual_driver(clock, open_recorded)
    t_start = clock.t_s
    driver.host.record = []
    sends: list[tuple[int, float]] = []
    rx: list[tuple[float, p.State]] = []
    seen = 0
    for k in range(warm + ticks):
        clock.advance(PERIOD_S)
        driver.device.read()
        record = driver.host.record
        rx += [(driver.host.state_rx_s, st) for st in record[seen:]]
        seen = len(record)
        driver.device.command_force(force(k))
        sends.append((driver.host.command_seq, clock.t_s))
    (recorded,) = rec
    rt = round_trips(sends[warm:], rx)
    counts = driver.counts()

    def replay() -> tuple[SerialDriver, ReplayPort, VirtualClock]:
        c = VirtualClock()
        port = ReplayPort(recorded.reads, c)
        d = _virtual_driver(c, lambda: port)
        for k in range(warm):
            c.advance(PERIOD_S)
            d.device.read()
            d.device.command_force(force(k))
        assert abs(c.t_s - (t_start + warm * PERIOD_S)) < 1e-9
        return d, port, c

    def finish(port: ReplayPort) -> None:
        if bytes(port.written) != bytes(recorded.written):
            raise RuntimeError("the replayed driver wrote other bytes than the recorded one")

    totals: list[float] = []
    for _ in range(repeats):
        d, port, c = replay()
        read, command = d.device.read, d.device.command_force
        cpu = time.process_time
        t0 = cpu()
        for k in range(warm, warm + ticks):
            c.t_s += PERIOD_S
            read()
            command(force(k))
        t1 = cpu()
        # The harness alone: the same loop over do-nothing calls.
        nop_read: Callable[[], object] = lambda: None  # noqa: E731
        nop_cmd: Callable[[float], None] = lambda _f: None  # noqa: E731
        c2 = VirtualClock()
        t2 = cpu()
        for k in range(warm, warm + ticks):
            c2.t_s += PERIOD_S
            nop_read()
            nop_cmd(force(k))
        t3 = cpu()
        totals.append(((t1 - t0) - (t3 - t2)) / ticks * 1e6)
        finish(port)
    # A third kind of run, instrumented, for the parts.
    meter = Meter()
    c = VirtualClock()
    port = ReplayPort(recorded.reads, c)
    timed = TimedPort(port, meter, c)
    d = _virtual_driver(c, lambda: timed)
    for k in range(warm):
        c.advance(PERIOD_S)
        d.device.read()
        d.device.command_force(force(k))
    instrument(d, meter)
    meter.take()
    per_tick = {k: array("q") for k in TIMED}
    total_ns = array("q")
    clock_ns = time.perf_counter_ns
    for k in range(warm, warm + ticks):
        c.t_s += PERIOD_S
        w0 = clock_ns()
        d.device.read()
        d.device.command_force(force(k))
        total_ns.append(clock_ns() - w0)
        for name, v in meter.take().items():
            per_tick[name].append(v)
    finish(port)
    return {
        "ticks": ticks,
        "repeats": repeats,
        "cpu_us_per_tick": round(min(totals), 2),
        "cpu_us_per_tick_runs": [round(t, 2) for t in totals],
        "parts": parts_table(per_tick, total_ns),
        "round_trip": rtt_figures(rt, len(sends) - warm),
        "counts": counts,
        "bytes_per_tick": {
            "read": round(sum(len(b) for b in recorded.reads) / len(recorded.reads), 1),
            "written": round(len(recorded.written) / (warm + ticks), 1),
        },
    }
