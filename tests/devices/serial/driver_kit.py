"""What the serial driver's tests share: a calibration, the emulator process, a paced tick loop.

Waits are bounded generously and a bound reached fails the test; nothing asserts how fast this
shared machine runs: every figure checked is in frames, states, commands or ticks.
"""

from __future__ import annotations

import os
import select
import subprocess
import sys
import time
import tty
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from pathlib import Path

from devices.agent.device_spec import parse_device_spec
from devices.serial import protocol as p
from devices.serial.board import BoardConfig, EmulatedBoard
from devices.serial.board_model import CalibrationLike, CalibrationMissing
from devices.serial.calibration import Calibration
from devices.serial.driver import SerialDriver
from devices.serial.firmware import BoardIdentity
from devices.serial.port import Port
from devices.serial.virtual_port import VirtualClock, VirtualPort
from devices.simulated_robot import RobotParams

PATIENCE_S = 20.0
_TYPE_CODE = {cls: code for code, (cls, _size) in p.MESSAGE_TYPES.items()}


def _code(msg: p.Message) -> int:
    return _TYPE_CODE[type(msg)]


IDENT = BoardIdentity()


def calibration(serial: int = 1, device_id: str = IDENT.device_id) -> Calibration:
    """The emulator's nominal truth as a calibration (what calibrate would find, near enough)."""
    return Calibration(
        serial_number=str(serial),
        device_id=device_id,
        created="2026-12-16",
        travel_m=0.60,
        counts_per_m=IDENT.encoder_counts_per_m,
        force_offset_n=1.5,
        force_gain=1.03,
        coulomb_n=RobotParams().belt_coulomb_n,
        viscous_n_s_m=RobotParams().belt_viscous_n_s_per_m,
    )


def loader(*cals: Calibration) -> Callable[[str], CalibrationLike]:
    by_serial = {c.serial_number: c for c in cals}

    def load(serial: str) -> CalibrationLike:
        if serial not in by_serial:
            raise CalibrationMissing(f"Board {serial} has no calibration (a test's fake)")
        return by_serial[serial]

    return load


# -- virtual time ---------------------------------------------------------------------------------
def homed_board(config: BoardConfig, x0_m: float = 0.0) -> EmulatedBoard:
    """A board homed with its handle at ``x0_m`` from mid travel, the session closed again."""
    board = EmulatedBoard(config)
    board.receive(0.0, p.Hello(p.PROTOCOL_VERSION).encode())
    board.advance(0.0015)
    board.receive(0.0015, p.Home(round(x0_m * config.true_counts_per_m)).encode())
    board.advance(0.002)
    board.take_output()
    board.link_lost()
    return board


class VirtualRig:
    """A :class:`SerialDriver` on an emulated board in virtual time."""

    def __init__(
        self,
        config: BoardConfig | None = None,
        spec: str = "serial:/dev/virtual",
        homed: bool = True,
        **kw: object,
    ) -> None:
        self.clock = VirtualClock()
        self.config = config or BoardConfig()
        self.board = homed_board(self.config) if homed else EmulatedBoard(self.config)
        #: The clock's time when :attr:`board` was powered up.
        self.origin_s = -0.0025
        self.ports: list[VirtualPort] = []
        self.warnings: list[str] = []
        self.driver = SerialDriver(
            parse_device_spec(spec),
            open_port=self._open,
            clock=self.clock,
            sleep=self.clock.advance,
            calibration=kw.pop("calibration", loader(calibration())),  # type: ignore[arg-type]
            warn=self.warnings.append,
            **kw,  # type: ignore[arg-type]
        )

    def _open(self) -> VirtualPort:
        port = VirtualPort(self.board, self.clock, self.origin_s)
        self.ports.append(port)
        return port


