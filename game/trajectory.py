"""Target trajectories along the rail: what the patients track and where the items land.

Two families, both seeded and pure (time is always an argument):

- :class:`MultiSine` — a sum of sines with seeded random phases; smooth, with real reversals. This
  is the paper's target (docs/design.md §6).
- :class:`Strokes` — constant-velocity strokes joined by smooth (C1, raised-cosine) reversals, so a
  predictor's behaviour on steady motion and at reversals can be measured separately.

``position``/``velocity`` run ~4 times per 1 ms tick in the haptic loop, so they use plain floats
and ``math`` only (≈0.3 µs a call); the vectorised ``sequence`` and ``reversals`` use numpy.

>>> tr = make_trajectory("multisine", seed=1, duration_s=20.0)
>>> abs(tr.position(3.0)) <= 0.20
True
"""

from __future__ import annotations

import bisect
import math
from dataclasses import dataclass, fields, replace
from typing import Any, Protocol, runtime_checkable

import numpy as np

from game.params import RAIL_HALF_LENGTH_M, WorldParams

#: Largest |x| a target may take: the box centre must reach it (rail minus the box half width).
TARGET_LIMIT_M = RAIL_HALF_LENGTH_M - WorldParams.box_half_width_m


@runtime_checkable
class Trajectory(Protocol):
    """A target x(t) along the rail, in metres, for any t (seconds from trial start)."""

    def position(self, t_s: float) -> float: ...

    def velocity(self, t_s: float) -> float: ...

    def sequence(self, t0_s: float, dt_s: float, n: int) -> np.ndarray:
        """Positions at ``t0_s + k·dt_s``, k = 0..n-1 (the future is known: the target is given)."""
        ...

    def reversals(self, t0_s: float, t1_s: float) -> list[float]:
        """Times in ``[t0_s, t1_s)`` where the velocity changes sign, ascending."""
        ...


# --------------------------------------------------------------------------------------------------
# Multi-sine


@dataclass(frozen=True)
class MultiSineSpec:
    """Frequency content and size of a multi-sine target."""

    #: Peak |x| over the trial; the sum is scaled so that max |x| on [0, duration] equals this (or
    #: less, see :class:`MultiSine`).
    amplitude_m: float = 0.20
    frequencies_hz: tuple[float, ...] = (0.12, 0.21, 0.33, 0.47)
    #: Relative amplitudes; ``None`` means ∝ 1/f, which gives every component the same velocity
    #: amplitude (smooth, and the high components still make reversals).
    weights: tuple[float, ...] | None = None

    def __post_init__(self) -> None:
        _check_positive("amplitude_m", self.amplitude_m)
        if self.amplitude_m > TARGET_LIMIT_M:
            raise ValueError(
                f"amplitude_m={self.amplitude_m} exceeds the rail limit {TARGET_LIMIT_M}"
            )
        if not self.frequencies_hz:
            raise ValueError("frequencies_hz must not be empty")
        for f in self.frequencies_hz:
            _check_positive("frequencies_hz", f)
        if self.weights is not None:
            if len(self.weights) != len(self.frequencies_hz):
                raise ValueError("weights must have one entry per frequency")
            for w in self.weights:
                if not (math.isfinite(w) and w >= 0.0):
                    raise ValueError(f"weights must be finite and ≥ 0, got {w}")
            if sum(self.weights) <= 0.0:
                raise ValueError("weights must not all be zero")


