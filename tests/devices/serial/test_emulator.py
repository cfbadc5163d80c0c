"""The emulator process on a real pseudo-terminal, driven with plain ``os.read``/``os.write``.

Everything asserted is in messages and sequence numbers, never in wall-clock time: the host side
here is a test loop on a shared machine and may be late by any amount.
"""

from __future__ import annotations

import errno
import itertools
import os
import select
import subprocess
import sys
import time
import tty
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any, TypeVar

import pytest

from devices.serial import protocol as p
from devices.serial.emulator import build_parser

M = TypeVar("M", bound=tuple[Any, ...])

#: Generous bounds on how long the test waits for something; reaching one fails the test.
PATIENCE_S = 20.0


class Host:
    def __init__(self, path: str) -> None:
        self.fd = os.open(path, os.O_RDWR | os.O_NOCTTY | os.O_NONBLOCK)
        tty.setraw(self.fd)
        self.decoder = p.Decoder()
        self.received: list[p.Message] = []
        self.seq = 0
        self.hung_up = False

    def send(self, *msgs: p.Message) -> None:
        data = b"".join(m.encode() for m in msgs)
        while data:
            select.select([], [self.fd], [], 1.0)
            n = os.write(self.fd, data)
            data = data[n:]

    def pump(self, timeout_s: float = 0.005) -> list[p.Message]:
        new: list[p.Message] = []
        r, _, _ = select.select([self.fd], [], [], timeout_s)
        if r:
            try:
                data = os.read(self.fd, 65536)
            except OSError as e:
                if e.errno != errno.EIO:
                    raise
                data = b""
            # Readable with nothing to read: the other side is gone (pyserial says "device
            # reports readiness to read but returned no data").
            self.hung_up = not data
            new = self.decoder.feed(data)
            self.received += new
        return new

    def until(
        self,
        cls: type[M],
        where: Callable[[M], bool] | None = None,
        each: Callable[[], None] | None = None,
        **fields: int,
    ) -> M:
        """The next message of type ``cls`` with these fields (and ``where``), pumping meanwhile."""
        deadline = time.monotonic() + PATIENCE_S
        while time.monotonic() < deadline:
            if each is not None:
                each()
            for m in self.pump():
                if (
                    isinstance(m, cls)
                    and all(getattr(m, k) == v for k, v in fields.items())
                    and (where is None or where(m))
                ):
                    return m
        raise AssertionError(f"the emulator never sent the {cls.__name__} awaited")

    def close(self) -> None:
        os.close(self.fd)


@pytest.fixture
def emulator() -> Iterator[tuple[subprocess.Popen[str], str]]:
    proc = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "devices.serial.emulator",
            "--seconds",
            "120",
            "--serial-number",
            "7",
            "--person",
            "healthy",
        ],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    assert proc.stdout is not None
    path = proc.stdout.readline().strip()
    try:
        assert path.startswith("/dev/"), path
        yield proc, path
    finally:
        proc.terminate()
        proc.wait(timeout=10)


def test_handshake_enable_and_the_applied_force_follows_the_command(
    emulator: tuple[subprocess.Popen[str], str],
) -> None:
    _, path = emulator
    host = Host(path)
    try:
        host.send(p.Hello(p.PROTOCOL_VERSION))
        info = host.until(p.Info)
        assert (info.protocol_version, info.serial_number, info.state_rate_hz) == (1, 7, 1000)
        # The longest watchdog: this test loop is not a real-time host.
        host.send(p.Configure(20.0, 2000.0, 100_000, 255))
        host.until(p.Ack, of_type=p.T_CONFIGURE, result=p.ACK_OK)
        inactive = [host.until(p.State) for _ in range(20)]
        assert all(s.applied_force_n == 0.0 and not s.status & p.ST_ACTIVE for s in inactive)

        host.send(p.Enable())
        host.until(p.Ack, of_type=p.T_ENABLE, result=p.ACK_OK)
        # Alternating pushes, so the handle (held by a person who yields to it) stays near the
        # middle however slowly this loop runs; then zero.
        plan = ([4.0] * 20 + [-4.0] * 40 + [4.0] * 20) * 3 + [0.0] * 30
        sent: dict[int, float] = {}

        def command() -> None:
            # The next command once the last is in effect, as a driver answering each state would.
            last = next((m for m in reversed(host.received) if isinstance(m, p.State)), None)
            if len(sent) < len(plan) and last is not None and last.cmd_seq == host.seq:
                host.seq += 1
                sent[host.seq] = plan[host.seq - 1]
                host.send(p.ForceCommand(host.seq, sent[host.seq]))

        host.received.clear()
        host.until(p.State, each=command, cmd_seq=len(plan))
        for _ in range(10):
            host.until(p.State)
    finally:
        host.close()

    states = [m for m in host.received if isinstance(m, p.State) and m.cmd_seq in sent]
    assert host.decoder.stats.corrupt == 0
    assert all(b.seq > a.seq for a, b in itertools.pairwise(states))
    # Each state's applied force moves toward the command in effect by at most the slew limit
    # per elapsed tick (device time), and settles on it.
    for a, b in itertools.pairwise(states):
        ticks = (b.time_us - a.time_us) // 1000
        target = sent[b.cmd_seq]
        assert abs(b.applied_force_n - a.applied_force_n) <= 2.0 * ticks + 1e-6
        assert abs(b.applied_force_n - target) <= abs(a.applied_force_n - target) + 1e-6
    for level in (4.0, -4.0, 0.0):
        held = [s for s in states if sent[s.cmd_seq] == level]
        assert held and held[-1].applied_force_n == level
    off = [s for s in states if not s.status & p.ST_ACTIVE or s.faults]
    assert not off, off[:3]
    # The round trip is measurable: a command's age is on the device's clock, growing tick by
    # tick with its time while the command is in effect, and saturating at 0xFFFF (a command
    # older than 65 ms, when this loaded test process paused between commands).
    assert all(0 <= s.cmd_age_us <= 0xFFFF for s in states)
    assert any(s.cmd_age_us < 0xFFFF for s in states)
    for a, b in itertools.pairwise(states):
        if a.cmd_seq == b.cmd_seq and b.cmd_age_us < 0xFFFF:
            assert b.cmd_age_us - a.cmd_age_us == b.time_us - a.time_us, (a, b)


