"""``haptinet device jog``: move the handle from the keyboard, gently, for setup.

A soft position controller (a slow velocity loop, a few newtons at most, in the board's homing
mode so the firmware itself caps the force at 10 N and an end stop is not a fault) follows a
target the keys move: ← / → or - / + by a step, [ / ] change the step, space holds where the
handle is, q (or Ctrl-C, or end of input) stops and disables the motor. :class:`JogController`
is the sans-IO core; :func:`jog` runs it over a session with any source of keys.
"""

from __future__ import annotations

import contextlib
import os
import select
import sys
from collections.abc import Callable, Iterator
from dataclasses import dataclass

from devices.serial import protocol as p
from devices.serial.calibration import Calibration
from devices.serial.commission import CommissionError, Session
from devices.serial.commission_calibrate import VelocityLoop

PERIOD_S = 0.010
WATCHDOG_PERIODS = 10
STEPS_M = (0.001, 0.005, 0.01, 0.05)
KEYS = {
    "left": "left",
    "-": "left",
    "right": "right",
    "+": "right",
    "=": "right",
    "[": "finer",
    "]": "coarser",
    " ": "hold",
    "q": "quit",
    "Q": "quit",
    "\x03": "quit",
    "eof": "quit",
}


@dataclass(frozen=True)
class JogGains:
    #: Position error → velocity (1/s), capped at ``speed_m_s``; a velocity PI (which overcomes
    #: the belt's friction, so the handle settles on target) makes the force, capped at
    #: ``limit_n``: a slow, soft follower a hand can always overpower.
    k_per_s: float = 4.0
    speed_m_s: float = 0.05
    limit_n: float = 3.0


class JogController:
    """Target and PD force from keys and states; positions in metres from count 0."""

    def __init__(
        self,
        counts_per_m: float,
        x_m: float,
        bounds_m: tuple[float, float],
        gains: JogGains | None = None,
    ) -> None:
        self.cpm = counts_per_m
        self.gains = gains or JogGains()
        self.bounds = bounds_m
        self.target_m = x_m
        self.step_i = 2
        self.x_m = x_m
        self.v_m_s = 0.0
        self._loop = VelocityLoop(counts_per_m)

    @property
    def step_m(self) -> float:
        return STEPS_M[self.step_i]

    def key(self, key: str) -> bool:
        """Apply one key; False when it asks to quit."""
        what = KEYS.get(key)
        lo, hi = self.bounds
        if what == "left":
            self.target_m = max(lo, self.target_m - self.step_m)
        elif what == "right":
            self.target_m = min(hi, self.target_m + self.step_m)
        elif what == "finer":
            self.step_i = max(0, self.step_i - 1)
        elif what == "coarser":
            self.step_i = min(len(STEPS_M) - 1, self.step_i + 1)
        elif what == "hold":
            self.target_m = min(hi, max(lo, self.x_m))
        return what != "quit"

    def force(self, s: p.State) -> float:
        loop = self._loop
        loop.observe(s)
        self.x_m = s.encoder_count / self.cpm
        self.v_m_s = loop.v
        g = self.gains
        v_ref = max(-g.speed_m_s, min(g.speed_m_s, g.k_per_s * (self.target_m - self.x_m)))
        return loop.force(v_ref, PERIOD_S, g.limit_n)


def jog(
    s: Session,
    keys: Callable[[], list[str]],
    find_calibration: Callable[[p.Info], Calibration | None] | None = None,
    gains: JogGains | None = None,
    max_seconds: float | None = None,
) -> JogController:
    """Jog until a quit key (or ``max_seconds``); the motor is disabled however it ends."""
    info = s.handshake()
    if s.last is not None and s.last.faults:
        raise CommissionError(
            f"Faults are latched ({p.fault_text(s.last.faults)}): remove the cause, then run "
            "`haptinet device check PORT --clear-faults`."
        )
    homed = bool(s.last and s.last.status & p.ST_HOMED)
    calibration = find_calibration(info) if find_calibration is not None else None
    if calibration is not None and homed:
        cpm, half = calibration.counts_per_m, calibration.travel_m / 2.0 - 0.01
        bounds = (-half, half)
    else:
        # Not homed: where the handle is now is unknown, so allow a whole travel either way and
        # let the end stops (not faults in homing mode) end it.
        cpm, span = info.encoder_counts_per_m, info.travel_m
        bounds = (-span, span)
    x0 = (s.last.encoder_count if s.last is not None else 0) / cpm
    ctl = JogController(cpm, x0, bounds, gains)
    s.confirm_clear()
    op = s.operator
    op.progress("jog: ←/→ or -/+ move, [/] step, space holds, q quits")
    try:
        s.require(
            p.Configure(
                min(info.force_limit_n, 10.0),
                min(info.slew_limit_n_per_s, 200.0),
                round(PERIOD_S * 1e6),
                WATCHDOG_PERIODS,
            )
        )
        s.require(p.Enable(p.EN_HOMING))
        t_end = None if max_seconds is None else s.link.now() + max_seconds
        shown = ""
        while t_end is None or s.link.now() < t_end:
            states = s.pump(s.link.now() + PERIOD_S)
            last = s.last
            if last is None or not states:
                raise CommissionError("The board stopped sending states; the motor is off.")
            if last.faults or not last.status & p.ST_ACTIVE:
                raise CommissionError(
                    f"The board cut the motor ({p.fault_text(last.faults)}); jog stopped."
                )
            if not all(ctl.key(k) for k in keys()):
                break
            s.command(ctl.force(last))
            line = (
                f"x {ctl.x_m * 1000:+8.1f} mm  target {ctl.target_m * 1000:+8.1f} mm  "
                f"step {ctl.step_m * 1000:g} mm"
            )
            if line != shown:
                op.progress(line)
                shown = line
    finally:
        s.safe_stop()
    return ctl


_ESCAPES = {"\x1b[C": "right", "\x1b[D": "left", "\x1bOC": "right", "\x1bOD": "left"}


@contextlib.contextmanager
def terminal_keys() -> Iterator[Callable[[], list[str]]]:
    """Keys from the terminal without waiting for Enter (cbreak), restored on exit."""
    import termios
    import tty

    fd = sys.stdin.fileno()
    interactive = os.isatty(fd)
    saved = termios.tcgetattr(fd) if interactive else None
    if interactive:
        tty.setcbreak(fd)

    def read() -> list[str]:
        out: list[str] = []
        while select.select([fd], [], [], 0.0)[0]:
            data = os.read(fd, 64).decode("utf-8", "replace")
            if not data:
                return [*out, "eof"]
            i = 0
            while i < len(data):
                seq = data[i : i + 3]
                if seq in _ESCAPES:
                    out.append(_ESCAPES[seq])
                    i += 3
                else:
                    out.append(data[i])
                    i += 1
        return out

    try:
        yield read
    finally:
        if saved is not None:
            termios.tcsetattr(fd, termios.TCSADRAIN, saved)
