"""``haptinet bench device``, live: the serial driver against the emulator process on a real pty.

One scenario is one emulator process (``python -m devices.serial.emulator``, bounded by its own
``--seconds`` and terminated at the end), homed at mid travel by a bare host session, then the
agent's driver on it through pyserial and ``os.read``/``os.write``:

1. ``loop``: the agent's 1 kHz loop in miniature — a tick per millisecond of wall time, each
   ``device.read()`` then ``device.command_force(±1 N)`` — with each tick's CPU
   (``time.thread_time_ns``), its parts (:mod:`bench.device_host`) and, per command, the round
   trip as the driver sees it: from just after the command's write to the tick whose read
   brings the first state with ``cmd_seq ≥ k`` (the driver's clock; quantised by its 1-ms tick),
   and the board's own age of command k in that state (the board's clock).
2. ``polled``: the link's round trip without the tick's quantisation — a zero-force command,
   then the driver reads as soon as the port has bytes (``select``) until a state carries it.
"""

from __future__ import annotations

import contextlib
import os
import select
import subprocess
import sys
import time
from array import array
from collections.abc import Iterator
from typing import Any, Final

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
    spread,
)
from bench.loop_procs import set_fifo
from devices.agent.device_spec import parse_device_spec
from devices.driver_check import check_setup
from devices.serial import protocol as p
from devices.serial.commission import ConsoleOperator, SerialLink, Session
from devices.serial.driver import SerialDriver
from devices.serial.port import Port, SerialPort

#: Longest wait for the emulator's port line, the driver's handshake, the homing.
PATIENCE_S: Final = 20.0
#: The polled round trip gives up on a command after this long (a lost frame): with the pause
#: between pings, well inside the driver's 10-ms board watchdog, which a longer gap would trip.
PING_TIMEOUT_S: Final = 0.005
#: SCHED_FIFO priorities with ``realtime``: the agent's loop asks for 80; the board sits above.
HOST_PRIORITY: Final = 80
BOARD_PRIORITY: Final = 81


@contextlib.contextmanager
def emulator(seconds: float, corrupt: float, seed: int, sched: dict[str, str]) -> Iterator[str]:
    """The emulator process on a pty; yields its port. Killed at the end, whatever happened.

    With ``sched`` (``realtime``) the emulator runs at SCHED_FIFO above the host's loop: a
    real board has a processor of its own, which the host's load never delays; a starved
    emulator would measure this shared VM, not the link (its 64-byte send budget per wake-up
    then backs frames up by hundreds of milliseconds).
    """
    proc = subprocess.Popen(
        [sys.executable, "-m", "devices.serial.emulator", "--seconds", f"{seconds:g}",
         "--seed", str(seed), "--corrupt", f"{corrupt:g}"],
        stdout=subprocess.PIPE,
        stderr=subprocess.DEVNULL,
        text=True,
    )  # fmt: skip
    try:
        if "emulator" in sched:
            sched["emulator"] = set_fifo(proc.pid, BOARD_PRIORITY)
        assert proc.stdout is not None
        ready, _, _ = select.select([proc.stdout], [], [], PATIENCE_S)
        path = proc.stdout.readline().strip() if ready else ""
        if not path.startswith("/dev/"):
            raise RuntimeError(f"the emulator did not print its port within {PATIENCE_S:g} s")
        yield path
    finally:
        proc.terminate()
        try:
            proc.wait(timeout=10)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait(timeout=10)


def home(path: str) -> None:
    """Home the encoder at mid travel, as ``haptinet device calibrate`` leaves the board."""
    link = SerialLink(path)
    try:
        session = Session(link, ConsoleOperator(yes=True, out=lambda _text: None))
        session.handshake()
        session.require(p.Home(0))
    finally:
        link.close()


class Pacer:
    """A tick per millisecond of wall time; a late tick runs late (no burst beyond 50 ms)."""

    def __init__(self) -> None:
        self.next = time.monotonic()
        self.late = 0

    def wait(self) -> None:
        self.next += PERIOD_S
        delay = self.next - time.monotonic()
        if delay > 0:
            time.sleep(delay)
        elif delay < -PERIOD_S:
            self.late += 1
            if delay < -0.05:
                self.next = time.monotonic()


def scenario(
    seconds: float, corrupt: float, seed: int, pings: int, realtime: bool = True
) -> dict[str, Any]:
    """One emulator, ``seconds`` of paced ticks, then ``pings`` polled round trips.

    ``realtime``: the emulator and this thread's driver loop at SCHED_FIFO (the agent's loop
    asks for it too, ``--realtime auto``); this thread is back at SCHED_OTHER afterwards.
    """
    sched = {"emulator": "off", "host_loop": "off"} if realtime else {}
    with emulator(seconds + 30.0, corrupt, seed, sched) as path:
        home(path)
        try:
            if realtime:
                sched["host_loop"] = set_fifo(0, HOST_PRIORITY)
            row = _drive(path, seconds, pings)
        finally:
            if realtime:
                with contextlib.suppress(OSError):
                    os.sched_setscheduler(0, os.SCHED_OTHER, os.sched_param(0))
    row["sched_fifo"] = sched or {"emulator": "off", "host_loop": "off"}
    return row


