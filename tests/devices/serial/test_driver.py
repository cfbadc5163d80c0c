"""The serial driver against the emulator process on a real pseudo-terminal, fault by fault.

Each test runs the agent's driver as its loop would (read, command, a tick per millisecond of
wall time) and judges it in frames, states, commands and ticks: the board's own states say what
its motor rendered, the driver's counters what it saw. Nothing asserts this machine's speed; a
test loop that runs late only makes more ticks late, which every assertion tolerates.
"""

from __future__ import annotations

import itertools
import time
from collections.abc import Callable, Iterator
from pathlib import Path

import pytest

from devices.agent.device_spec import parse_device_spec
from devices.driver_check import check_setup
from devices.interface import DeviceLimits
from devices.safety import Flag
from devices.serial import protocol as p
from devices.serial.driver import SerialDriver
from devices.serial.port import SerialPort
from tests.devices.serial.driver_kit import (
    PATIENCE_S,
    RecordingPort,
    Ticker,
    calibration,
    emulator,
    exchange,
    home,
    host_at_fifo,
    save_calibration_dir,
)

#: The driver's default watchdog: 10 periods of 1 ms (HostConfig).
WATCHDOG_US = 10_000


@pytest.fixture(autouse=True)
def calibrated(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> Iterator[Path]:
    """Board 1 (every emulator here) has a calibration file, found through the environment."""
    directory = save_calibration_dir(tmp_path / "calibration", calibration(1))
    monkeypatch.setenv("HAPTINET_CALIBRATION_DIR", str(directory))
    yield directory


class Run:
    """One driver on one port, with what it wrote, said and sent, tick by tick.

    The board renders exactly what the host sends; these tests check that the commanded force
    arrives, so the host's friction compensation is off (``friction=0``; it adds a
    velocity-dependent term, tested in ``test_friction.py`` and in the serial trial)."""

    def __init__(self, path: str, options: str = "") -> None:
        spec = parse_device_spec(f"serial:{path},friction=0{options}")
        self.ports: list[RecordingPort] = []
        self.warnings: list[str] = []
        self.sent: list[tuple[int, float]] = []  # (tick, force) as the host queued it

        def open_port() -> RecordingPort:
            port = RecordingPort(SerialPort(spec.path, spec.baud))
            self.ports.append(port)
            return port

        # The board's answer is awaited as long as the test's patience, not the agent's 2 s:
        # on a busy machine the emulator process can take longer to start answering.
        self.driver = SerialDriver(
            spec, open_port=open_port, warn=self.warnings.append, connect_timeout_s=PATIENCE_S
        )
        self.driver.host.record = []
        self.ticker = Ticker()
        host = self.driver.host
        queue = host.command

        def command(force_n: float) -> None:
            self.sent.append((self.ticker.k, force_n))
            queue(force_n)

        host.command = command  # type: ignore[method-assign]

    @property
    def states(self) -> list[p.State]:
        record = self.driver.host.record
        assert record is not None
        return record

    @property
    def written(self) -> bytes:
        return b"".join(bytes(port.written) for port in self.ports)

    def drive(
        self,
        force: Callable[[int], float],
        until: Callable[[], bool],
        each: Callable[[int], None] | None = None,
    ) -> None:
        """Tick (read, command ``force(k)``) until ``until()``; failing after PATIENCE_S."""
        device = self.driver.device
        deadline = time.monotonic() + PATIENCE_S
        with host_at_fifo():
            while not until():
                assert time.monotonic() < deadline, "the awaited condition never came"
                device.read()
                device.command_force(force(self.ticker.k))
                if each is not None:
                    each(self.ticker.k)
                self.ticker.wait()

    def ticks(self, n: int, force: Callable[[int], float] = lambda _k: 0.0) -> None:
        end = self.ticker.k + n
        self.drive(force, lambda: self.ticker.k >= end)

    def board_time_past(self, t_s: float) -> Callable[[], bool]:
        return lambda: bool(self.states) and self.states[-1].time_us > t_s * 1e6


def square(a: float, b: float) -> Callable[[int], float]:
    """``a`` then ``b`` in a 16-tick cycle, times chosen so the mean force is zero: the free
    handle (no hand on it here) rocks in place instead of drifting into an end stop."""
    n_a = round(16 * -b / (a - b))
    return lambda k: a if k % 16 < n_a else b


ENABLE = p.Enable().encode()


def test_handshake_capabilities_and_a_driven_board() -> None:
    with emulator() as (_, path):
        home(path)
        run = Run(path)
        d = run.driver
        assert d.hardware() is None  # no board yet: nothing to tell the records
        dev = d.prepare(check_setup())
        assert dev.enabled and run.warnings == []
        info = d.host.info
        assert info is not None
        assert (info.protocol_version, info.device_id, info.serial_number) == (1, "HN-LIN600", 1)
        # What the records get: the board's model, serial and firmware, the calibration's date.
        assert d.hardware() == ("HN-LIN600", "1", "1.0.0", "2026-12-16")
        assert info.state_rate_hz == 1000 and info.capabilities & p.CAP_TARE
        # The calibration's travel and the hardware's limits are what the safety layer sees.
        assert dev.limits == DeviceLimits(0.30, info.force_limit_n, info.slew_limit_n_per_s)
        run.ticks(400, square(2.5, -1.5))
        readings = [dev.read() for _ in range(1)]
        d.shutdown()
        assert not dev.enabled
    states = run.states
    active = [s for s in states if s.status & p.ST_ACTIVE]
    assert len(active) > 300
    # The commands came back: the board rendered what was sent (within its slew), and each
    # state names a command the host had sent.
    assert {round(s.applied_force_n, 6) for s in active} >= {2.5, -1.5}
    assert all(s.cmd_seq <= d.host.command_seq for s in active)
    assert active[-1].cmd_seq > d.host.command_seq - 50
    assert readings[0].t_s > 0.3 and abs(readings[0].position_m) < 0.05
    # Nothing was lost or corrupted on a clean line.
    assert d.counts()["frames_corrupt"] == 0 and d.counts()["states_out_of_order"] == 0


def test_corrupt_bytes_are_counted_and_no_wrong_value_reaches_the_terminal() -> None:
    # A board at rest, hand off, zero force: every true state has count 0, no applied force, no
    # fault, and its time is 1 ms per sequence number. Any corrupted value that got through would
    # break one of these.
    with emulator("--corrupt", "0.01") as (_, path):
        home(path)
        run = Run(path)
        dev = run.driver.prepare(check_setup())
        assert dev.enabled
        positions: list[float] = []
        run.drive(
            lambda _k: 0.0,
            lambda: len(run.states) >= 1500,
            lambda _k: positions.append(dev.read().position_m),
        )
        counts = run.driver.counts()
        run.driver.shutdown()
    states = run.states
    assert counts["frames_corrupt"] > 100  # ~1 in 3 state frames has a flipped bit
    assert counts["states_lost"] > 100  # a corrupt state is a lost one
    assert all(s.encoder_count == 0 and s.applied_force_n == 0.0 for s in states)
    assert all(s.faults == 0 and s.status & p.ST_CONFIGURED for s in states)
    assert len({s.time_us - 1000 * s.seq for s in states}) == 1
    assert all(a.seq < b.seq for a, b in itertools.pairwise(states))
    assert set(positions) == {0.0}


def test_lost_frames_are_counted_as_gaps_in_the_sequence() -> None:
    with emulator("--loss", "0.05") as (_, path):
        home(path)
        run = Run(path)
        run.driver.prepare(check_setup())
        run.drive(lambda _k: 0.0, lambda: len(run.states) >= 2000)
        counts = run.driver.counts()
        run.driver.shutdown()
    states = run.states
    span = states[-1].seq - states[0].seq + 1
    # Every sequence number is either a state received or a state counted lost.
    assert counts["states"] == len(states)
    assert counts["states_lost"] == span - len(states)
    assert counts["states_lost"] >= 0.02 * span  # 5 % lost by the board (more if this loop lags)
    assert counts["states_out_of_order"] == 0 and counts["frames_corrupt"] == 0


def test_a_50_ms_board_stall_fades_the_force_and_it_comes_back() -> None:
    with emulator("--stall", "2.5:0.05") as (_, path):
        home(path)
        run = Run(path)
        d = run.driver
        d.prepare(check_setup())
        flagged: list[int] = []
        run.drive(
            square(2.5, -1.5),
            run.board_time_past(3.5),
            lambda k: flagged.append(k) if d.device_flags() & Flag.LINK_LOST else None,
        )
        assert d.motor_on
        run.driver.shutdown()
    states = run.states
    # The stall, as the board's own states show it: one sequence step, 50 ms of board time.
    gaps = [(a, b) for a, b in itertools.pairwise(states) if b.seq == a.seq + 1]
    stall = [(a, b) for a, b in gaps if b.time_us - a.time_us >= 45_000]
    assert len(stall) == 1
    _before, after = stall[0]
    # While it lasted the host saw stale data (LINK_LOST) and faded its commands toward zero...
    assert flagged and d.fades >= 1
    faded = [f for _k, f in run.sent if abs(f) < 0.1]
    assert faded
    # ...and afterwards the commands and the board's force are back at full scale.
    assert {f for _k, f in run.sent[-50:]} <= {2.5, -1.5}
    late = [s for s in states if s.time_us > after.time_us + 300_000]
    assert late and all(s.status & p.ST_ACTIVE for s in late)
    assert {round(s.applied_force_n, 6) for s in late} >= {2.5, -1.5}


def test_unplugged_mid_run_motor_off_at_once_and_back_when_the_port_returns(
    tmp_path: Path,
) -> None:
    link = tmp_path / "ttyHN0"
    with emulator("--unplug", "2.5:0.5", "--link", str(link)) as _:
        home(str(link))
        run = Run(str(link))
        d = run.driver
        d.prepare(check_setup())
        ticks: list[tuple[int, bool, bool, int, int]] = []  # k, port open, enabled, flags, sent
        run.drive(
            square(2.5, -1.5),
            lambda: d.host.counters.sessions >= 2 and d.motor_on,
            lambda k: ticks.append(
                (k, d.port is not None, d.device.enabled, d.device_flags(), len(run.sent))
            ),
        )
        run.ticks(300, square(2.5, -1.5))
        assert d.motor_on
        counts = d.counts()
        d.shutdown()
    assert counts["ports_lost"] == 1 and counts["sessions"] == 2
    off = [t for t in ticks if not t[1]]
    assert off, "the driver never saw the port go"
    # From the tick the port went: the motor off, the link flagged, no command sent.
    assert all(not enabled and flags & Flag.LINK_LOST for _k, _o, enabled, flags, _n in off)
    assert len({n for *_rest, n in off}) == 1
    assert any("lost the board's port" in w for w in run.warnings)
    assert any("is back" in w for w in run.warnings)
    assert len(run.ports) == 2
    # The new session: the board active and rendering the commands again.
    assert {round(s.applied_force_n, 6) for s in run.states[-200:]} >= {2.5, -1.5}


def test_a_100_ms_host_stall_is_cut_by_the_boards_own_watchdog() -> None:
    with emulator() as (_, path):
        home(path)
        run = Run(path)
        d = run.driver
        d.prepare(check_setup())
        run.ticks(300, square(2.5, -1.5))
        last_cmd = d.host.command_seq
        time.sleep(0.1)  # the host hangs: no command for 100 ms
        run.ticks(300, square(2.5, -1.5))
        counts = d.counts()
        d.shutdown()
    held = [s for s in run.states if s.cmd_seq == last_cmd]
    assert held[0].applied_force_n != 0.0 and held[0].cmd_age_us < WATCHDOG_US
    # Past the watchdog period (and the one tick it takes to act) the force is zero, said so.
    cut = [s for s in held if s.cmd_age_us > WATCHDOG_US + 1000]
    assert len(cut) >= 50
    assert all(s.applied_force_n == 0.0 and s.status & p.ST_WATCHDOG for s in cut)
    assert counts["watchdog_trips"] >= 1
    # The next command lifts the cut: force again, through the slew limit, board still active.
    after = [s for s in run.states if s.cmd_seq > last_cmd + 50]
    # (A late tick of this test loop may trip the watchdog again; each is lifted the same way.)
    assert after and all(s.status & p.ST_ACTIVE and not s.faults for s in after)
    rendering = [s for s in after if not s.status & p.ST_WATCHDOG]
    assert {round(s.applied_force_n, 6) for s in rendering} >= {2.5, -1.5}


def test_a_latched_over_force_keeps_the_motor_off_until_a_person_clears_it() -> None:
    # A sensor reading beyond the over-force limit from power-up latches OVER_FORCE.
    with emulator("--sensor-offset", "160") as (_, path):
        home(path)
        run = Run(path)
        dev = run.driver.prepare(check_setup())
        run.ticks(300, lambda _k: 5.0)
        assert not dev.enabled and run.driver.device_flags() & Flag.FAULT
        run.driver.shutdown()
        assert run.states and all(
            s.faults & p.F_OVER_FORCE and not s.status & p.ST_ACTIVE and s.applied_force_n == 0.0
            for s in run.states
        )
        assert any("over-force" in w and "cleared on purpose" in w for w in run.warnings)
        # A new agent does not clear it either (faults outlive a session)...
        again = Run(path)
        assert not again.driver.prepare(check_setup()).enabled
        again.driver.shutdown()
        # ...nor does a person's clear while the condition persists; once it is gone (tared,
        # hand off), the clear at start lets the motor run.
        stuck = Run(path, ",clear_faults")
        assert not stuck.driver.prepare(check_setup()).enabled
        assert any("cannot clear yet" in w for w in stuck.warnings)
        stuck.driver.shutdown()
        (tare,) = exchange(path, p.Tare())
        assert tare.result == p.ACK_OK
        cleared = Run(path, ",clear_faults")
        dev = cleared.driver.prepare(check_setup())
        cleared.ticks(200, lambda _k: 2.0)
        assert dev.enabled
        cleared.driver.shutdown()
    assert any(s.status & p.ST_ACTIVE and s.applied_force_n == 2.0 for s in cleared.states)
    assert ENABLE not in run.written or all(not s.status & p.ST_ACTIVE for s in run.states)


@pytest.mark.parametrize(
    ("rule", "sentence"),
    [("wrong_protocol_version", "speaks device protocol version 2"), ("bad_crc", "CRC")],
)
def test_a_board_that_breaks_the_protocol_is_refused_and_never_enabled(
    rule: str, sentence: str
) -> None:
    with emulator("--violate", rule) as (_, path):
        run = Run(path)
        with pytest.raises(ValueError, match=sentence) as refused:
            run.driver.prepare(check_setup())
        run.ticks(50)
        assert not run.driver.device.enabled and run.driver.device_flags() & Flag.FAULT
        run.driver.shutdown()
    assert "never enabled" in str(refused.value)
    assert ENABLE not in run.written and run.driver.counts()["states"] == 0
    # Said once, to the operator, in the words prepare() raised.
    assert run.warnings == [str(refused.value)]


def test_no_calibration_or_no_homing_refuses_and_uncalibrated_reads_with_the_motor_off(
    monkeypatch: pytest.MonkeyPatch, tmp_path: Path
) -> None:
    with emulator() as (_, path):
        # Not homed since power-up: positions would mean nothing.
        run = Run(path)
        with pytest.raises(ValueError, match="not been homed") as unhomed:
            run.driver.prepare(check_setup())
        run.driver.shutdown()
        assert f"haptinet device calibrate {path}" in str(unhomed.value)
        home(path)
        monkeypatch.setenv("HAPTINET_CALIBRATION_DIR", str(tmp_path / "empty"))
        bare = Run(path)
        with pytest.raises(ValueError, match="no calibration") as missing:
            bare.driver.prepare(check_setup())
        bare.driver.shutdown()
        assert f"Run `haptinet device calibrate {path}` first" in str(missing.value)
        reader = Run(path, ",uncalibrated")
        dev = reader.driver.prepare(check_setup())
        reader.ticks(200, lambda _k: 5.0)
        reader.driver.shutdown()
    for r in (run, bare, reader):
        assert ENABLE not in r.written
    assert not dev.enabled and len(reader.states) > 100
    assert all(not s.status & p.ST_ACTIVE and s.applied_force_n == 0.0 for s in reader.states)
    assert any("its motor stays off" in w for w in reader.warnings)
