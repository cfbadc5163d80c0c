"""ILMP — the imitation-learning-based motion predictor (paper: Methods, eq. 5, "Online motion
prediction"), with the guard that keeps a learned model inside the feedback loop safe.

On every packet (sent at t0, with the history of the last packets and the target sequence) the
MLP predicts the next ``horizon`` velocities at T_net spacing. They are held over their 10-ms
intervals (each is the mean velocity of its interval, so this reproduces the positions exactly
at the T_net grid), integrated at T_loc from the latest received position,

    x̂_j = x(t0) + Σ_{r=1..j} v̂_r · T_loc,

and the state at age t − t0 is read off every 1 ms tick: at t0 + t_d when the packet arrives,
then one step further each tick until the next packet. Beyond the horizon it rolls on with the
last predicted velocity. The velocity handed to the coupling's damper is read 2.5 ms earlier:
the copy P_ji stands for the partner's proxy as their terminal measures it, and a terminal's
velocity estimate lags the motion by that much (without it the ILMP's more up-to-date velocity
added ≈ 2 % to the resultant force at 10 ms).

**The guard** is part of the predictor, not an option:

- predicted velocities are bounded to what a human arm does (``v_max``, and ``a_max`` between
  successive 10-ms knots);
- the ILMP state may leave the CVMP state (latest x + v·age) by at most r(age) = r₀ + ½·a_g·age²
  — the deviation a bounded acceleration a_g allows — applied as a soft clip r·tanh(d/r), which
  is smooth in d, so there is never a force step;
- when a packet's prediction would need more than that (the model is out of its depth), the
  predictor falls back to CVMP: a trust weight ramps from 1 to 0 over ``fallback_packets``
  packets, and back when the model agrees with physics again. Fallbacks are counted.

For the ablation study only (``bench/ablation.py``: the ILMP as the paper built it), two runtime
switches, :class:`ILMPOptions`: the guard off (the network's rollout used as it is — no human
limits, no soft clip, no fallback) and the damper's velocity lag. Their defaults are the shipped
behaviour, operation for operation.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import asdict, dataclass
from typing import Final, NamedTuple, Protocol

import numpy as np

from game.params import T_LOC_S
from game.state import TerminalState
from predictors.base import Channel, channel_state
from predictors.cvmp import MAX_EXTRAPOLATION_S
from predictors.features import POSITIONS, SERIES, FeatureSpec
from predictors.model_file import ChannelModel

#: Row of each series in the history buffer: the packet's fields 3..7, in packet order.
_SERIES_INDEX = {name: i for i, name in enumerate(SERIES)}
assert TerminalState._fields[3:8] == SERIES, "the history buffer reads packet fields 3..7"


#: Lag of a terminal's velocity estimate behind the motion: its 80-Hz low-pass (2 ms) and half a
#: sample of the backward difference (``devices.simulated_robot.RobotParams``).
VELOCITY_LAG_S = 0.0025


class ILMPPlan(NamedTuple):
    """What one packet's MLP step leaves for the 1 kHz reads (:meth:`ILMPredictor.plan`):
    the packet's send time and channel state (the CVMP anchor), the rolled-out 10-ms knots
    (empty until the history is full: CVMP then), the guard's trust and the receive time the
    guard judged the packet's age at. Plain floats and lists, so it crosses a process pipe as
    cheaply as a packet."""

    t0_s: float
    x0_m: float
    v0_m_s: float
    knots_x: list[float]
    knots_v: list[float]
    trust: float
    #: The ``t_received_s`` :meth:`ILMPredictor.plan` was given: a reader does not need it, but
    #: a replay of what the reader rendered does (the guard's trust depends on it; the agent's
    #: trial log keeps it, devices/agent/trial_log.py ``rx``).
    t_rx_s: float


#: The longest gap between received packets the history is interpolated across (a lost packet
#: or two, a perceptual deadband's quiet stretch); a longer one starts the history again.
MAX_BRIDGED_GAP_S = 0.06
#: Received packets kept for rebuilding the history (it spans 100 ms; packets come ≤ every 1 ms).
RECENT_MAX = 256

#: An :class:`ILMPPlan` as a plain tuple (how it crosses the agent's pipe).
PlanWire = tuple[float, float, float, list[float], list[float], float, float]
#: Where a :data:`PlanWire` holds ``t_rx_s`` (the loop reads the pipe's tuples by position).
PLAN_T_RX_AT: Final = 6


@dataclass(frozen=True)
class ILMPOptions:
    """Runtime switches of the ILMP for ablations (defaults: the shipped predictor).

    ``guard=False`` is the paper's online predictor (Methods, "Online motion prediction"): the
    rolled-out state is used as the network gives it. ``velocity_lag_s`` is how late the
    damper's velocity is read (:data:`VELOCITY_LAG_S`; 0 = the rollout's own velocity).
    ``bridge_gap_s`` is the longest gap between received packets the history is interpolated
    across (:data:`MAX_BRIDGED_GAP_S`); longer deadband intervals want longer bridges
    (bench/README.md, deadband thresholds).
    They are an explicit argument (``make_predictor(..., ilmp_options=)``,
    ``Terminal(ilmp_options=)``, ``TrialConfig.ilmp_options``), never read from a model file: a
    file cannot switch the guard off.
    """

    guard: bool = True
    velocity_lag_s: float = VELOCITY_LAG_S
    bridge_gap_s: float = MAX_BRIDGED_GAP_S

    def __post_init__(self) -> None:
        if not (math.isfinite(self.velocity_lag_s) and self.velocity_lag_s >= 0.0):
            raise ValueError(f"velocity_lag_s must be finite and ≥ 0, not {self.velocity_lag_s}")
        if not (math.isfinite(self.bridge_gap_s) and 0.0 < self.bridge_gap_s <= 1.0):
            raise ValueError(f"bridge_gap_s must be in (0, 1] s, not {self.bridge_gap_s}")


class TargetWindow(Protocol):
    def window(self, t0_s: float, spec: FeatureSpec) -> np.ndarray: ...


class TrajectoryWindow:
    """Target positions around t0 for the features.

    Packets come every T_net, so the window usually slides by one sample: then only the new
    sample is computed. Any other t0 recomputes it whole. All partners' predictors in a terminal
    share one window.
    """

    def __init__(self, trajectory: object) -> None:
        self._trajectory = trajectory
        self._key: tuple[float, int, int] | None = None
        self._array = np.zeros(0)

    def window(self, t0_s: float, spec: FeatureSpec) -> np.ndarray:
        key = (t0_s, spec.target_from, spec.n_targets)
        if key == self._key:
            return self._array
        last = self._key
        dt = spec.t_net_s
        arr = self._array
        if last is not None and last[1:] == key[1:] and abs(t0_s - last[0] - dt) < 1e-9:
            arr[:-1] = arr[1:]
            arr[-1] = self._trajectory.position(t0_s + spec.target_to * dt)  # type: ignore[attr-defined]
        else:
            start = t0_s + spec.target_from * dt
            seq = self._trajectory.sequence(start, dt, spec.n_targets)  # type: ignore[attr-defined]
            self._array = np.array(seq, dtype=float)
        self._key = key
        return self._array


@dataclass(frozen=True)
class GuardParams:
    #: Fastest hand the model may predict, and the largest change between 10-ms knots.
    v_max_m_s: float = 1.5
    a_max_m_s2: float = 30.0
    #: Allowed deviation from the CVMP state: r₀ + ½·a_g·age² (soft-clipped).
    radius0_m: float = 0.0005
    accel_m_s2: float = 1.0
    #: A prediction this many radii away from CVMP means the model is out of its depth: fall
    #: back to CVMP, ramping the trust over ``fallback_packets`` packets (10 ms each).
    fallback_radii: float = 4.0
    fallback_packets: int = 10

    def to_json(self) -> dict[str, float]:
        return {k: float(v) for k, v in asdict(self).items()}

    @classmethod
    def from_json(cls, d: dict[str, float]) -> GuardParams:
        known = {k: d[k] for k in asdict(cls()) if k in d}
        if "fallback_packets" in known:
            known["fallback_packets"] = int(known["fallback_packets"])
        return cls(**known)  # type: ignore[arg-type]


class ILMPredictor:
    name = "ilmp"

    def __init__(
        self,
        channel: Channel,
        model: ChannelModel,
        target: TargetWindow,
        guard: GuardParams | None = None,
        t_loc_s: float = T_LOC_S,
        *,
        velocity_lag_s: float = VELOCITY_LAG_S,
        guard_enabled: bool = True,
        bridge_gap_s: float = MAX_BRIDGED_GAP_S,
    ) -> None:
        if model.features.channel != channel.value:
            raise ValueError(
                f"a {model.features.channel} model cannot predict the {channel.value} channel"
            )
        self.channel = channel
        self.model = model
        self.spec = model.features
        self.target = target
        self.guard = guard or GuardParams()
        self.t_loc_s = t_loc_s
        # Ablation switches (ILMPOptions); the defaults are the shipped predictor.
        self.options = ILMPOptions(
            guard=guard_enabled, velocity_lag_s=velocity_lag_s, bridge_gap_s=bridge_gap_s
        )
        self._lag = velocity_lag_s
        self._guarded = guard_enabled
        spec = self.spec
        self._per = max(1, round(spec.t_net_s / t_loc_s))
        h = spec.history
        # The input vector lives in one preallocated array; its first part is a view of the
        # rolling 100-Hz history (one row per input series, oldest first), the rest the target
        # window. Positions are made relative to the latest own position inside the first
        # layer (below), so a packet costs one shift, one write and the matrix products.
        self._flat = np.zeros(spec.n_inputs)
        self._hist = self._flat[: len(spec.inputs) * h].reshape(len(spec.inputs), h)
        # The history as one contiguous run of doubles, shifted and written through a memoryview:
        # a 1-D shift by one moves every series one sample older (each series' oldest lands in
        # the slot of the previous series' newest, which the write of the new column replaces),
        # the same bytes as shifting the rows, without numpy's per-call cost on strided slices.
        self._n_hist = len(spec.inputs) * h
        self._cells = self._flat.data.cast("B").cast("d")
        self._packet_fields = [3 + _SERIES_INDEX[name] for name in spec.inputs]
        #: (index in the input vector, packet field) of each series' newest sample.
        self._newest_at = [(r * h + h - 1, f) for r, f in enumerate(self._packet_fields)]
        self._own_row = spec.inputs.index(spec.own)
        self._own_field = self._packet_fields[self._own_row]
        self._targets_at = len(spec.inputs) * h
        self._fold(model)
        # Per-tick constants of the guard (the same numbers as computing them each time).
        g = self.guard
        self._t_net = spec.t_net_s
        self._half_t_net = 0.5 * spec.t_net_s
        self._r0 = g.radius0_m
        self._half_accel = 0.5 * g.accel_m_s2
        self._accel = g.accel_m_s2
        self._rv0 = g.radius0_m / spec.t_net_s
        # Counters the benchmark reports.
        self.predictions = 0
        self.saturated = 0
        self.fallbacks = 0
        self.reset()

    def _fold(self, model: ChannelModel) -> None:
        """Fold normalisation and the relative-position shift into the first and last layers.

        With z = (x − μ)/σ and x = x_raw − ref·mask (mask marks positions): W₁z + b₁ =
        (W₁/σ)·x_raw + (b₁ − (W₁/σ)·μ) − ref·(W₁/σ)·mask; and y = σ_y·(W_L h + b_L) + μ_y.
        Same numbers as the plain network on normalised features (a test holds them equal).
        """
        spec = self.spec
        ws = [w.copy() for w in model.mlp.weights]
        bs = [b.copy() for b in model.mlp.biases]
        x_mean, x_std = np.asarray(spec.x_mean), np.asarray(spec.x_std)
        y_mean, y_std = np.asarray(spec.y_mean), np.asarray(spec.y_std)
        mask = np.zeros(spec.n_inputs)
        for i, name in enumerate(spec.inputs):
            if name in POSITIONS:
                mask[i * spec.history : (i + 1) * spec.history] = 1.0
        mask[self._targets_at :] = 1.0
        ws[0] = ws[0] / x_std[None, :]
        bs[0] = bs[0] - ws[0] @ x_mean
        self._ref_gain = ws[0] @ mask
        ws[-1] = ws[-1] * y_std[:, None]
        bs[-1] = bs[-1] * y_std + y_mean
        self._ws = ws
        self._bs = bs
        self._outs = [np.zeros(w.shape[0]) for w in ws]
        self._shift = np.zeros(ws[0].shape[0])
        self._relu = model.mlp.activation == "relu"

    def reset(self) -> None:
        self._flat[:] = 0.0
        self._count = 0
        #: The last packets received (t_sent, the input series' values), for rebuilding the
        #: history when packets are lost or irregular (_rebuild_history).
        self._recent: deque[tuple[float, list[float]]] = deque(maxlen=RECENT_MAX)
        self._t0 = -1.0e300
        self._x0 = 0.0
        self._v0 = 0.0
        self._have = False
        self._knots_x: list[float] = []  # positions at t0 + i·T_net, i = 0..m
        self._knots_v: list[float] = []  # interval velocities v̂_1..v̂_m
        self._trust = 1.0
        self._trust_target = 1.0

    # -- packets --------------------------------------------------------------------------
    def observe(self, packet: TerminalState, t_received_s: float) -> None:
        self._observe(packet, t_received_s)

    def plan(self, packet: TerminalState, t_received_s: float) -> ILMPPlan | None:
        """The per-packet step (history, MLP, rollout, guard's trust); returns what a reader
        needs to follow it (:meth:`apply`), or None for an old or duplicate packet.

        The device agent runs this in its network process and only :meth:`apply` in the 1 kHz
        loop (``devices.agent.partner_plans``, docs/design.md "Where the ILMP's network runs"):
        the MLP is most of a 3-user ILMP tick's cost and is needed once per packet, not per tick.
        """
        if not self._observe(packet, t_received_s):
            return None
        return ILMPPlan(
            self._t0, self._x0, self._v0, self._knots_x, self._knots_v, self._trust, t_received_s
        )

    def apply(self, plan: PlanWire) -> None:
        """Follow a plan made by another instance's :meth:`plan` for the same channel (the same
        state as if this instance had planned it; the history and the MLP are not touched)."""
        t0, x0, v0, knots_x, knots_v, trust, _ = plan
        if t0 <= self._t0:
            return  # an older plan (reordered): never move back
        self._t0 = t0
        self._x0 = x0
        self._v0 = v0
        self._have = True
        self._knots_x = knots_x
        self._knots_v = knots_v
        self._trust = trust

    def _observe(self, packet: TerminalState, t_received_s: float) -> bool:
        if packet.t_sent_s <= self._t0:
            return False  # old or duplicate: a reordered link must not move us back
        gap = packet.t_sent_s - self._t0
        self._t0 = packet.t_sent_s
        self._x0, self._v0 = channel_state(packet, self.channel)
        self._have = True
        spec = self.spec
        recent = self._recent
        recent.append((packet.t_sent_s, [packet[f] for f in self._packet_fields]))
        if abs(gap - spec.t_net_s) > 0.5 * self.t_loc_s:
            # Off the 10-ms grid: a lost, dropped-as-late or (deadband) unsent packet, or the
            # first. The history is rebuilt on the grid ending at this packet from what arrived,
            # not started again: a single lost packet must not leave the ILMP on CVMP for a
            # whole history length (100 ms).
            self._rebuild_history()
        else:
            cells = self._cells
            n = self._n_hist
            cells[0 : n - 1] = cells[1:n]
            for i, field in self._newest_at:
                cells[i] = packet[field]
            self._count += 1
        if self._count < spec.history:
            self._knots_x = []
            return True
        flat = self._flat
        flat[self._targets_at :] = self.target.window(self._t0, spec)
        # The latest own position, as the history holds it (a float64 of the packet's field).
        ref = float(packet[self._own_field])
        # The layers, in place into preallocated buffers (numpy's per-call overhead, not the
        # arithmetic, is what a 64-unit network costs).
        ws, bs, outs = self._ws, self._bs, self._outs
        h = outs[0]
        np.dot(ws[0], flat, out=h)
        h += bs[0]
        shift = self._shift
        np.multiply(self._ref_gain, ref, out=shift)
        h -= shift
        for i in range(1, len(ws)):
            if self._relu:
                np.maximum(h, 0.0, out=h)
            else:
                np.tanh(h, out=h)
            np.dot(ws[i], h, out=outs[i])
            h = outs[i]
            h += bs[i]
        self._rollout(h.tolist())
        self.predictions += 1
        # Would the state at the measured delay need more than the guard allows?
        age = t_received_s - self._t0
        d = abs(self._position(age) - (self._x0 + self._v0 * age))
        r = self._radius(age)
        if d > r:
            self.saturated += 1  # with the guard off: the packets it would have clipped
        if not self._guarded:
            return True  # no guard: never falls back (the trust stays 1)
        if d > self.guard.fallback_radii * r:
            if self._trust_target == 1.0:
                self.fallbacks += 1
            self._trust_target = 0.0
        else:
            self._trust_target = 1.0
        step = 1.0 / self.guard.fallback_packets
        if self._trust < self._trust_target:
            self._trust = min(self._trust_target, self._trust + step)
        elif self._trust > self._trust_target:
            self._trust = max(self._trust_target, self._trust - step)
        return True

    def _rebuild_history(self) -> None:
        """The 100-Hz history at t0 − k·T_net (k = H−1 … 0) from the packets received, linear
        between neighbours; a grid point older than the oldest packet kept, or across a gap of
        more than the bridge (:data:`MAX_BRIDGED_GAP_S` unless the options say otherwise), is
        not history: the count starts after it."""
        spec = self.spec
        h = spec.history
        t_net = spec.t_net_s
        tol = 0.5 * self.t_loc_s
        recent = self._recent
        bridge = self.options.bridge_gap_s
        samples = list(recent)
        cells = self._cells
        n_series = len(self._packet_fields)
        j = len(samples) - 1
        count = 0
        # Newest grid point first, walking back through the received samples.
        for back in range(h):
            t_k = self._t0 - back * t_net
            while j > 0 and samples[j - 1][0] > t_k - tol and samples[j][0] > t_k + tol:
                j -= 1
            t_hi, hi = samples[j]
            if abs(t_hi - t_k) <= tol:
                values = hi
            elif j > 0 and t_hi > t_k:
                t_lo, lo = samples[j - 1]
                if t_hi - t_lo > bridge:
                    break
                u = (t_k - t_lo) / (t_hi - t_lo)
                values = [a + (b - a) * u for a, b in zip(lo, hi, strict=True)]
            else:
                break  # older than anything kept
            col = h - 1 - back
            for r in range(n_series):
                cells[r * h + col] = values[r]
            count += 1
        self._count = count
        # Keep what the next rebuild can use (the history window and one sample before it).
        horizon = self._t0 - (h - 1) * t_net - bridge
        while len(recent) > 2 and recent[1][0] < horizon:
            recent.popleft()

    def _rollout(self, v_pred: list[float]) -> None:
        """Guard the predicted velocities, then integrate them to the 10-ms knots.

        ``v_pred`` is the network's output: residuals over the latest received velocity when the
        model was trained so (``spec.residual``), else the velocities themselves.
        """
        g = self.guard
        vmax = g.v_max_m_s
        dv = g.a_max_m_s2 * self.spec.t_net_s
        t_net = self.spec.t_net_s
        residual = self.spec.residual
        v0 = self._v0
        prev = v0
        x = self._x0
        xs = [x]
        vs = []
        if not self._guarded:
            # The paper's rollout: the network's velocities as they are.
            for u in v_pred:
                v = u + v0 if residual else u
                x += v * t_net
                xs.append(x)
                vs.append(v)
            self._knots_x = xs
            self._knots_v = vs
            return
        for u in v_pred:
            v = u + v0 if residual else u
            # Human limits: speed, then the change between successive knots.
            if v > vmax:
                v = vmax
            elif v < -vmax:
                v = -vmax
            if v > prev + dv:
                v = prev + dv
            elif v < prev - dv:
                v = prev - dv
            x += v * t_net
            xs.append(x)
            vs.append(v)
            prev = v
        self._knots_x = xs
        self._knots_v = vs

    # -- ticks ----------------------------------------------------------------------------
    def _radius(self, age: float) -> float:
        g = self.guard
        return g.radius0_m + 0.5 * g.accel_m_s2 * age * age

    def _position(self, age: float) -> float:
        """The rolled-out position at ``age`` after t0 (on the T_loc grid).

        x̂_j = x(t0) + Σ_{r≤j} v̂_r·T_loc with v̂ held over its interval — evaluated from the
        10-ms knots, which gives the same number without a 1-kHz array. Beyond the horizon it
        rolls on with the last velocity.
        """
        j = int(age / self.t_loc_s + 0.5)
        if j < 0:
            j = 0
        per = self._per
        vs = self._knots_v
        m = len(vs)
        i = j // per
        if i >= m:
            return self._knots_x[-1] + vs[-1] * (j - m * per) * self.t_loc_s
        return self._knots_x[i] + vs[i] * (j - i * per) * self.t_loc_s

    def _velocity(self, age: float) -> float:
        """The predicted velocity at ``age`` for the coupling's damper: linear through the
        interval mid-points (no 10-ms steps), from the latest received velocity at age 0."""
        per_s = self.spec.t_net_s
        vs = self._knots_v
        if age <= 0.0:
            return self._v0
        u = age / per_s - 0.5  # knot k (0-based) sits at (k + 0.5)·T_net
        if u < 0.0:
            return self._v0 + (vs[0] - self._v0) * (age / (0.5 * per_s))
        k = int(u)
        if k >= len(vs) - 1:
            return vs[-1]
        return vs[k] + (vs[k + 1] - vs[k]) * (u - k)

    def predict(self, t_s: float) -> tuple[float, float] | None:
        """The guarded ILMP state at ``t_s``.

        Runs per partner and channel on every 1 ms tick, so :meth:`_position`,
        :meth:`_velocity` and :meth:`_radius` are written out here, operation for operation
        (``tests/predictors/test_ilmp_fast_paths.py`` holds the two equal).
        """
        if not self._have:
            return None
        # The same age rule as CVMP (cvmp.extrapolation_age), whose state the guard anchors to.
        age = t_s - self._t0
        if age < 0.0:
            age = 0.0
        elif age > MAX_EXTRAPOLATION_S:
            age = MAX_EXTRAPOLATION_S
        v0 = self._v0
        x_cv = self._x0 + v0 * age
        knots_x = self._knots_x
        w = self._trust
        if not knots_x or w == 0.0:
            return x_cv, v0
        vs = self._knots_v
        m = len(vs)
        # x̂ at this age (_position): the knot before it plus its held velocity (age ≥ 0 here).
        t_loc = self.t_loc_s
        per = self._per
        j = int(age / t_loc + 0.5)
        i = j // per
        if i >= m:
            x_il = knots_x[-1] + vs[-1] * (j - m * per) * t_loc
        else:
            x_il = knots_x[i] + vs[i] * (j - i * per) * t_loc
        # The copy stands for the partner's proxy as their terminal measures it (P_ji copies
        # P_jj): its velocity is a filtered estimate that lags the motion, so read it that late
        # (_velocity: linear through the interval mid-points).
        age_v = age - self._lag
        if age_v <= 0.0:
            v_il = v0
        else:
            u = age_v / self._t_net - 0.5
            if u < 0.0:
                v_il = v0 + (vs[0] - v0) * (age_v / self._half_t_net)
            else:
                k = int(u)
                v_il = vs[-1] if k >= m - 1 else vs[k] + (vs[k + 1] - vs[k]) * (u - k)
        if not self._guarded:
            # No guard (ablation): the rollout as it is. r·tanh(d/r) with r = ∞ would be NaN.
            return x_il, v_il
        # The guard's soft clip around CVMP, radius r(age) = r₀ + ½·a_g·age² (_radius).
        r = self._r0 + self._half_accel * age * age
        x = x_cv + w * r * math.tanh((x_il - x_cv) / r)
        rv = self._rv0 + self._accel * age
        v = v0 + w * rv * math.tanh((v_il - v0) / rv)
        return x, v