class MultiSine:
    """x(t) = Σ a_i sin(2π f_i t + φ_i) with seeded phases φ_i ~ U[0, 2π).

    Scaling: ``max |x|`` over ``[0, duration_s]`` equals ``amplitude_m``, unless that would let the
    continuation beyond ``duration_s`` leave the rail: the amplitudes are also capped so that
    ``Σ a_i ≤ TARGET_LIMIT_M``, which bounds |x| for *every* t. (With the defaults this cap is far
    from binding.) The signal simply continues past ``duration_s`` and is defined for negative t
    too, so the ILMP's look-back window at trial start is well defined.
    """

    def __init__(self, spec: MultiSineSpec, seed: int, duration_s: float = 60.0) -> None:
        _check_positive("duration_s", duration_s)
        self.spec = spec
        self.seed = seed
        self.duration_s = float(duration_s)
        freqs = np.asarray(spec.frequencies_hz, dtype=float)
        raw = 1.0 / freqs if spec.weights is None else np.asarray(spec.weights, dtype=float)
        rng = np.random.default_rng(seed)
        phases = rng.uniform(0.0, 2.0 * math.pi, size=freqs.size)
        omegas = 2.0 * math.pi * freqs
        # Peak of the unscaled sum over the trial on a grid fine enough that the true peak between
        # grid points is higher by < 1e-6 relative (curvature·h²/8); the margin covers it.
        h = min(1e-3, 0.01 / float(freqs.max()))
        t = np.arange(0.0, self.duration_s + h, h)
        unscaled = np.sin(np.outer(t, omegas) + phases) @ raw
        peak = float(np.max(np.abs(unscaled))) * (1.0 + 1e-6)
        scale = min(spec.amplitude_m / peak, TARGET_LIMIT_M / float(raw.sum()))
        amps = raw * scale
        self._amps = amps
        self._omegas = omegas
        self._phases = phases
        # Plain-float tuples for the hot path: numpy scalars are ~10× slower per operation.
        self._terms: tuple[tuple[float, float, float], ...] = tuple(
            (float(a), float(w), float(p)) for a, w, p in zip(amps, omegas, phases, strict=True)
        )
        self._vterms: tuple[tuple[float, float, float], ...] = tuple(
            (float(a * w), float(w), float(p)) for a, w, p in zip(amps, omegas, phases, strict=True)
        )
        #: (a, a·w, w, φ) per component: what :meth:`position_velocity` reads.
        self._pvterms: tuple[tuple[float, float, float, float], ...] = tuple(
            (a, aw, w, p) for (a, w, p), (aw, _w, _p) in zip(self._terms, self._vterms, strict=True)
        )
        self._f_max_hz = float(freqs.max())

    @property
    def amplitudes_m(self) -> tuple[float, ...]:
        """The scaled component amplitudes a_i (m)."""
        return tuple(float(a) for a in self._amps)

    @property
    def phases_rad(self) -> tuple[float, ...]:
        return tuple(float(p) for p in self._phases)

    def position(self, t_s: float) -> float:
        x = 0.0
        sin = math.sin
        for a, w, p in self._terms:
            x += a * sin(w * t_s + p)
        return x

    def velocity(self, t_s: float) -> float:
        v = 0.0
        cos = math.cos
        for aw, w, p in self._vterms:
            v += aw * cos(w * t_s + p)
        return v

    def position_velocity(self, t_s: float) -> tuple[float, float]:
        """``(position(t_s), velocity(t_s))``, the same two numbers from one pass over the
        components (each phase w·t + φ computed once): the simulated person reads both on
        most 1 ms ticks."""
        x = 0.0
        v = 0.0
        sin = math.sin
        cos = math.cos
        for a, aw, w, p in self._pvterms:
            ph = w * t_s + p
            x += a * sin(ph)
            v += aw * cos(ph)
        return x, v

    def sequence(self, t0_s: float, dt_s: float, n: int) -> np.ndarray:
        t = t0_s + dt_s * np.arange(n, dtype=float)
        return np.asarray(
            np.sin(np.outer(t, self._omegas) + self._phases) @ self._amps, dtype=float
        )

    def _velocities(self, t: np.ndarray) -> np.ndarray:
        return np.asarray(
            np.cos(np.outer(t, self._omegas) + self._phases) @ (self._amps * self._omegas),
            dtype=float,
        )

    def reversals(self, t0_s: float, t1_s: float) -> list[float]:
        """Sign changes of the velocity in ``[t0_s, t1_s)``: found on a grid, refined by bisection.

        The grid step (≤ 2 ms, ≤ 1/(50·f_max)) is far below the shortest half period, so only a pair
        of zeros closer than one step (a wiggle of micrometres) could be missed.
        """
        if t1_s <= t0_s:
            return []
        h = min(2e-3, 0.02 / self._f_max_hz)
        n = max(2, math.ceil((t1_s - t0_s) / h) + 1)
        t = np.linspace(t0_s, t1_s, n)
        v = self._velocities(t)
        s = np.sign(v)
        # A grid point exactly at zero: count the change across it once, at that point.
        out: list[float] = []
        nz = np.flatnonzero(s != 0.0)
        if nz.size < 2:
            return out
        idx = nz[:-1][s[nz[:-1]] != s[nz[1:]]]
        nxt = nz[1:][s[nz[:-1]] != s[nz[1:]]]
        for i, j in zip(idx.tolist(), nxt.tolist(), strict=True):
            if j > i + 1:  # an exact zero on the grid between them
                root = float(t[i + 1])
            else:
                root = self._bisect_velocity(float(t[i]), float(t[j]), float(v[i]))
            if t0_s <= root < t1_s:
                out.append(root)
        return out

    def _bisect_velocity(self, lo: float, hi: float, v_lo: float) -> float:
        for _ in range(60):
            mid = 0.5 * (lo + hi)
            if mid in (lo, hi):
                break
            v_mid = self.velocity(mid)
            if (v_mid > 0.0) == (v_lo > 0.0) and v_mid != 0.0:
                lo, v_lo = mid, v_mid
            else:
                hi = mid
        return 0.5 * (lo + hi)


