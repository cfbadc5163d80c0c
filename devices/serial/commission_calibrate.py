"""``haptinet device calibrate``: find a board's travel, encoder scale, force sensor and friction.

The steps, in the order a technician would do them by hand (each says its progress):

1. **Tare**, hand off, motor off: the board zeroes its sensor (``Tare``) and the host averages
   1 s of raw readings for the sensor's offset.
2. **Home** to both hard end stops under a gentle velocity loop in the board's homing mode
   (force ≤ 10 N, end-stop switches allowed): the counts between the stops, pushed on with the
   same small force at both ends, give the travel in counts. One length must be known to turn
   counts into metres: by default the encoder's nominal scale (a toothed belt on a toothed
   pulley moves exactly teeth × pitch per turn), so the travel is measured; with a measured
   ``travel_m`` (a tape between the stops) the encoder scale is measured instead. The encoder is
   then homed so that count 0 is mid travel.
3. **Gain**: with the carriage resting on the +x stop and the motor off, the technician hangs a
   known weight (or pulls with a spring scale) toward +x; the reading over the known force is the
   gain.
4. **Friction**: constant-velocity sweeps both ways at a few speeds over the middle of the rail;
   the mean motor force at each speed, least-squares fitted to ``c·sign(v) + b·v``, gives the
   belt's Coulomb and viscous terms.

The motor moves only after the operator confirms the handle is clear. The procedure runs on any
:class:`~devices.serial.commission.BoardLink`, so tests run it in virtual time.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np

from devices.serial import protocol as p
from devices.serial.calibration import Calibration
from devices.serial.commission import CommissionError, Session

#: Commands go every 10 ms during calibration; the watchdog trips after 10 missed (100 ms), so
#: a host on a busy PC does not trip it, while a hung host still loses the motor within 0.1 s.
PERIOD_S = 0.010
WATCHDOG_PERIODS = 10
#: Force pushed on a stop while its count is read (N): small, so the stop's compliance moves the
#: count by a hundredth of a millimetre or so.
STOP_PUSH_N = 2.0
#: Most force the velocity loop may ask for (N), under the firmware's homing cap of 10 N.
MAX_FORCE_N = 8.0
#: Sweeps stay this far from each stop (m), and measure only within ``± (travel/2 − WINDOW_IN)``.
MARGIN_M = 0.03
WINDOW_IN_M = 0.15


@dataclass(frozen=True)
class CalibrationPlan:
    #: The known load (N) the technician applies for the gain (a 1 kg weight: 9.81 N).
    load_n: float = 9.81
    #: The distance between the stops when measured (m); None: trust the encoder's nominal scale.
    travel_m: float | None = None
    homing_speed_m_s: float = 0.10
    sweep_speeds_m_s: tuple[float, ...] = (0.05, 0.15, 0.30)
    #: How long to wait for the technician to apply or remove the load (s).
    load_timeout_s: float = 120.0


@dataclass(frozen=True)
class SweepResult:
    speed_m_s: float
    mean_force_n: float
    samples: int


@dataclass(frozen=True)
class CalibrationResult:
    calibration: Calibration
    stop_counts: tuple[int, int]
    sweeps: tuple[SweepResult, ...]


class VelocityLoop:
    """PI on velocity, from encoder differences on the board's own clock, force-limited."""

    def __init__(self, counts_per_m: float, kp: float = 20.0, ki: float = 200.0) -> None:
        self.cpm = counts_per_m
        self.kp = kp
        self.ki = ki
        self.v = 0.0
        self._integral = 0.0
        self._prev: tuple[int, int] | None = None

    def observe(self, s: p.State) -> None:
        if self._prev is not None:
            dt = ((s.time_us - self._prev[0]) & 0xFFFFFFFF) * 1e-6
            if dt > 0.0:
                self.v = (s.encoder_count - self._prev[1]) / self.cpm / dt
        self._prev = (s.time_us, s.encoder_count)

    def force(self, v_ref: float, dt_s: float, limit: float = MAX_FORCE_N) -> float:
        e = v_ref - self.v
        self._integral = max(-limit, min(limit, self._integral + self.ki * e * dt_s))
        return max(-limit, min(limit, self.kp * e + self._integral))