# -- the emulator process -------------------------------------------------------------------------
@contextmanager
def emulator(*args: str) -> Iterator[tuple[subprocess.Popen[str], str]]:
    proc = subprocess.Popen(
        [sys.executable, "-m", "devices.serial.emulator", "--seconds", "120", *args],
        stdout=subprocess.PIPE,
        stderr=subprocess.DEVNULL,
        text=True,
    )
    try:
        assert proc.stdout is not None
        path = proc.stdout.readline().strip()
        assert path.startswith("/dev/"), path
        yield proc, path
    finally:
        proc.terminate()
        proc.wait(timeout=10)


def exchange(path: str, *msgs: p.HostMessage) -> list[p.Ack]:
    """Open ``path`` as a bare host: a Hello, then each message in turn with its Ack; close."""
    fd = os.open(path, os.O_RDWR | os.O_NOCTTY | os.O_NONBLOCK)
    acks: list[p.Ack] = []
    try:
        tty.setraw(fd)
        dec = p.Decoder()
        deadline = time.monotonic() + PATIENCE_S
        todo = list(msgs)
        have_info = False
        next_send = 0.0
        while (todo or not have_info) and time.monotonic() < deadline:
            now = time.monotonic()
            if now >= next_send:
                # Hello until an Info, then each message until its Ack (a noisy line loses some).
                os.write(fd, (todo[0] if have_info else p.Hello(p.PROTOCOL_VERSION)).encode())
                next_send = now + 0.1
            if select.select([fd], [], [], 0.01)[0]:
                for msg in dec.feed(os.read(fd, 65536)):
                    if isinstance(msg, p.Info) and not have_info:
                        have_info, next_send = True, 0.0
                    elif isinstance(msg, p.Ack) and todo and msg.of_type == _code(todo[0]):
                        acks.append(msg)
                        todo.pop(0)
                        next_send = 0.0
        assert have_info and not todo, f"the board on {path} did not answer {todo}"
    finally:
        os.close(fd)
    return acks


def home(path: str, count: int = 0) -> None:
    """Home the board on ``path`` as ``haptinet device calibrate`` leaves it (0: mid travel)."""
    (ack,) = exchange(path, p.Home(count))
    assert ack.result == p.ACK_OK, ack


class RecordingPort:
    """A port that keeps a copy of every byte the host wrote."""

    def __init__(self, port: Port) -> None:
        self.port = port
        self.written = bytearray()

    def read(self) -> bytes:
        return self.port.read()

    def write(self, data: bytes) -> bool:
        self.written += data
        return self.port.write(data)

    def wait(self, timeout_s: float) -> None:
        self.port.wait(timeout_s)

    def close(self) -> None:
        self.port.close()


def save_calibration_dir(directory: Path, *cals: Calibration) -> Path:
    from devices.serial.calibration import save_calibration

    for cal in cals:
        save_calibration(cal, directory)
    return directory


@contextmanager
def host_at_fifo(priority: int = 80) -> Iterator[None]:
    """This thread at SCHED_FIFO ``priority`` (the agent's loop asks for 80), back to normal
    after: the driver's tick loop here stands in for the agent's real-time loop, so a busy
    machine does not starve it into tripping the board's 10-ms watchdog the test is not about.
    Without the rights the loop runs at normal priority (said on stderr)."""
    try:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(priority))
        granted = True
    except OSError as exc:
        print(f"driver_kit: SCHED_FIFO refused ({exc}): the host loop may starve", file=sys.stderr)
        granted = False
    try:
        yield
    finally:
        if granted:
            os.sched_setscheduler(0, os.SCHED_OTHER, os.sched_param(0))


class Ticker:
    """The agent's loop in miniature: a tick every 1 ms of wall time (late ones run late)."""

    def __init__(self) -> None:
        self.k = 0
        self._next = time.monotonic()

    def wait(self) -> None:
        self._next += 0.001
        delay = self._next - time.monotonic()
        if delay > 0:
            time.sleep(delay)
        elif delay < -0.05:
            self._next = time.monotonic()  # far behind: no burst of catch-up ticks
        self.k += 1