def test_closing_the_port_is_a_disconnect(emulator: tuple[subprocess.Popen[str], str]) -> None:
    proc, path = emulator
    host = Host(path)
    host.send(p.Hello(p.PROTOCOL_VERSION), p.Configure(20.0, 2000.0, 100_000, 255), p.Enable())
    host.until(p.Ack, of_type=p.T_ENABLE, result=p.ACK_OK)
    host.send(p.ForceCommand(1, 2.0))
    host.until(p.State, where=lambda m: m.applied_force_n == 2.0)
    host.close()
    assert proc.stderr is not None
    err = proc.stderr.fileno()  # raw reads: a buffered readline could hide a line from select
    seen = b""
    deadline = time.monotonic() + PATIENCE_S
    while b"closed the port" not in seen and time.monotonic() < deadline:
        if select.select([err], [], [], 0.1)[0]:
            seen += os.read(err, 4096)
    assert b"closed the port" in seen
    again = Host(path)
    try:
        # Leftovers in the pty aside, nothing streams until a new handshake...
        for _ in range(20):
            again.pump()
        leftover = len(again.received)
        for _ in range(40):
            again.pump()
        assert len(again.received) == leftover
        again.send(p.Hello(p.PROTOCOL_VERSION))
        again.until(p.Info)
        state = again.until(p.State)
    finally:
        again.close()
    # ...and the motor comes back inactive, with no force.
    assert not state.status & p.ST_ACTIVE and state.applied_force_n == 0.0


def test_unplug_drops_the_port_and_the_board_comes_back_unconfigured(tmp_path: Path) -> None:
    link = tmp_path / "ttyHN0"
    argv = ["--seconds", "60", "--unplug", "2.0:0.5", "--link", str(link)]
    proc = subprocess.Popen(
        [sys.executable, "-m", "devices.serial.emulator", *argv],
        stdout=subprocess.PIPE,
        stderr=subprocess.DEVNULL,
        text=True,
    )
    try:
        assert proc.stdout is not None
        first = proc.stdout.readline().strip()
        assert os.readlink(link) == first
        host = Host(str(link))
        host.send(p.Hello(p.PROTOCOL_VERSION), p.Enable())
        host.until(p.Ack, of_type=p.T_ENABLE, result=p.ACK_OK)
        deadline = time.monotonic() + PATIENCE_S
        while not host.hung_up and time.monotonic() < deadline:
            host.pump(0.05)
        host.close()
        assert host.hung_up  # the cable is out: the port reports it
        assert proc.stdout.readline() == "unplugged\n"
        replug = proc.stdout.readline()
        assert replug.startswith("plugged in again: ")
        second = replug.split(": ", 1)[1].strip()
        assert os.readlink(link) == second
        again = Host(str(link))
        try:
            again.send(p.Hello(p.PROTOCOL_VERSION))
            again.until(p.Info)
            state = again.until(p.State)
        finally:
            again.close()
        assert not state.status & p.ST_ACTIVE and state.applied_force_n == 0.0
    finally:
        proc.terminate()
        proc.wait(timeout=10)


def test_help_names_every_knob() -> None:
    text = build_parser().format_help()
    for knob in ("--drift-ppm", "--corrupt", "--loss", "--stall", "--unplug", "--sensor-drift",
                 "--violate", "--baud", "--link", "watchdog_disabled", "bad_crc"):  # fmt: skip
        assert knob in text


def test_haptinet_device_emulate_hands_its_whole_command_line_to_the_emulator(
    capsys: pytest.CaptureFixture[str],
) -> None:
    from haptinet.cli import main

    with pytest.raises(SystemExit) as exit_:
        main(["device", "emulate", "--help"])
    assert exit_.value.code == 0
    out = capsys.readouterr().out
    assert out.startswith("usage: haptinet device emulate") and "--violate" in out
    with pytest.raises(SystemExit) as bad:
        main(["device", "emulate", "--corrupt", "2"])  # a share must be within 0..1
    assert bad.value.code == 2