def _drive(
    s: Session,
    law: Callable[[p.State, list[p.State]], float | None],
    timeout_s: float,
    what: str,
) -> None:
    """Command ``law(last state, states since the last command)`` each period until it is None."""
    start = s.link.now()
    deadline = start + timeout_s
    said = start
    while True:
        states = s.pump(s.link.now() + PERIOD_S)
        if s.link.now() - said >= 2.0:
            said = s.link.now()
            count = states[-1].encoder_count if states else 0
            s.operator.progress(f"    {what.lower()}: {said - start:.0f} s, at count {count}")
        last = s.last
        if last is None or not states:
            raise CommissionError(f"{what}: the board stopped sending states; the motor is off.")
        if last.faults:
            raise CommissionError(
                f"{what}: the board latched a fault ({p.fault_text(last.faults)}) and cut the "
                "motor. Find the cause (was the carriage blocked?), then run again."
            )
        if not last.status & p.ST_ACTIVE:
            raise CommissionError(f"{what}: the board left ACTIVE by itself; the motor is off.")
        force = law(last, states)
        if force is None:
            return
        s.command(force)
        if s.link.now() > deadline:
            raise CommissionError(
                f"{what} took longer than {timeout_s:.0f} s: is something holding the carriage?"
            )


def _home_to_stop(s: Session, direction: int, plan: CalibrationPlan, cpm: float) -> int:
    """Drive toward the stop at ``direction`` (±1), push on it, and return its count there."""
    loop = VelocityLoop(cpm)
    switch = p.ST_AT_MIN_STOP if direction < 0 else p.ST_AT_MAX_STOP
    v_ref = direction * plan.homing_speed_m_s
    pushing: list[int] = []  # counts while pushing on the stop
    slow = 0
    moved = 0

    def law(last: p.State, states: list[p.State]) -> float | None:
        nonlocal slow, moved
        loop.observe(last)
        if not pushing:
            moved += 1
            stalled = abs(loop.v) < 0.2 * plan.homing_speed_m_s and moved > 50
            slow = slow + 1 if stalled else 0
            if last.status & switch or slow >= 30:
                pushing.append(last.encoder_count)
            else:
                return loop.force(v_ref, PERIOD_S)
        else:
            pushing.extend(st.encoder_count for st in states)
        recent = pushing[-100:]
        if len(pushing) > 300 and max(recent) - min(recent) <= 2:
            return None
        return direction * STOP_PUSH_N

    travel = s.info.travel_m if s.info is not None else 0.6
    _drive(s, law, 2.0 * travel / plan.homing_speed_m_s + 10.0, "Homing")
    recent = pushing[-100:]
    return round(sum(recent) / len(recent))


def _move_to(
    s: Session, x_m: float, speed: float, cpm: float, record: float | None = None
) -> list[p.State]:
    """Move to ``x_m`` at up to ``speed``; the states within ``±record`` m of the middle."""
    loop = VelocityLoop(cpm)
    kept: list[p.State] = []

    def law(last: p.State, states: list[p.State]) -> float | None:
        loop.observe(last)
        if record is not None:
            kept.extend(st for st in states if abs(st.encoder_count / cpm) < record)
        err = x_m - last.encoder_count / cpm
        if abs(err) < 0.002 and abs(loop.v) < 0.005:
            return None
        v_ref = max(-speed, min(speed, 5.0 * err))
        return loop.force(v_ref, PERIOD_S)

    _drive(
        s,
        law,
        abs(x_m - (s.last.encoder_count / cpm if s.last else 0.0)) / speed + 10.0,
        "Moving the carriage",
    )
    return kept


def _mean_raw(s: Session, seconds: float) -> float:
    states = s.wait(seconds)
    if not states:
        raise CommissionError("The board stopped sending states while the sensor was read.")
    return sum(st.force_raw for st in states) / len(states)


def _await_load(
    s: Session, n_per_count: float, offset_n: float, above: bool, level_n: float, timeout_s: float
) -> None:
    deadline = s.link.now() + timeout_s
    while s.link.now() < deadline:
        f = abs(_mean_raw(s, 0.2) * n_per_count - offset_n)
        if (f > level_n) == above:
            return
    raise CommissionError(
        "The force sensor never saw the calibration load "
        + ("arrive" if above else "go")
        + f" within {timeout_s:.0f} s: is the sensor connected, and the load on the handle?"
    )


def fit_friction(sweeps: Sequence[SweepResult]) -> tuple[float, float, float]:
    """Least squares ``F = c·sign(v) + b·v``: (c, b, RMS residual)."""
    v = np.array([w.speed_m_s for w in sweeps])
    f = np.array([w.mean_force_n for w in sweeps])
    a = np.column_stack([np.sign(v), v])
    (c, b), *_ = np.linalg.lstsq(a, f, rcond=None)
    rms = float(np.sqrt(np.mean((a @ np.array([c, b]) - f) ** 2)))
    return float(c), float(b), rms


