"""Minimum-jerk sub-movements (Flash & Hogan 1985), superposed (Flash & Henis 1991), and the
pursuit ramp they ride on.

A sub-movement of amplitude A and duration D started at t0 moves the intent by
``A·(10s³ − 15s⁴ + 6s⁵)``, s = (t − t0)/D ∈ [0, 1]. Several may run at once and simply add, which is
how human tracking blends corrections into smooth-ish motion with velocity bumps (Rohrer 2002).
"""

from __future__ import annotations

import math
from typing import Final

#: Most sub-movements running at once. Durations ≤ 1.4 s and refractory ≥ ~0.17 s make 8 ample.
MAX_ACTIVE: Final = 8


def min_jerk_position(s: float) -> float:
    """Normalised minimum-jerk displacement at phase s (0 → 0, 1 → 1)."""
    if s <= 0.0:
        return 0.0
    if s >= 1.0:
        return 1.0
    s3 = s * s * s
    return s3 * (10.0 + s * (-15.0 + 6.0 * s))


def min_jerk_velocity(s: float) -> float:
    """d/ds of :func:`min_jerk_position`: 30 s²(1 − s)², peak 1.875 at s = ½."""
    if s <= 0.0 or s >= 1.0:
        return 0.0
    u = s * (1.0 - s)
    return 30.0 * u * u


def min_jerk_acceleration(s: float) -> float:
    """d²/ds² of :func:`min_jerk_position`: 60 s(1 − s)(1 − 2s)."""
    if s <= 0.0 or s >= 1.0:
        return 0.0
    return 60.0 * s * (1.0 - s) * (1.0 - 2.0 * s)


class SubmovementBank:
    """The running sub-movements of one person, superposed on a base position.

    ``evaluate(t)`` sets :attr:`x`, :attr:`v`, :attr:`a` (intent position, velocity, acceleration)
    and folds finished sub-movements into the base. Fixed slots and plain floats: nothing is
    allocated per call.
    """

    __slots__ = ("_amp", "_inv_d", "_t0", "a", "base", "end_s", "endpoint", "n_active", "v", "x")

    def __init__(self, x0_m: float = 0.0) -> None:
        self._t0 = [0.0] * MAX_ACTIVE
        self._inv_d = [0.0] * MAX_ACTIVE
        self._amp = [0.0] * MAX_ACTIVE
        self.n_active = 0
        self.base = float(x0_m)
        #: Where the intent ends when every running sub-movement is done.
        self.endpoint = float(x0_m)
        #: When the last running sub-movement ends (−inf before any).
        self.end_s = -math.inf
        self.x = float(x0_m)
        self.v = 0.0
        self.a = 0.0

    def reset(self, x0_m: float) -> None:
        self.n_active = 0
        self.base = self.endpoint = self.x = float(x0_m)
        self.end_s = -math.inf
        self.v = self.a = 0.0

    @property
    def full(self) -> bool:
        return self.n_active >= MAX_ACTIVE

    def start(self, t0_s: float, duration_s: float, amplitude_m: float) -> None:
        """Add a sub-movement. Raises if all slots run (callers check :attr:`full`)."""
        n = self.n_active
        if n >= MAX_ACTIVE:
            raise RuntimeError("too many concurrent sub-movements")
        if duration_s <= 0.0:
            raise ValueError("duration_s must be > 0")
        self._t0[n] = t0_s
        self._inv_d[n] = 1.0 / duration_s
        self._amp[n] = amplitude_m
        self.n_active = n + 1
        self.endpoint += amplitude_m
        end = t0_s + duration_s
        if end > self.end_s:
            self.end_s = end

    def evaluate(self, t_s: float) -> None:
        x = self.base
        v = 0.0
        a = 0.0
        n = self.n_active
        if n:
            t0 = self._t0
            inv_d = self._inv_d
            amp = self._amp
            i = 0
            while i < n:
                s = (t_s - t0[i]) * inv_d[i]
                if s >= 1.0:
                    # Done: fold into the base and move the last slot here (order-independent sums
                    # keep this deterministic).
                    x += amp[i]
                    self.base += amp[i]
                    n -= 1
                    t0[i] = t0[n]
                    inv_d[i] = inv_d[n]
                    amp[i] = amp[n]
                    continue
                if s > 0.0:
                    ai = amp[i]
                    k = inv_d[i]
                    u = s * (1.0 - s)
                    x += ai * s * s * s * (10.0 + s * (-15.0 + 6.0 * s))
                    v += ai * k * 30.0 * u * u
                    a += ai * k * k * 60.0 * u * (1.0 - 2.0 * s)
                i += 1
            self.n_active = n
        self.x = x
        self.v = v
        self.a = a


