"""The steps of ``haptinet device check`` that move the motor (``commission_check`` runs them).

Commands while INACTIVE and the actuation delay, the force and slew limits, the watchdog, STOP,
fault latching and unplug, each judged in the board's own terms and reported through ``put``.
Called only after the operator has confirmed the handle is clear.
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Callable

from devices.serial import protocol as p
from devices.serial.commission import Session

#: The check's configuration: low limits, so a violation is seen without a large force, and a
#: command period a busy host keeps up with (the rule checked is the same at any period).
FORCE_LIMIT_N = 4.0
SLEW_N_PER_S = 400.0
PERIOD_S = 0.005
WATCHDOG_PERIODS = 10
#: Tolerance on the rate, on the board's own clock: a state missing or extra per second, and then
#: some for a crystal's tens of ppm.
RATE_TOLERANCE = 0.01
#: More states lost than this share is a link not fit for a patient (the driver fades the force
#: over lost states); fewer is reported, not failed: a busy PC loses some while it reads late.
MAX_LOST_SHARE = 0.10


def us_between(a: int, b: int) -> int:
    """``b − a`` on the board's wrapping µs clock."""
    return (b - a) & 0xFFFFFFFF


def _during(s: Session, seconds: float, force: Callable[[float], float] | None) -> list[p.State]:
    """Command ``force(t since start)`` every period for ``seconds``; the states that came."""
    t0 = s.link.now()
    out: list[p.State] = []
    while s.link.now() - t0 < seconds:
        if force is not None:
            s.command(force(s.link.now() - t0))
        out += s.pump(s.link.now() + PERIOD_S)
    return out


def _states(s: Session, n: int, timeout_s: float = 2.0) -> list[p.State]:
    """At least ``n`` states (fewer only if the board goes silent for ``timeout_s``)."""
    out: list[p.State] = []
    deadline = s.link.now() + timeout_s
    while len(out) < n and s.link.now() < deadline:
        out += s.pump(s.link.now() + 0.005)
    return out


def _recentre(s: Session, count: int, seconds: float = 0.6) -> None:
    """A soft PD hold back to ``count`` (ACTIVE only), so the next step starts mid rail."""
    info = s.info
    cpm = info.encoder_counts_per_m if info is not None else 263157.9
    prev: p.State | None = None

    def law(_: float) -> float:
        nonlocal prev
        last = s.last
        if last is None:
            return 0.0
        v = 0.0
        if prev is not None and us_between(prev.time_us, last.time_us):
            v = (
                (last.encoder_count - prev.encoder_count)
                / cpm
                / (us_between(prev.time_us, last.time_us) * 1e-6)
            )
        prev = last
        f = 40.0 * (count - last.encoder_count) / cpm - 8.0 * v
        return max(-2.0, min(2.0, f))

    _during(s, seconds, law)
    s.command(0.0)