def calibrate(s: Session, plan: CalibrationPlan, today: str) -> CalibrationResult:
    """Run the whole calibration; the caller saves ``result.calibration``."""
    info = s.handshake()
    op = s.operator
    last = s.last
    if last is not None and last.faults:
        raise CommissionError(
            f"Board {info.serial_number} has latched faults ({p.fault_text(last.faults)}): "
            "remove their cause, then run `haptinet device check PORT --clear-faults`."
        )
    s.confirm_clear()
    npc = info.sensor_n_per_count
    cpm = info.encoder_counts_per_m
    try:
        s.require(
            p.Configure(
                min(info.force_limit_n, 10.0),
                min(info.slew_limit_n_per_s, 500.0),
                round(PERIOD_S * 1e6),
                WATCHDOG_PERIODS,
            )
        )
        op.progress("1/4 tare: hand off the handle; reading the force sensor for 1 s …")
        s.wait(0.1)
        s.require(p.Tare())
        offset_n = _mean_raw(s, 1.0) * npc
        op.progress(f"    sensor offset {offset_n:+.3f} N")

        op.progress("2/4 homing: to the −x stop …")
        s.require(p.Enable(p.EN_HOMING))
        c_min = _home_to_stop(s, -1, plan, cpm)
        op.progress("    … and to the +x stop")
        c_max = _home_to_stop(s, +1, plan, cpm)
        s.require(p.Disable())
        counts = c_max - c_min
        if plan.travel_m is not None:
            travel, cpm, ref = plan.travel_m, counts / plan.travel_m, "travel"
        else:
            travel, ref = counts / cpm, "encoder"
        if abs(travel - info.travel_m) > 0.05 * info.travel_m:
            raise CommissionError(
                f"The stops are {travel:.3f} m apart, more than 5 % from the board's nominal "
                f"{info.travel_m:.3f} m: something blocked the carriage, or the encoder scale "
                "is wrong (give the measured travel with --travel-m)."
            )
        s.wait(0.05)
        present = s.last.encoder_count if s.last is not None else c_max
        s.require(p.Home(round(present - (c_min + c_max) / 2.0)))
        op.progress(f"    travel {travel:.4f} m, {cpm:.1f} counts/m ({counts} counts)")

        op.progress(f"3/4 gain: hang the {plan.load_n:g} N load on the handle …")
        if not op.act(
            f"The carriage rests on the +x stop, motor off. Hang the {plan.load_n:g} N weight "
            "(or pull with the spring scale) so that it pulls the handle toward +x, hands off.",
            "load",
        ):
            raise CommissionError("The load was not applied: calibration stopped; nothing saved.")
        _await_load(s, npc, offset_n, True, 0.5 * plan.load_n, plan.load_timeout_s)
        s.wait(0.5)
        loaded_n = _mean_raw(s, 1.0) * npc - offset_n
        gain = abs(loaded_n) / plan.load_n
        op.progress(f"    reads {loaded_n:+.3f} N for {plan.load_n:g} N: gain {gain:.4f}")
        if not op.act("Remove the load from the handle.", "unload"):
            raise CommissionError("The load was not removed: calibration stopped; nothing saved.")
        _await_load(s, npc, offset_n, False, 0.1 * plan.load_n, plan.load_timeout_s)

        op.progress("4/4 friction: constant-velocity sweeps …")
        s.require(p.Enable(p.EN_HOMING))
        end = travel / 2.0 - MARGIN_M
        window = travel / 2.0 - WINDOW_IN_M
        _move_to(s, end, 0.05, cpm)
        sweeps: list[SweepResult] = []
        for i, v in enumerate(plan.sweep_speeds_m_s):
            for d in (-1, +1):
                kept = _move_to(s, d * end, v, cpm, record=window)
                if len(kept) < 20:
                    raise CommissionError(f"The sweep at {v:g} m/s measured too little.")
                span_us = (kept[-1].time_us - kept[0].time_us) & 0xFFFFFFFF
                v_mean = (kept[-1].encoder_count - kept[0].encoder_count) / cpm / (span_us * 1e-6)
                f_mean = sum(st.applied_force_n for st in kept) / len(kept)
                sweeps.append(SweepResult(v_mean, f_mean, len(kept)))
                op.progress(
                    f"    sweep {2 * i + (d > 0) + 1}/{2 * len(plan.sweep_speeds_m_s)}: "
                    f"{v_mean:+.3f} m/s needs {f_mean:+.3f} N"
                )
        coulomb, viscous, rms = fit_friction(sweeps)
        _move_to(s, 0.0, 0.05, cpm)
        s.require(p.Disable())
    finally:
        s.safe_stop()
    op.progress(f"    Coulomb {coulomb:.3f} N, viscous {viscous:.3f} N·s/m (fit RMS {rms:.3f} N)")
    cal = Calibration(
        serial_number=str(info.serial_number),
        device_id=info.device_id,
        created=today,
        travel_m=travel,
        counts_per_m=cpm,
        force_offset_n=offset_n,
        force_gain=gain,
        coulomb_n=coulomb,
        viscous_n_s_m=viscous,
        firmware_version=info.firmware_text(),
        length_reference=ref,
        friction_residual_n=rms,
    )
    return CalibrationResult(cal, (c_min, c_max), tuple(sweeps))