class VelocityRamp:
    """The pursuit part of the intent: a velocity held between corrections, changed smoothly.

    Intermittent control does not stop between triggers: it follows the open-loop prediction
    (Gawthrop, Loram et al. 2011), here the seen target velocity. Each change of that velocity
    follows the minimum-jerk profile over the sub-movement's duration, so the intent stays C².
    """

    __slots__ = ("_dv", "_inv_d", "_t0", "_v0", "_x0", "a", "dur", "t_end", "v", "v1", "x", "x_end")

    def __init__(self, x0_m: float = 0.0) -> None:
        self._t0 = 0.0
        self.dur = 1.0
        self._inv_d = 1.0
        self._x0 = float(x0_m)
        self._v0 = 0.0
        self._dv = 0.0
        self.t_end = -math.inf
        self.x_end = float(x0_m)
        self.v1 = 0.0
        self.x = float(x0_m)
        self.v = 0.0
        self.a = 0.0

    def reset(self, t_s: float, x0_m: float) -> None:
        self._t0 = t_s
        self._x0 = self.x_end = self.x = float(x0_m)
        self._v0 = self._dv = self.v1 = self.v = self.a = 0.0
        self.t_end = t_s

    def position_at(self, t_s: float) -> float:
        if t_s >= self.t_end:
            return self.x_end + self.v1 * (t_s - self.t_end)
        tau = t_s - self._t0
        s = tau * self._inv_d
        s2 = s * s
        return self._x0 + self._v0 * tau + self._dv * self.dur * s2 * s2 * (2.5 + s * (s - 3.0))

    def velocity_at(self, t_s: float) -> float:
        if t_s >= self.t_end:
            return self.v1
        s = (t_s - self._t0) * self._inv_d
        return self._v0 + self._dv * min_jerk_position(s)

    def change(self, t_s: float, duration_s: float, v_new_m_s: float) -> None:
        """From the state at ``t_s``, move the held velocity to ``v_new_m_s`` in ``duration_s``."""
        if duration_s <= 0.0:
            raise ValueError("duration_s must be > 0")
        x0 = self.position_at(t_s)
        v0 = self.velocity_at(t_s)
        self._t0 = t_s
        self.dur = duration_s
        self._inv_d = 1.0 / duration_s
        self._x0 = x0
        self._v0 = v0
        self._dv = v_new_m_s - v0
        self.t_end = t_s + duration_s
        # ∫₀¹ (10s³ − 15s⁴ + 6s⁵) ds = ½.
        self.x_end = x0 + duration_s * 0.5 * (v0 + v_new_m_s)
        self.v1 = v_new_m_s

    def shift(self, dx_m: float) -> None:
        self._x0 += dx_m
        self.x_end += dx_m

    def evaluate(self, t_s: float) -> None:
        if t_s >= self.t_end:
            self.x = self.x_end + self.v1 * (t_s - self.t_end)
            self.v = self.v1
            self.a = 0.0
            return
        tau = t_s - self._t0
        s = tau * self._inv_d
        s2 = s * s
        dv = self._dv
        u = s * (1.0 - s)
        self.x = self._x0 + self._v0 * tau + dv * self.dur * s2 * s2 * (2.5 + s * (s - 3.0))
        self.v = self._v0 + dv * s2 * s * (10.0 + s * (-15.0 + 6.0 * s))
        self.a = dv * self._inv_d * 30.0 * u * u