# --------------------------------------------------------------------------------------------------
# Strokes

_RAMP, _STEADY, _REVERSAL = 0, 1, 2


@dataclass(frozen=True)
class StrokeSpec:
    """Constant-speed strokes between seeded turning points, joined by smooth reversals."""

    #: Turning points (the extreme of each reversal) lie at ±U(min_stroke_fraction·A, A).
    amplitude_m: float = 0.20
    speed_m_s: float = 0.15
    #: Duration of one reversal: the velocity goes ±v → ∓v as v·cos(π τ / T), so acceleration is
    #: continuous and zero at both ends (C1 velocity, C2 position).
    reversal_s: float = 0.4
    min_stroke_fraction: float = 0.6

    def __post_init__(self) -> None:
        _check_positive("amplitude_m", self.amplitude_m)
        _check_positive("speed_m_s", self.speed_m_s)
        _check_positive("reversal_s", self.reversal_s)
        if self.amplitude_m > TARGET_LIMIT_M:
            raise ValueError(
                f"amplitude_m={self.amplitude_m} exceeds the rail limit {TARGET_LIMIT_M}"
            )
        if not 0.0 < self.min_stroke_fraction <= 1.0:
            raise ValueError("min_stroke_fraction must be in (0, 1]")
        # The start ramp (v·T/2) plus the approach of the first reversal (v·T/π) must fit inside the
        # nearest possible turning point, or a stroke would have negative length.
        need = self.speed_m_s * self.reversal_s * (0.5 + 1.0 / math.pi)
        if need > self.min_stroke_fraction * self.amplitude_m:
            raise ValueError(
                f"speed_m_s·reversal_s too large for amplitude_m: reversals need {need:.3f} m, "
                f"strokes reach only {self.min_stroke_fraction * self.amplitude_m:.3f} m"
            )


