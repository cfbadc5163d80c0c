"""``haptinet device probe``: what the board is, and its measured state rate and round trip."""

from __future__ import annotations

import statistics
from dataclasses import asdict, dataclass
from typing import Any, Final

from devices.serial import protocol as p
from devices.serial.commission import CommissionError, Session


@dataclass(frozen=True)
class ProbeReport:
    port: str
    device_id: str
    serial_number: int
    firmware: str
    protocol_version: int
    capabilities: list[str]
    travel_m: float
    counts_per_m: float
    force_limit_n: float
    slew_limit_n_per_s: float
    force_sensor_range_n: float
    state_rate_hz: int
    #: States per second of the board's clock, and per second of this host's.
    measured_rate_hz: float
    host_rate_hz: float
    lost_states: int
    corrupt_frames: int
    #: Host: command sent → first state carrying it (ms); board: that command's age then (µs).
    round_trip_ms_median: float
    round_trip_ms_max: float
    actuation_age_us_max: int
    faults: str
    status: int

    def lines(self) -> list[str]:
        return [
            f"board      {self.device_id} serial {self.serial_number}, firmware {self.firmware}, "
            f"protocol {self.protocol_version}",
            f"can        {', '.join(self.capabilities) or 'nothing optional'}",
            f"nominal    travel {self.travel_m:.3f} m, {self.counts_per_m:.0f} counts/m, "
            f"force limit {self.force_limit_n:g} N, slew {self.slew_limit_n_per_s:g} N/s, "
            f"sensor ±{self.force_sensor_range_n:g} N",
            f"states     {self.measured_rate_hz:.1f}/s on the board's clock "
            f"({self.host_rate_hz:.1f}/s on this PC's; nominal {self.state_rate_hz}), "
            f"{self.lost_states} lost, {self.corrupt_frames} corrupt frames",
            f"round trip {self.round_trip_ms_median:.2f} ms median, {self.round_trip_ms_max:.2f} "
            f"ms max (command → first state carrying it; the board had it ≤ "
            f"{self.actuation_age_us_max} µs then)",
            f"faults     {self.faults}",
        ]

    def as_dict(self) -> dict[str, Any]:
        return asdict(self)


_CAPS: Final = {
    p.CAP_HOMING: "homing mode",
    p.CAP_TARE: "tare",
    p.CAP_END_STOP_SWITCHES: "end-stop switches",
}


def probe(session: Session, port: str = "", seconds: float = 1.0, pings: int = 20) -> ProbeReport:
    """Handshake, capabilities, and the measured state rate and round trip. Moves nothing.

    The round trip is measured with zero-force commands while the board is INACTIVE (it records
    them without rendering them), so probe never needs the handle clear.
    """
    info = session.handshake()
    op = session.operator
    op.progress(f"probe: {info.device_id} serial {info.serial_number}; counting states …")
    gaps0 = session.link.stats.state_gaps
    bad0 = session.link.stats.corrupt
    t0 = session.link.now()
    states = session.pump(t0 + seconds)
    t1 = session.link.now()
    if len(states) < 2:
        raise CommissionError(
            f"The board answered Hello but sent {len(states)} states in {seconds:g} s: it is not "
            "streaming (docs/device-protocol.md §5)."
        )
    span_us = (states[-1].time_us - states[0].time_us) & 0xFFFFFFFF
    # By sequence numbers: what the board sent per second of its clock, lost states included.
    sent_states = (states[-1].seq - states[0].seq) & 0xFFFFFFFF
    board_rate = sent_states / (span_us * 1e-6) if span_us else 0.0
    host_rate = len(states) / (t1 - t0)
    op.progress(f"probe: measuring the round trip with {pings} zero-force commands …")
    rtts: list[float] = []
    ages: list[int] = []
    for _ in range(pings):
        seq = session.command(0.0)
        sent = session.link.now()
        deadline = sent + 0.25
        while session.link.now() < deadline:
            got = [s for s in session.pump(session.link.now() + 0.0005) if s.cmd_seq == seq]
            if got:
                rtts.append((session.link.now() - sent) * 1000.0)
                ages.append(got[0].cmd_age_us)
                break
        session.wait(0.01)
    if not rtts:
        raise CommissionError(
            "No state carried back a command's sequence number within 250 ms: the board does "
            "not report its commands (cmd_seq), so actuation delay cannot be measured."
        )
    last = session.last
    assert last is not None
    return ProbeReport(
        port=port,
        device_id=info.device_id,
        serial_number=info.serial_number,
        firmware=info.firmware_text(),
        protocol_version=info.protocol_version,
        capabilities=[name for bit, name in _CAPS.items() if info.capabilities & bit],
        travel_m=info.travel_m,
        counts_per_m=info.encoder_counts_per_m,
        force_limit_n=info.force_limit_n,
        slew_limit_n_per_s=info.slew_limit_n_per_s,
        force_sensor_range_n=info.force_sensor_range_n,
        state_rate_hz=info.state_rate_hz,
        measured_rate_hz=board_rate,
        host_rate_hz=host_rate,
        lost_states=session.link.stats.state_gaps - gaps0,
        corrupt_frames=session.link.stats.corrupt - bad0,
        round_trip_ms_median=statistics.median(rtts),
        round_trip_ms_max=max(rtts),
        actuation_age_us_max=max(ages),
        faults=p.fault_text(last.faults),
        status=last.status,
    )