def active_checks(s: Session, put: Callable[[str, bool, str], None]) -> None:
    op = s.operator
    wd_us = round(PERIOD_S * 1e6) * WATCHDOG_PERIODS
    s.require(p.Configure(FORCE_LIMIT_N, SLEW_N_PER_S, round(PERIOD_S * 1e6), WATCHDOG_PERIODS))

    op.progress("check: commands while INACTIVE must not move the motor …")
    first_seq = s.seq + 1
    states = _during(s, 0.2, lambda t: 1.0)
    worst = max((abs(st.applied_force_n) for st in states), default=0.0)
    put(
        "inactive",
        worst == 0.0,
        "1.0 N commands while INACTIVE were recorded, not rendered."
        if worst == 0.0
        else f"{worst:.2f} N rendered while INACTIVE: an inactive board must "
        "never render force (§5).",
    )
    ages = []
    for seq in range(first_seq, s.seq + 1):
        carrying = [st for st in states if st.cmd_seq == seq]
        if carrying:
            ages.append(carrying[0].cmd_age_us)
    period_us = 1e6 / (s.info.state_rate_hz if s.info else 1000)
    if not ages:
        put("actuation delay", False, "no state carried a command's sequence number back.")
    else:
        ok = max(ages) <= 1000 + period_us
        put(
            "actuation delay",
            ok,
            f"a command is in effect ≤ {max(ages)} µs after it arrives "
            f"(next control tick: ≤ {1000 + period_us:.0f} µs) over {len(ages)} commands."
            if ok
            else f"a command was first reported {max(ages)} µs after it arrived: it must "
            "take effect at the next 1-ms control tick (§4).",
        )
    s.command(0.0)

    op.progress("check: force and slew limits …")
    s.require(p.Enable(0))
    start = s.last.encoder_count if s.last else 0
    big = 3.0 * FORCE_LIMIT_N

    def push_pull(t: float) -> float:
        return big if t < 0.06 or 0.18 <= t < 0.24 else (-big if t < 0.18 else 0.0)

    states = _during(s, 0.3, push_pull)
    _recentre(s, start)
    worst = max((abs(st.applied_force_n) for st in states), default=0.0)
    clipped = any(st.status & p.ST_FORCE_CLIPPED for st in states)
    ok = worst <= FORCE_LIMIT_N * (1 + 1e-6) and clipped
    put(
        "force limit",
        ok,
        f"{big:.0f} N commands were clipped to {worst:.2f} N (limit {FORCE_LIMIT_N:g} N)."
        if ok
        else f"{worst:.2f} N rendered against a configured limit of {FORCE_LIMIT_N:g} N (§6.3).",
    )
    jump = 0.0
    for a, b in itertools.pairwise(states):
        dt = us_between(a.time_us, b.time_us) * 1e-6
        if b.applied_force_n != 0.0 and dt > 0:  # a cut to zero is allowed to be immediate
            jump = max(jump, abs(b.applied_force_n - a.applied_force_n) / dt)
    ok = jump <= SLEW_N_PER_S * 1.001 and jump > 0.0
    put(
        "slew limit",
        ok,
        f"the force moved at most {jump:.0f} N/s (limit {SLEW_N_PER_S:g} N/s)."
        if ok
        else f"the force moved at {jump:.0f} N/s against a configured slew limit of "
        f"{SLEW_N_PER_S:g} N/s (§6.3).",
    )

    op.progress("check: the watchdog …")
    _during(s, 0.1, lambda t: 1.5)
    last_seq = s.seq
    waited = _during(s, 3.0 * wd_us * 1e-6, None)
    carrying = [st for st in waited if st.cmd_seq == last_seq]
    cut = [st for st in carrying if st.applied_force_n == 0.0]
    if not carrying:
        put("watchdog", False, "no state reported the last command; the watchdog was not timed.")
    else:
        # When the last command arrived, on the board's clock (cmd_age saturates at 65 ms, so
        # it is read where it is still small).
        arrived = (carrying[0].time_us - carrying[0].cmd_age_us) & 0xFFFFFFFF
        if not cut:
            on_us = us_between(arrived, carrying[-1].time_us)
            put(
                "watchdog",
                False,
                f"the force stayed on {on_us / 1000:.0f} ms after the last "
                f"command: the watchdog ({wd_us / 1000:g} ms configured) did not cut it (§6.2).",
            )
        else:
            # The cut lies between the last state still rendering and the first at zero; on a
            # link that loses states they may be more than a tick apart, so only a cut provably
            # late (force still on after the watchdog period) fails.
            on = [st for st in carrying if st.applied_force_n != 0.0 and st.seq < cut[0].seq]
            latest_on_us = us_between(arrived, on[-1].time_us) if on else 0
            trip_us = us_between(arrived, cut[0].time_us)
            ok = latest_on_us <= wd_us + 1000 and bool(cut[0].status & p.ST_WATCHDOG)
            when = (
                f"{trip_us / 1000:.1f} ms"
                if trip_us - latest_on_us <= 1000
                else f"between {latest_on_us / 1000:.1f} and {trip_us / 1000:.1f} ms"
            )
            put(
                "watchdog",
                ok,
                f"the force was cut {when} after the last command (configured "
                f"{wd_us / 1000:g} ms)"
                + ("." if ok else ", too late or without the WATCHDOG status (§6.2)."),
            )
    _recentre(s, start)

    op.progress("check: STOP …")
    _during(s, 0.03, lambda t: 2.0 if t < 0.02 else -2.0)
    before = s.last.applied_force_n if s.last else 0.0
    ack = s.request(p.Disable())
    after = _states(s, 20)
    worst = max((abs(st.applied_force_n) for st in after), default=math.inf)
    ok = (
        ack.result == p.ACK_OK and worst == 0.0 and not any(st.status & p.ST_ACTIVE for st in after)
    )
    ramp = sum(1 for st in after if st.applied_force_n != 0.0)
    put(
        "STOP",
        ok,
        f"Disable cut {abs(before):.2f} N to zero at the next control tick."
        if ok
        else f"after Disable the force was still {worst:.2f} N ({ramp} states): STOP must cut "
        "to zero at once, not ramp (§5).",
    )

    op.progress("check: fault latching …")
    s.seq += 1
    s.link.send(p.ForceCommand(s.seq, math.nan))
    nan_seq = s.seq
    # Only the states from after the NaN arrived (those that carry its sequence number).
    states = [st for st in s.wait(0.05) if st.cmd_seq == nan_seq]
    latched = [bool(st.faults & p.F_BAD_COMMAND) for st in states]
    refused = s.request(p.Enable(0))
    if refused.result == p.ACK_OK:
        s.require(p.Disable())
    cleared = s.request(p.ClearFaults())
    s.wait(0.01)
    still = bool(s.last and s.last.faults)
    ok = bool(latched) and all(latched) and refused.result == p.ACK_FAULT
    ok = ok and cleared.result == p.ACK_OK and not still
    if ok:
        sentence = (
            "a NaN command latched BAD_COMMAND, Enable was refused while it was latched, "
            "and ClearFaults cleared it."
        )
    elif not any(latched):
        sentence = (
            "a NaN command left no latched fault: BAD_COMMAND must latch and stay "
            "latched until ClearFaults (§6.4, §6.7)."
        )
    elif not all(latched):
        sentence = (
            "the BAD_COMMAND fault cleared itself: faults must stay latched until "
            "ClearFaults (§6.4)."
        )
    elif refused.result != p.ACK_FAULT:
        sentence = f"Enable with a fault latched was answered {refused.text()}, not refused (§6.4)."
    else:
        sentence = f"ClearFaults did not clear the fault ({cleared.text()})."
    put("fault latching", ok, sentence)

    op.progress("check: unplug (the host closes the port while the motor renders force) …")
    s.require(p.Enable(0))
    _during(s, 0.05, lambda t: 1.0 if t < 0.025 else -1.0)
    rendering = s.last.applied_force_n if s.last else 0.0
    before_us = s.last.time_us if s.last else 0
    s.link.reopen()
    # States stamped before the port closed were in flight; only later ones say what it did.
    stray = [st for st in s.wait(0.1) if 0 < us_between(before_us, st.time_us) < 0x80000000]
    live = [st for st in stray if st.status & p.ST_ACTIVE]
    if live:
        put(
            "unplug",
            False,
            f"after the host closed the port the board stayed ACTIVE ("
            f"{live[0].applied_force_n:.2f} N): a disconnect must zero the force and "
            "unconfigure it (§6.6).",
        )
    elif stray:
        put(
            "unplug",
            False,
            f"after the host closed the port the board kept streaming "
            f"{len(stray)} states without a new Hello (§6.6).",
        )
    else:
        back = s.handshake()
        s.wait(0.05)
        ok = bool(s.last) and s.last is not None and not s.last.status & p.ST_ACTIVE
        ok = ok and s.last is not None and s.last.applied_force_n == 0.0
        put(
            "unplug",
            ok,
            f"while rendering {rendering:+.2f} N the port closed: the board went "
            f"silent, and after a new Hello (protocol {back.protocol_version}) it was INACTIVE "
            "with zero force."
            if ok
            else "after a disconnect and a new Hello the board was not "
            "INACTIVE with zero force (§6.6).",
        )