class Strokes:
    """Steady strokes between reversals: the target starts at rest at x = 0, speeds up smoothly
    over ``reversal_s`` (raised cosine), then alternates constant-velocity strokes and smooth
    reversals.

    The turning points are drawn as the schedule is built, from one seeded generator, so the
    schedule is the same however far or in whatever order it is queried; it is extended lazily past
    ``duration_s``. For t < 0 the target rests at x = 0.
    """

    def __init__(self, spec: StrokeSpec, seed: int, duration_s: float = 60.0) -> None:
        _check_positive("duration_s", duration_s)
        self.spec = spec
        self.seed = seed
        self.duration_s = float(duration_s)
        self._rng = np.random.default_rng(seed)
        self._v = spec.speed_m_s
        self._tr = spec.reversal_s
        self._w = math.pi / spec.reversal_s
        self._excursion = spec.speed_m_s * spec.reversal_s / math.pi  # overshoot of a reversal
        # Parallel lists of segments (start time, kind, start position, direction ±1).
        direction = 1.0 if self._rng.random() < 0.5 else -1.0
        self._starts: list[float] = [0.0]
        self._kinds: list[int] = [_RAMP]
        self._x0: list[float] = [0.0]
        self._dirs: list[float] = [direction]
        self._reversal_times: list[float] = []
        self._end_t = self._tr
        self._end_x = direction * self._v * self._tr * 0.5
        self._dir = direction
        self._extend(self.duration_s)

    def _extend(self, t_s: float) -> None:
        """Append stroke + reversal pairs until the schedule covers ``t_s``."""
        spec = self.spec
        lo = spec.min_stroke_fraction * spec.amplitude_m
        while self._end_t <= t_s:
            d = self._dir
            apex = d * float(self._rng.uniform(lo, spec.amplitude_m))
            r_start = apex - d * self._excursion
            length = (r_start - self._end_x) * d  # ≥ 0 by the StrokeSpec check
            self._starts.append(self._end_t)
            self._kinds.append(_STEADY)
            self._x0.append(self._end_x)
            self._dirs.append(d)
            t_rev = self._end_t + length / self._v
            self._starts.append(t_rev)
            self._kinds.append(_REVERSAL)
            self._x0.append(r_start)
            self._dirs.append(d)
            self._reversal_times.append(t_rev + 0.5 * self._tr)
            self._end_t = t_rev + self._tr
            self._end_x = r_start
            self._dir = -d

    def _segment(self, t_s: float) -> int:
        if t_s >= self._end_t:
            self._extend(t_s)
        return bisect.bisect_right(self._starts, t_s) - 1

    def position(self, t_s: float) -> float:
        if t_s <= 0.0:
            return 0.0
        i = self._segment(t_s)
        tau = t_s - self._starts[i]
        kind = self._kinds[i]
        if kind == _STEADY:
            return self._x0[i] + self._dirs[i] * self._v * tau
        if kind == _REVERSAL:
            return self._x0[i] + self._dirs[i] * self._excursion * math.sin(self._w * tau)
        return self._dirs[i] * 0.5 * self._v * (tau - math.sin(self._w * tau) / self._w)

    def velocity(self, t_s: float) -> float:
        if t_s <= 0.0:
            return 0.0
        i = self._segment(t_s)
        kind = self._kinds[i]
        if kind == _STEADY:
            return self._dirs[i] * self._v
        tau = t_s - self._starts[i]
        if kind == _REVERSAL:
            return self._dirs[i] * self._v * math.cos(self._w * tau)
        return self._dirs[i] * 0.5 * self._v * (1.0 - math.cos(self._w * tau))

    def position_velocity(self, t_s: float) -> tuple[float, float]:
        """``(position(t_s), velocity(t_s))``: the same two numbers, the segment found once."""
        if t_s <= 0.0:
            return 0.0, 0.0
        i = self._segment(t_s)
        tau = t_s - self._starts[i]
        kind = self._kinds[i]
        d = self._dirs[i]
        if kind == _STEADY:
            return self._x0[i] + d * self._v * tau, d * self._v
        wt = self._w * tau
        if kind == _REVERSAL:
            return self._x0[i] + d * self._excursion * math.sin(wt), d * self._v * math.cos(wt)
        return (
            d * 0.5 * self._v * (tau - math.sin(wt) / self._w),
            d * 0.5 * self._v * (1.0 - math.cos(wt)),
        )

    def is_steady(self, t_s: float) -> bool:
        """True inside the constant-velocity part of a stroke."""
        if t_s <= 0.0:
            return False
        return self._kinds[self._segment(t_s)] == _STEADY

    def sequence(self, t0_s: float, dt_s: float, n: int) -> np.ndarray:
        pos = self.position
        return np.fromiter((pos(t0_s + k * dt_s) for k in range(n)), dtype=float, count=n)

    def reversals(self, t0_s: float, t1_s: float) -> list[float]:
        if t1_s >= self._end_t:
            self._extend(t1_s)
        rt = self._reversal_times
        return rt[bisect.bisect_left(rt, t0_s) : bisect.bisect_left(rt, t1_s)]


# --------------------------------------------------------------------------------------------------


def make_trajectory(kind: str, seed: int, duration_s: float, **overrides: Any) -> Trajectory:
    """Build a target by name: ``"multisine"`` or ``"strokes"``; ``overrides`` set spec fields.

    >>> make_trajectory("strokes", seed=3, duration_s=20.0, speed_m_s=0.1).velocity(0.0)
    0.0
    """
    spec_cls: type[MultiSineSpec] | type[StrokeSpec]
    if kind == "multisine":
        spec_cls = MultiSineSpec
    elif kind == "strokes":
        spec_cls = StrokeSpec
    else:
        raise ValueError(f"unknown trajectory kind {kind!r}; expected 'multisine' or 'strokes'")
    names = {f.name for f in fields(spec_cls)}
    unknown = sorted(set(overrides) - names)
    if unknown:
        raise ValueError(f"unknown {kind} option(s) {unknown}; known: {sorted(names)}")
    for key in ("frequencies_hz", "weights"):
        if key in overrides and overrides[key] is not None:
            overrides[key] = tuple(float(x) for x in overrides[key])
    if kind == "multisine":
        return MultiSine(replace(MultiSineSpec(), **overrides), seed, duration_s)
    return Strokes(replace(StrokeSpec(), **overrides), seed, duration_s)


def _check_positive(name: str, value: float) -> None:
    if not (math.isfinite(value) and value > 0.0):
        raise ValueError(f"{name} must be finite and > 0, got {value!r}")
