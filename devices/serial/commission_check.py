"""``haptinet device check``: does this board honour the device protocol's safety rules?

A conformance check a technician runs on a new or repaired board, and the reference against
which a firmware author tests theirs. Each rule of ``docs/device-protocol.md`` §5–§6 a host cannot
replace gets one line: PASS or FAIL and a sentence saying what was measured. Every bound is in
the board's own terms (its clock, its ticks, the limits it was configured with), never in how
fast this PC happens to be; the PC's round trip is reported, not judged.

The carriage moves a few centimetres during the limits, watchdog and unplug steps (forces of a
few newtons, alternating where they can), so the operator confirms the handle is clear first.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass
from typing import Any

from devices.serial import protocol as p
from devices.serial.commission import CommissionError, Session
from devices.serial.commission_check_motor import (
    FORCE_LIMIT_N,
    MAX_LOST_SHARE,
    RATE_TOLERANCE,
    SLEW_N_PER_S,
    active_checks,
    us_between,
)


@dataclass(frozen=True)
class CheckItem:
    name: str
    #: True: pass; False: fail; None: not run (an earlier step made it impossible).
    passed: bool | None
    sentence: str

    def line(self) -> str:
        word = {True: "PASS", False: "FAIL", None: "----"}[self.passed]
        return f"{word}  {self.name:<16} {self.sentence}"


@dataclass(frozen=True)
class CheckReport:
    items: tuple[CheckItem, ...]

    @property
    def passed(self) -> bool:
        return all(i.passed for i in self.items)

    def item(self, name: str) -> CheckItem:
        return next(i for i in self.items if i.name == name)

    def lines(self) -> list[str]:
        verdict = (
            "The board passes every check."
            if self.passed
            else f"The board FAILS {sum(i.passed is not True for i in self.items)} of "
            f"{len(self.items)} checks: do not use it with a patient until they pass."
        )
        return [i.line() for i in self.items] + [verdict]

    def as_dict(self) -> dict[str, Any]:
        return {"passed": self.passed, "items": [asdict(i) for i in self.items]}


NAMES = (
    "handshake",
    "rate",
    "power-up force",
    "inactive",
    "actuation delay",
    "force limit",
    "slew limit",
    "watchdog",
    "STOP",
    "fault latching",
    "unplug",
)


def run_check(s: Session, clear_faults: bool = False) -> CheckReport:
    """The whole check; ``clear_faults``: first clear faults latched from before (a person's
    decision, so only when asked)."""
    items: dict[str, CheckItem] = {}

    def put(name: str, ok: bool, sentence: str) -> None:
        items[name] = CheckItem(name, ok, sentence)

    def report() -> CheckReport:
        missing = "not run: an earlier step failed."
        return CheckReport(tuple(items.get(n) or CheckItem(n, None, missing) for n in NAMES))

    op = s.operator
    op.progress("check: handshake …")
    try:
        info = s.handshake()
    except CommissionError as e:
        put("handshake", False, str(e))
        return report()
    put(
        "handshake",
        True,
        f"protocol {info.protocol_version}, {info.device_id} serial "
        f"{info.serial_number}, firmware {info.firmware_text()}.",
    )

    op.progress("check: state rate over 1 s …")
    states = s.wait(1.0)
    if len(states) < 2:
        put("rate", False, f"only {len(states)} states in 1 s: the board is not streaming.")
        return report()
    # Sequence numbers count what the board sent, so the rate is the board's even when the link
    # (or a busy PC reading it) loses some.
    sent = (states[-1].seq - states[0].seq) & 0xFFFFFFFF
    rate = sent / (us_between(states[0].time_us, states[-1].time_us) * 1e-6)
    lost = sent + 1 - len(states)
    nominal = info.state_rate_hz
    ok = abs(rate - nominal) <= RATE_TOLERANCE * nominal
    lossy = lost > MAX_LOST_SHARE * (sent + 1)
    put(
        "rate",
        ok and not lossy,
        f"{rate:.1f} states/s on the board's clock (nominal {nominal}); {lost} of {sent + 1} "
        "lost on the way"
        + (
            f": more than {MAX_LOST_SHARE:.0%}, a poor cable or hub, or this PC too busy to read "
            "the port."
            if lossy
            else "."
        ),
    )

    worst = max(abs(st.applied_force_n) for st in states)
    active = any(st.status & p.ST_ACTIVE for st in states)
    ok = worst == 0.0 and not active
    put(
        "power-up force",
        ok,
        "zero force and INACTIVE before any Enable."
        if ok
        else f"{worst:.2f} N rendered{' while ACTIVE' if active else ''} before any Enable: the "
        "motor must be off from power-up until the host enables it (§6.1).",
    )
    faults = s.last.faults if s.last is not None else 0
    if faults and clear_faults:
        op.progress(f"check: clearing the latched faults ({p.fault_text(faults)}) as asked …")
        ack = s.request(p.ClearFaults())
        s.wait(0.01)
        faults = s.last.faults if s.last is not None else 0
        if ack.result != p.ACK_OK:
            op.progress(f"check: the board kept faults latched: {ack.text()}")
    if faults:
        text = p.fault_text(faults)
        for name in NAMES[3:]:
            put(
                name,
                False,
                f"not run: faults are latched ({text}); remove the cause and run "
                "again with --clear-faults.",
            )
        return report()
    if s.last is not None and s.last.status & (p.ST_AT_MIN_STOP | p.ST_AT_MAX_STOP):
        for name in NAMES[3:]:
            put(
                name,
                False,
                "not run: the carriage rests on an end stop; move it toward the "
                "middle (haptinet device jog PORT) and run again.",
            )
        return report()

    s.confirm_clear()
    try:
        active_checks(s, put)
    finally:
        s.safe_stop()
    return report()


__all__ = ["FORCE_LIMIT_N", "NAMES", "SLEW_N_PER_S", "CheckItem", "CheckReport", "run_check"]
