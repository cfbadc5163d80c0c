"""``haptinet bench device``: the result's structure and internal consistency (never its speed)."""

from __future__ import annotations

import io
import json
import os
from contextlib import redirect_stdout
from pathlib import Path
from typing import Any

import pytest

from bench.device_host import round_trips
from devices.serial import protocol as p
from haptinet.cli import main

SPREADS = ("host_ms", "board_age_us")


def state(seq: int, cmd_seq: int, age_us: int) -> p.State:
    return p.State(seq, seq * 1000, 0, 0, 0.0, 0.0, cmd_seq, age_us, p.ST_ACTIVE, 0)


def test_round_trip_is_to_the_first_state_carrying_the_command_or_a_later_one() -> None:
    sends = [(1, 0.000), (2, 0.001), (3, 0.002), (4, 0.003)]
    rx = [
        (0.0005, state(10, 0, 0)),  # before any command of ours
        (0.0012, state(11, 1, 300)),
        (0.0013, state(12, 1, 400)),  # carries 1 again: not its first
        (0.0031, state(13, 3, 100)),  # 2 never came (lost): 3 answers it too
    ]
    rt = round_trips(sends, rx)
    assert rt.rtt_s == pytest.approx({1: 0.0012, 2: 0.0021, 3: 0.0011})
    assert rt.age_us == {1: 300, 3: 100}
    assert rt.unanswered == 1  # command 4: no state carries it yet


def _emulators_of(pid: int) -> list[int]:
    """Emulator processes whose parent is ``pid`` (still running or not yet reaped)."""
    found = []
    for entry in os.listdir("/proc"):
        if not entry.isdigit():
            continue
        try:
            stat = Path(f"/proc/{entry}/stat").read_text()
            cmd = Path(f"/proc/{entry}/cmdline").read_bytes()
        except OSError:
            continue
        ppid = int(stat.rsplit(")", 1)[1].split()[1])
        if ppid == pid and b"devices.serial.emulator" in cmd:
            found.append(int(entry))
    return found


def _ordered(s: dict[str, Any]) -> None:
    assert s["n"] > 0
    assert s["min"] <= s["p50"] <= s["p99"] <= s["max"]


@pytest.fixture(scope="module")
def result(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Any]:
    out_dir = tmp_path_factory.mktemp("bench-device")
    buf = io.StringIO()
    with redirect_stdout(buf):
        assert main([
            "bench", "device", "--json", "--seconds", "1.5", "--ticks", "300", "--repeats", "1",
            "--pings", "20", "--out", str(out_dir),
        ]) == 0  # fmt: skip
    out: dict[str, Any] = json.loads(buf.getvalue())
    assert json.loads((out_dir / "device.json").read_text()) == out
    return out


def test_every_emulator_process_is_gone_afterwards(result: dict[str, Any]) -> None:
    assert set(result["live"]) == {"clean", "corrupt_0.01"}
    assert _emulators_of(os.getpid()) == []


def test_virtual_time_figures(result: dict[str, Any]) -> None:
    v = result["virtual"]
    assert v["ticks"] == 300
    assert v["cpu_us_per_tick"] > 0
    assert set(v["parts"]["mean_us"]) == {"port_read", "decode", "host", "encode", "port_write"}
    assert all(x >= 0 for x in v["parts"]["mean_us"].values())
    # One 39-byte state in and one 13-byte force command out per tick (docs/device-protocol.md).
    assert v["bytes_per_tick"]["read"] == pytest.approx(39.0, abs=1.0)
    assert v["bytes_per_tick"]["written"] == pytest.approx(13.0, abs=1.0)
    rt = v["round_trip"]
    assert rt["commands_sent"] == 300
    assert rt["commands_answered"] + rt["commands_unanswered_at_end"] == rt["commands_sent"]
    # The board's state period is 1 ms (1 kHz) and the host reads once a tick: no command can
    # be seen carried back sooner than the next state after it.
    assert rt["host_ms"]["min"] >= 1.0
    assert rt["board_age_us"]["max"] < 1000.0
    assert rt["board_age_within_host_rtt"] is True
    c = v["counts"]
    assert (c["states_lost"], c["frames_corrupt"], c["watchdog_trips"]) == (0, 0, 0)


@pytest.mark.parametrize("name", ["clean", "corrupt_0.01"])
def test_live_counts_are_consistent(result: dict[str, Any], name: str) -> None:
    row = result["live"][name]
    m = row["measured_counts"]
    assert row["ports_lost"] == 0
    # Every state the board numbered since the loop began either came whole or is counted lost.
    assert m["states"] == row["states_recorded"]
    assert m["states"] + m["states_lost"] == row["state_seq_span"]
    assert row["ticks"] > 0
    # The motor stayed on: every tick sent one command.
    assert row["loop_counts"]["commands_sent"] == row["ticks"]
    assert row["round_trip"]["commands_sent"] == row["ticks"]
    if name == "clean":
        assert m["frames_corrupt"] == 0 and m["bad_crc"] == 0
    else:
        assert m["frames_corrupt"] > 0 and m["bad_crc"] > 0
    assert 0 <= row["polled"]["unanswered"] <= row["polled"]["pings"] == 20


@pytest.mark.parametrize("name", ["clean", "corrupt_0.01"])
def test_live_round_trips_are_ordered_and_physical(result: dict[str, Any], name: str) -> None:
    row = result["live"][name]
    rt = row["round_trip"]
    assert rt["commands_answered"] + rt["commands_unanswered_at_end"] == rt["commands_sent"]
    assert 0 < rt["commands_carried_exactly"] <= rt["commands_answered"]
    for key in SPREADS:
        _ordered(rt[key])
    _ordered(row["polled"]["host_ms"])
    assert rt["host_ms"]["min"] > 0.0
    # The board had each command for no longer than the host waited to see it carried back.
    assert rt["board_age_within_host_rtt"] is True
    cpu = row["cpu_us_per_tick"]
    assert 0 < cpu["p50"] <= cpu["p99"]
    assert all(x >= 0 for x in row["parts"]["median_us"].values())
