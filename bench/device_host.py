"""``haptinet bench device``: the host side's cost per frame, and the round-trip arithmetic.

What a tick of the serial driver costs (``device.read()`` then ``device.command_force(f)``, as the
agent's 1 kHz loop calls them), split into parts by ``perf_counter_ns`` timers put around the
driver's own objects for the bench only (nothing in ``devices/`` is instrumented):

* ``port_read``: the port's read (``os.read`` on a real port);
* ``decode``: the protocol decoder (COBS, CRC, unpack) over the bytes that came;
* ``encode``: the force command numbered and encoded (``BoardHost.command``);
* ``port_write``: the port's write (``os.write`` on a real port);
* ``host``: the rest — the session state machine, the staleness fade, the reading in SI units.

The virtual-time measurement is :mod:`bench.device_virtual`, the live one :mod:`bench.device_live`.
"""

from __future__ import annotations

import math
import time
from array import array
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any, Final

from devices.serial import protocol as p
from devices.serial.board_model import CalibrationLike
from devices.serial.calibration import Calibration
from devices.serial.driver import SerialDriver
from devices.serial.firmware import BoardIdentity
from devices.serial.port import Port

TIMED: Final = ("port_read", "decode", "encode", "port_write")
PARTS: Final = ("port_read", "decode", "host", "encode", "port_write")
PART_NAMES: Final = {
    "port_read": "port read (os.read)",
    "decode": "decode (COBS + CRC + unpack)",
    "host": "host state machine + fade + SI reading",
    "encode": "encode the force command",
    "port_write": "port write (os.write)",
}
PERIOD_S: Final = 0.001


def calibration(serial: int = 1) -> Calibration:
    """The emulator's nominal truth as its calibration (what ``calibrate`` finds, near enough)."""
    ident = BoardIdentity()
    return Calibration(
        serial_number=str(serial),
        device_id=ident.device_id,
        created="2026-12-16",
        travel_m=0.60,
        counts_per_m=ident.encoder_counts_per_m,
        force_offset_n=1.5,
        force_gain=1.03,
        coulomb_n=1.0,
        viscous_n_s_m=2.0,
    )


def load_calibration(serial: str) -> CalibrationLike:
    """Every board of the bench is the emulator's board 1 (no calibration file is written)."""
    return calibration(int(serial))


def force(k: int) -> float:
    """±1 N in a 16-tick cycle: zero mean, so the free handle (hand off) rocks in place."""
    return 1.0 if k % 16 < 8 else -1.0


class Meter:
    """Nanoseconds per timed part, since the last :meth:`take`."""

    def __init__(self) -> None:
        self.ns = dict.fromkeys(TIMED, 0)

    def wrap(self, name: str, fn: Callable[..., Any]) -> Callable[..., Any]:
        ns = self.ns
        clock = time.perf_counter_ns

        def timed(*args: Any) -> Any:
            t0 = clock()
            out = fn(*args)
            ns[name] += clock() - t0
            return out

        return timed

    def take(self) -> dict[str, int]:
        out = dict(self.ns)
        for k in self.ns:
            self.ns[k] = 0
        return out


class TimedPort:
    """A port whose reads and writes are charged to the meter, with when they happened.

    ``read_s`` is taken after a read returned and ``write_s`` before a write began, on the
    driver's clock: a round trip between them can only come out longer than the link's, never
    shorter, whenever this process is preempted.
    """

    def __init__(self, port: Port, meter: Meter, clock: Callable[[], float] = time.monotonic):
        self.port = port
        self._ns = meter.ns
        self._clock = clock
        self.read_s = -math.inf
        self.write_s = -math.inf

    def read(self) -> bytes:
        t0 = time.perf_counter_ns()
        data = self.port.read()
        self._ns["port_read"] += time.perf_counter_ns() - t0
        self.read_s = self._clock()
        return data

    def write(self, data: bytes) -> bool:
        self.write_s = self._clock()
        t0 = time.perf_counter_ns()
        ok = self.port.write(data)
        self._ns["port_write"] += time.perf_counter_ns() - t0
        return ok

    def wait(self, timeout_s: float) -> None:
        self.port.wait(timeout_s)

    def close(self) -> None:
        self.port.close()