def _drive(path: str, seconds: float, pings: int) -> dict[str, Any]:
    spec = parse_device_spec(f"serial:{path}")
    meter = Meter()
    warnings: list[str] = []

    def open_port() -> Port:
        return TimedPort(SerialPort(spec.path, spec.baud), meter)

    driver = SerialDriver(
        spec,
        open_port=open_port,
        calibration=load_calibration,
        warn=warnings.append,
        connect_timeout_s=PATIENCE_S,
    )
    try:
        driver.prepare(check_setup())
        if not driver.motor_on:
            raise RuntimeError(
                f"the emulator's motor did not come on: {driver.refusal or '; '.join(warnings)}"
            )
        # What is measured starts here: every state from now on is kept, and the counters'
        # growth is compared with them (the state before is where the sequence span starts).
        before = driver.host.state
        driver.host.record = []
        counts0 = driver.counts()
        loop = _loop(driver, meter, seconds)
        polled = _polled(driver, pings)
        counts1 = driver.counts()
        record = driver.host.record
        ports_lost = driver.host.counters.ports_lost
    finally:
        driver.shutdown()
    measured = {key: counts1[key] - counts0[key] for key in counts1}
    span = (record[-1].seq - before.seq) & 0xFFFFFFFF if record and before is not None else 0
    return {
        "port": path,
        **loop,
        "polled": polled,
        # From the start of the loop to the end of the polled round trips.
        "measured_counts": measured,
        "states_recorded": len(record),
        "state_seq_span": span,
        "ports_lost": ports_lost,
        "session_counts": counts1,
        "warnings": warnings,
    }


def _loop(driver: SerialDriver, meter: Meter, seconds: float) -> dict[str, Any]:
    host, device = driver.host, driver.device
    instrument(driver, meter)
    counts0 = driver.counts()
    sends: list[tuple[int, float]] = []
    rx: list[tuple[float, p.State]] = []
    per_tick = {k: array("q") for k in TIMED}
    total_ns, cpu_ns = array("q"), array("q")
    wall, thread = time.perf_counter_ns, time.thread_time_ns
    pacer = Pacer()
    seen = 0
    k = 0
    end = time.monotonic() + seconds
    meter.take()
    while time.monotonic() < end:
        instrument(driver, meter)
        c0, w0 = thread(), wall()
        device.read()
        device.command_force(force(k))
        w1, c1 = wall(), thread()
        total_ns.append(w1 - w0)
        cpu_ns.append(c1 - c0)
        for name, v in meter.take().items():
            per_tick[name].append(v)
        port = driver.port
        if isinstance(port, TimedPort):
            record = host.record or []
            if len(record) > seen:
                rx += [(port.read_s, st) for st in record[seen:]]
                seen = len(record)
            if host.command_seq and (not sends or sends[-1][0] != host.command_seq):
                sends.append((host.command_seq, port.write_s))
        k += 1
        pacer.wait()
    counts1 = driver.counts()
    rt = round_trips(sends, rx)
    cpu = sorted(cpu_ns)
    keep = cpu[: max(1, len(cpu) - len(cpu) // 100)]
    return {
        "seconds": seconds,
        "ticks": k,
        "ticks_late_over_1ms": pacer.late,
        "cpu_us_per_tick": {
            "mean": round(sum(keep) / len(keep) / 1e3, 2),
            "p50": round(cpu[len(cpu) // 2] / 1e3, 2),
            "p99": round(cpu[min(len(cpu) - 1, round(0.99 * (len(cpu) - 1)))] / 1e3, 2),
        },
        "parts": parts_table(per_tick, total_ns),
        "round_trip": rtt_figures(rt, len(sends)),
        "loop_counts": {key: counts1[key] - counts0[key] for key in counts1},
    }


def _polled(driver: SerialDriver, pings: int) -> dict[str, Any]:
    """Zero-force commands one at a time, each read back as soon as bytes come."""
    host, device = driver.host, driver.device
    rtts: list[float] = []
    ages: list[float] = []
    lost = 0
    for _ in range(pings):
        device.command_force(0.0)
        port = driver.port
        if not isinstance(port, TimedPort):
            break  # the port was lost
        seq, t_sent = host.command_seq, port.write_s
        deadline = time.monotonic() + PING_TIMEOUT_S
        got: p.State | None = None
        record = host.record if host.record is not None else []
        seen = len(record)
        while got is None and time.monotonic() < deadline and driver.port is port:
            port.wait(0.002)
            device.read()
            for st in record[seen:]:
                if st.cmd_seq >= seq:
                    got = st
                    break
            seen = len(record)
        if got is not None:
            rtts.append((port.read_s - t_sent) * 1e3)
            if got.cmd_seq == seq:
                ages.append(float(got.cmd_age_us))
        if got is None:
            lost += 1
        # The next ping at a random phase of the board's 1-ms tick, the watchdog fed.
        time.sleep(0.0013)
    return {
        "pings": pings,
        "unanswered": lost,
        "host_ms": spread(rtts),
        "board_age_us": spread(ages, 1),
    }
