"""A simulated person holding the robot handle (docs/design.md §4).

Theory of operation, one 1 ms tick:

1. **Seeing** — the screen is seen ``visual_delay_s`` late (Miall 2000): the box through an internal
   ring buffer, the target as ``target.position/velocity(t − delay)``.
2. **Deciding** — intermittent control (Miall, Weir & Stein 1993; Loram 2011): once the refractory
   period is over, evidence of a *perceived error* beyond the dead zone accumulates until it
   triggers a sub-movement. The perceived error compares the extrapolated seen target with where
   the box will be once what is already planned has run (efference copy: planned intent + the seen
   box-minus-intent offset, which carries the load lag and the coupling stretch).
3. **Planning** — each sub-movement (a) moves the held pursuit velocity to the seen target velocity
   and (b) adds a minimum-jerk correction aimed where the target will be when it ends (seen target
   + seen velocity × (delay + duration)), both with seeded gain errors. Extrapolating the *seen*,
   delayed velocity is what overshoots the target's turning points.
4. **Moving** — corrections superpose on the pursuit ramp into the intent x_d (Flash & Hogan 1985),
   which also yields to where partners move the hand. The arm renders it through its impedance, an
   internal-model feed-forward (inertia + an adaptive Coulomb estimate f̂·tanh(v_d/v0) that learns
   the task resistance), signal-dependent low-passed noise (Harris & Wolpert 1998), optional
   tremor, reflex and opposing bursts, then saturates at ``max_force_n``.

Sans-IO and deterministic: time is the argument, randomness comes from ``default_rng(seed)`` only.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import Protocol

import numpy as np

from devices.people.noise import MotorNoise, NormalBlock, UniformBlock
from devices.people.params import PersonParams
from devices.people.submovement import MAX_ACTIVE, SubmovementBank, VelocityRamp

# Independent random streams, so e.g. changing the noise level does not change the plan draws.
_STREAM_NOISE = 1
_STREAM_PLAN = 2
_STREAM_OPPOSE = 3


class TargetLike(Protocol):
    def position(self, t_s: float) -> float: ...

    def velocity(self, t_s: float) -> float: ...


def _seed_words(seed: int, stream: int) -> list[int]:
    # SeedSequence wants non-negative entropy; masking keeps negative seeds usable and distinct.
    return [seed & 0xFFFFFFFFFFFFFFFF, stream]


class SimulatedHuman:
    """One person: ``step`` once per tick returns the force the arm applies to the handle."""

    # Slots: with its ~50 attributes a person would get a full dict of its own (CPython 3.11
    # shares an instance's key table only up to 29 attributes), and each of the ~30 attribute
    # reads in a tick a dict probe; a slot is a fixed offset.
    __slots__ = (
        "_adapt", "_b0", "_b_relaxed", "_bank", "_box_buf", "_burst_end", "_burst_force",
        "_burst_inv_edge", "_burst_start", "_cc0", "_dead_zone", "_delay", "_dt", "_dur",
        "_evidence", "_evidence_threshold", "_fhat", "_gain_scale", "_inv_v0", "_inv_vb", "_k0",
        "_k_max", "_k_relaxed", "_m_ff", "_max_f", "_n_buf", "_next_allowed_s", "_next_burst",
        "_noise", "_onsets", "_opp_u", "_oppose", "_params", "_plan_n", "_pursuit", "_ramp",
        "_reflex_b", "_reflex_v", "_refractory", "_started", "_t_first", "_target",
        "_target_state", "_tremor", "_tremor_dphase", "_tremor_force", "_tremor_phase", "_vd",
        "_w", "_xd", "_xd_buf", "_yield",
    )  # fmt: skip

    def __init__(
        self, params: PersonParams, seed: int, target: TargetLike, dt_s: float = 0.001
    ) -> None:
        if not dt_s > 0.0:
            raise ValueError(f"dt_s must be > 0, got {dt_s}")
        p = params
        self._params = p
        self._target = target
        #: (position, velocity) of the target at a time: one call where the target has one (the
        #: game's targets' ``position_velocity``: the same two numbers in one pass), two
        #: otherwise.
        both = getattr(target, "position_velocity", None)
        self._target_state: Callable[[float], tuple[float, float]] = (
            both if both is not None else lambda t: (target.position(t), target.velocity(t))
        )
        self._dt = float(dt_s)

        follow = p.strategy == "follow"
        imp = p.follow_impedance_scale if follow else 1.0
        self._k_relaxed = p.arm_stiffness_n_per_m * imp
        self._k_max = p.arm_stiffness_max_n_per_m * imp
        self._b_relaxed = p.arm_damping_n_s_per_m * imp
        self._cc0 = p.cocontraction
        self._k0 = self._k_relaxed + (self._k_max - self._k_relaxed) * self._cc0
        # Damping grows like √K with co-contraction (a roughly constant damping ratio).
        self._b0 = self._b_relaxed * math.sqrt(self._k0 / self._k_relaxed)
        self._gain_scale = p.follow_gain_scale if follow else 1.0
        self._yield = (p.follow_yield_rate_per_s if follow else p.yield_rate_per_s) * dt_s
        self._dead_zone = p.dead_zone_m * (p.follow_dead_zone_scale if follow else 1.0)
        self._refractory = p.refractory_s * (p.follow_refractory_scale if follow else 1.0)
        self._delay = p.visual_delay_s
        # Σ excess·dt ≥ dead_zone·decision_time: an error of 2× the dead zone takes decision_time.
        self._evidence = 0.0
        self._evidence_threshold = self._dead_zone * p.decision_time_s / dt_s
        self._dur = p.submovement_duration_s
        self._max_f = p.max_force_n
        self._m_ff = p.internal_mass_kg
        # df̂/dt = (K/τ)·(x_d − x)·tanh(v_d/v0): a stiffness-normalised gradient step, so the lag
        # the impedance leaves under load decays with time constant ≈ τ while moving.
        self._adapt = self._k0 / p.load_adapt_tau_s * self._dt
        self._inv_v0 = 1.0 / p.load_adapt_v0_m_s
        self._reflex_b = p.reflex_damping_n_s_per_m
        self._reflex_v = p.reflex_threshold_m_s

        # Tremor as a force whose free-hand displacement amplitude is tremor_amplitude_m:
        # |K − mω² + iBω|·A (the tremor row of the people table, docs/design.md §4, gives mm).
        self._tremor = p.tremor_hz > 0.0 and p.tremor_amplitude_m > 0.0
        w = 2.0 * math.pi * p.tremor_hz
        self._tremor_dphase = w * self._dt
        self._tremor_force = p.tremor_amplitude_m * math.hypot(
            self._k0 - self._m_ff * w * w, self._b0 * w
        )

        self._oppose = p.strategy == "oppose"
        self._burst_force = p.oppose_force_frac * p.max_force_n
        self._inv_vb = 1.0 / p.oppose_v0_m_s

        self._noise = MotorNoise(
            p.noise_const_n,
            p.noise_frac,
            p.noise_tau_s,
            self._dt,
            np.random.default_rng(_seed_words(seed, _STREAM_NOISE)),
        )
        self._plan_n = NormalBlock(np.random.default_rng(_seed_words(seed, _STREAM_PLAN)), 256)
        self._opp_u = UniformBlock(np.random.default_rng(_seed_words(seed, _STREAM_OPPOSE)), 64)
        self._tremor_phase = 2.0 * math.pi * self._opp_u.next()

        self._n_buf = round(self._delay / self._dt) + 1
        self._box_buf = [0.0] * self._n_buf
        self._xd_buf = [0.0] * self._n_buf
        self._w = 0
        self._bank = SubmovementBank()
        self._ramp = VelocityRamp()
        self._pursuit = p.pursuit_gain * self._gain_scale
        self._xd = 0.0
        self._vd = 0.0
        self._started = False
        self._t_first = 0.0
        self._next_allowed_s = -math.inf
        self._fhat = min(max(p.load_ff_init_n, 0.0), self._max_f)
        self._onsets: list[float] = []
        self._burst_start = math.inf
        self._burst_end = -math.inf
        self._burst_inv_edge = 1.0
        self._next_burst = math.inf

    # ----------------------------------------------------------------------------------------------
    @property
    def params(self) -> PersonParams:
        return self._params

    @property
    def intent_m(self) -> float:
        """Current desired hand position x_d (m)."""
        return self._xd

    @property
    def intent_velocity_m_s(self) -> float:
        return self._vd

    @property
    def load_feedforward_n(self) -> float:
        """The learned Coulomb estimate f̂ (N)."""
        return self._fhat

    @property
    def submovement_onsets_s(self) -> list[float]:
        """Times sub-movements started (a copy)."""
        return list(self._onsets)

    def in_opposing_burst(self, t_s: float) -> bool:
        return self._burst_start <= t_s < self._burst_end

    # ----------------------------------------------------------------------------------------------
    def _begin(self, t_s: float, hand_x_m: float, box_x_m: float) -> None:
        # Before the first tick the person saw the scene still, with the hand at rest where it is.
        self._started = True
        self._t_first = t_s
        self._bank.reset(hand_x_m)
        self._ramp.reset(t_s, 0.0)
        self._xd = hand_x_m
        for i in range(self._n_buf):
            self._box_buf[i] = box_x_m
            self._xd_buf[i] = hand_x_m
        if self._oppose:
            self._next_burst = t_s + self._oppose_interval()

    def _oppose_interval(self) -> float:
        p = self._params
        lo, hi = p.oppose_interval_min_s, p.oppose_interval_max_s
        return lo + (hi - lo) * self._opp_u.next()

    def _start_burst(self, t_s: float) -> None:
        p = self._params
        lo, hi = p.oppose_burst_min_s, p.oppose_burst_max_s
        d = lo + (hi - lo) * self._opp_u.next()
        self._burst_start = t_s
        self._burst_end = t_s + d
        self._burst_inv_edge = 1.0 / min(p.oppose_edge_s, d / 3.0)
        self._next_burst = self._burst_end + self._oppose_interval()

    def _plan(self, t_s: float, seen_x: float, seen_v: float, offset: float) -> None:
        p = self._params
        normal = self._plan_n.next
        sd = p.amplitude_gain_sd
        d = self._dur * min(max(1.0 + p.submovement_duration_jitter_frac * normal(), 0.7), 1.4)
        # Pursuit: hold (a fraction of) the seen target velocity from now on, misjudged by the gain
        # error too. Seen velocity is `delay` old: this is what carries the hand past reversals.
        ramp = self._ramp
        ramp.change(t_s, d, self._pursuit * seen_v * (1.0 + sd * normal()))
        # Correction: aim where the target will be when this sub-movement ends (delay + duration
        # ahead of what is seen), less the box's offset from the intent, with a gain error.
        bank = self._bank
        planned = bank.endpoint + ramp.x_end
        error = seen_x + seen_v * (self._delay + d) - offset - planned
        gain = self._gain_scale * (1.0 + sd * normal())
        lim = p.rail_half_m
        goal = min(max(planned + gain * error, -lim), lim)
        bank.start(t_s, d, goal - planned)
        refr = self._refractory * min(max(1.0 + p.refractory_jitter_frac * normal(), 0.7), 1.3)
        self._next_allowed_s = t_s + refr
        self._onsets.append(t_s)

    # ----------------------------------------------------------------------------------------------
    def step(self, t_s: float, hand_x_m: float, hand_v_m_s: float, box_x_m: float) -> float:
        """One tick: the force (N, + toward +x) the arm applies to the handle.

        ``box_x_m`` is the box on screen now; the person delays it internally. Hand mass is not
        subtracted: the robot model carries it in its moving mass.
        """
        if not self._started:
            self._begin(t_s, hand_x_m, box_x_m)

        # 1. Seeing: ring buffers hold the last delay+1 ticks; slot r is `delay` ticks old.
        n_buf = self._n_buf
        w = self._w + 1
        if w >= n_buf:
            w = 0
        self._w = w
        r = w + 1
        if r >= n_buf:
            r = 0
        box_buf = self._box_buf
        xd_buf = self._xd_buf
        box_buf[w] = box_x_m
        bank = self._bank

        # 2.–3. Deciding and planning, only once the refractory period is over.
        if t_s >= self._next_allowed_s and bank.n_active < MAX_ACTIVE:
            delay = self._delay
            ts = t_s - delay
            if ts < self._t_first:
                ts = self._t_first
            seen_x, seen_v = self._target_state(ts)
            offset = box_buf[r] - xd_buf[r]
            ramp = self._ramp
            # Will the box, once the running corrections end, be where the target is then?
            t_h = bank.end_s if bank.end_s > ramp.t_end else ramp.t_end
            if t_h < t_s:
                t_h = t_s
            # ramp.position_at(t_h), written out: t_h ≥ ramp.t_end, where the ramp is the straight
            # line of its held velocity (a call less on most ticks).
            planned = bank.endpoint + (ramp.x_end + ramp.v1 * (t_h - ramp.t_end))
            perceived = seen_x + seen_v * (delay + t_h - t_s) - offset - planned
            # Decision by accumulating evidence of error beyond the dead zone (a drift-to-threshold
            # decision, as in event-triggered intermittent control, Gawthrop & Loram 2011): a big
            # error triggers at once, one just past the dead zone only if it persists.
            excess = (perceived if perceived >= 0.0 else -perceived) - self._dead_zone
            if excess > 0.0:
                ev_acc = self._evidence + excess
                if ev_acc >= self._evidence_threshold:
                    self._evidence = 0.0
                    self._plan(t_s, seen_x, seen_v, offset)
                else:
                    self._evidence = ev_acc
            else:
                self._evidence = 0.0

        # 4. Moving. The plan first yields to where the hand is being moved (haptic goal
        # integration, Takagi 2017): an intent held far from a hand that partners drag would
        # otherwise fight them.
        if self._yield:
            drift = (hand_x_m - self._xd) * self._yield
            bank.base += drift
            bank.endpoint += drift
        bank.evaluate(t_s)
        ramp = self._ramp
        ramp.evaluate(t_s)
        xd = bank.x + ramp.x
        vd = bank.v + ramp.v
        self._xd = xd
        self._vd = vd
        xd_buf[w] = xd

        k = self._k0
        b = self._b0
        e = xd - hand_x_m
        ev = vd - hand_v_m_s
        th = math.tanh(vd * self._inv_v0)
        force = k * e + b * ev + self._m_ff * (bank.a + ramp.a) + self._fhat * th

        if self._oppose:
            if t_s >= self._next_burst:
                self._start_burst(t_s)
            if self._burst_start <= t_s < self._burst_end:
                # Fig. S5: a burst against the current motion, with co-contraction (stiffer arm).
                # Envelope: raised-cosine edges of oppose_edge_s around a plateau.
                u = t_s - self._burst_start
                rest = self._burst_end - t_s
                env = (u if u < rest else rest) * self._burst_inv_edge
                if env < 1.0:
                    sn = math.sin(1.5707963267948966 * env)
                    env = sn * sn
                else:
                    env = 1.0
                cc = self._cc0 + (1.0 - self._cc0) * env
                k2 = self._k_relaxed + (self._k_max - self._k_relaxed) * cc
                b2 = self._b_relaxed * math.sqrt(k2 / self._k_relaxed)
                force += (k2 - k) * e + (b2 - b) * ev
                force -= self._burst_force * env * math.tanh(hand_v_m_s * self._inv_vb)

        # Load adaptation (internal model of the task resistance): learn while moving.
        fhat = self._fhat + self._adapt * e * th
        if fhat < 0.0:
            fhat = 0.0
        elif fhat > self._max_f:
            fhat = self._max_f
        self._fhat = fhat

        force += self._noise.sample(force)

        if self._reflex_b > 0.0:
            # Velocity-dependent stretch reflex (spasticity): resists fast imposed stretch.
            vt = self._reflex_v
            if ev > vt:
                force += self._reflex_b * (ev - vt)
            elif ev < -vt:
                force += self._reflex_b * (ev + vt)

        if self._tremor:
            ph = self._tremor_phase + self._tremor_dphase
            if ph > 6.283185307179586:
                ph -= 6.283185307179586
            self._tremor_phase = ph
            force += self._tremor_force * math.sin(ph)

        mf = self._max_f
        if force > mf:
            return mf
        if force < -mf:
            return -mf
        return force