def instrument(driver: SerialDriver, meter: Meter) -> None:
    """Time the driver's decoder and command encoding (again after a reopen made a new decoder)."""
    host = driver.host
    if getattr(host.decoder, "_bench_timed", False):
        return
    dec = host.decoder
    dec.feed = meter.wrap("decode", dec.feed)  # type: ignore[method-assign]
    dec._bench_timed = True  # type: ignore[attr-defined]
    if not getattr(host, "_bench_timed", False):
        host.command = meter.wrap("encode", host.command)  # type: ignore[method-assign]
        host._bench_timed = True  # type: ignore[attr-defined]


def pct(values: Sequence[float], q: float) -> float:
    """The ``q`` quantile (nearest rank) of ``values``."""
    vals = sorted(values)
    if not vals:
        return float("nan")
    i = min(len(vals) - 1, max(0, round(q * (len(vals) - 1))))
    return vals[i]


def spread(values: Sequence[float], digits: int = 3) -> dict[str, Any]:
    return {
        "n": len(values),
        "p50": round(pct(values, 0.5), digits),
        "p99": round(pct(values, 0.99), digits),
        "max": round(max(values), digits) if values else None,
        "min": round(min(values), digits) if values else None,
    }


def parts_table(per_tick: dict[str, array[int]], total_ns: array[int]) -> dict[str, Any]:
    """Per part: mean µs a tick (slowest 1 % of ticks dropped) and the median tick's."""
    n = len(total_ns)
    order = sorted(range(n), key=total_ns.__getitem__)
    keep = order[: max(1, n - n // 100)]
    host = array("q", (total_ns[i] - sum(per_tick[k][i] for k in TIMED) for i in range(n)))
    cols = {**per_tick, "host": host}
    return {
        "mean_us": {k: round(sum(cols[k][i] for i in keep) / len(keep) / 1e3, 2) for k in PARTS},
        "median_us": {k: round(pct(cols[k], 0.5) / 1e3, 2) for k in PARTS},
        "tick_wall_us": {
            "mean": round(sum(total_ns[i] for i in keep) / len(keep) / 1e3, 2),
            "p50": round(pct(total_ns, 0.5) / 1e3, 2),
            "p99": round(pct(total_ns, 0.99) / 1e3, 2),
        },
    }


@dataclass
class RoundTrips:
    """Per command k: host send → first state with ``cmd_seq ≥ k``; the board's age of k."""

    rtt_s: dict[int, float]
    age_us: dict[int, int]
    unanswered: int


def round_trips(
    sends: Sequence[tuple[int, float]], rx: Sequence[tuple[float, p.State]]
) -> RoundTrips:
    """``sends``: (seq, host time of its write) in order; ``rx``: (host time of the read that
    brought it, state) in order of arrival."""
    rtt: dict[int, float] = {}
    age: dict[int, int] = {}
    sent = {seq for seq, _ in sends}
    i = 0
    for t_rx, st in rx:
        c = st.cmd_seq
        while i < len(sends) and sends[i][0] <= c:
            seq, t_send = sends[i]
            rtt[seq] = t_rx - t_send
            i += 1
        if c in sent and c not in age:
            # The first state that carries command c: how long the board had had it then.
            age[c] = st.cmd_age_us
    return RoundTrips(rtt, age, len(sends) - i)


def rtt_figures(rt: RoundTrips, sent: int) -> dict[str, Any]:
    rtt_ms = [v * 1e3 for v in rt.rtt_s.values()]
    ages = [float(a) for a in rt.age_us.values()]
    both = [k for k in rt.age_us if k in rt.rtt_s]
    return {
        "commands_sent": sent,
        "commands_answered": len(rt.rtt_s),
        "commands_unanswered_at_end": rt.unanswered,
        "commands_carried_exactly": len(rt.age_us),
        "host_ms": spread(rtt_ms),
        "board_age_us": spread(ages, 1),
        # Physics, not speed: the board had command k for no longer than the host waited for it.
        "board_age_within_host_rtt": all(rt.age_us[k] <= rt.rtt_s[k] * 1e6 + 2.0 for k in both),
    }
