"""The ILMP's input features and output targets (paper: Methods, "Model training for ILMP").

This module is the definition: :func:`trial_samples` builds training data from it (vectorised
over a recorded trial) and :func:`features_at` builds one packet's input. The 1 kHz process
uses a faster equivalent in ``predictors/ilmp.py`` (a rolling buffer, the shifts folded into the
first layer); ``tests/predictors/test_ilmp.py`` holds it equal to :func:`features_at`, so what
the model learns is what it is asked.

At a packet sent at t0 (index k on the 100-Hz grid) the input is, per the paper, the last
``history`` samples (k−H+1 … k) of the remote user's position and velocity and of its box
replica's position (+ the box's velocity for the box model), and the target positions from
−10 to +50 T_net (k−10 … k+50). Our default adds the handle force history, which leads the motion.
The output is the next ``horizon`` velocities at T_net spacing, each the mean velocity over its
interval, v_j = (x_{k+j} − x_{k+j−1}) / T_net, so integrating them reproduces the positions;
by default as the residual v_j − v_k over the latest received velocity (``residual``).

Positions enter relative to the latest received position of the predicted channel (the model is
translation invariant: it never learns where on the rail a trial happened); velocities and forces
enter as they are. All of it is then z-scored with the training set's statistics (saved with the
weights).
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, field
from typing import Any

import numpy as np
from numpy.typing import NDArray

from game.params import T_NET_S

FloatArray = NDArray[np.float64]

#: Per-sample series a recording holds for each user (the terminal's 100-Hz state packets).
SERIES = ("proxy_x_m", "proxy_v_m_s", "box_x_m", "box_v_m_s", "handle_force_n")
#: Which series are positions (made relative to the latest sample of the predicted channel).
POSITIONS = frozenset({"proxy_x_m", "box_x_m"})

PAPER_USER_INPUTS = ("proxy_x_m", "proxy_v_m_s", "box_x_m")
PAPER_BOX_INPUTS = ("proxy_x_m", "proxy_v_m_s", "box_x_m", "box_v_m_s")


@dataclass(frozen=True)
class FeatureSpec:
    """The layout of one model's input and output; saved with its weights."""

    #: "proxy" (the remote user, the paper's user model) or "box" (the remote box replica).
    channel: str
    inputs: tuple[str, ...]
    history: int = 10
    target_from: int = -10
    target_to: int = 50
    horizon: int = 10
    t_net_s: float = T_NET_S
    #: Learn the velocities *relative to the latest received one* (what CVMP would predict), so
    #: a model that knows nothing predicts CVMP instead of nonsense.
    residual: bool = True
    #: Normalisation (filled in by training): mean and SD of the input and output vectors.
    x_mean: tuple[float, ...] = field(default=(), compare=False)
    x_std: tuple[float, ...] = field(default=(), compare=False)
    y_mean: tuple[float, ...] = field(default=(), compare=False)
    y_std: tuple[float, ...] = field(default=(), compare=False)

    def __post_init__(self) -> None:
        if self.channel not in ("proxy", "box"):
            raise ValueError(f"channel must be 'proxy' or 'box', not {self.channel!r}")
        unknown = set(self.inputs) - set(SERIES)
        if unknown:
            raise ValueError(f"unknown input series {sorted(unknown)}; known: {SERIES}")
        if self.history < 1 or self.horizon < 1 or self.target_to < self.target_from:
            raise ValueError("history and horizon must be ≥ 1 and the target window non-empty")

    @property
    def own(self) -> str:
        """The position series this model predicts (and makes the others relative to)."""
        return "proxy_x_m" if self.channel == "proxy" else "box_x_m"

    @property
    def own_velocity(self) -> str:
        return "proxy_v_m_s" if self.channel == "proxy" else "box_v_m_s"

    @property
    def n_targets(self) -> int:
        return self.target_to - self.target_from + 1

    @property
    def n_inputs(self) -> int:
        return self.history * len(self.inputs) + self.n_targets

    def to_json(self) -> dict[str, Any]:
        d = asdict(self)
        d["inputs"] = list(self.inputs)
        for k in ("x_mean", "x_std", "y_mean", "y_std"):
            d[k] = list(d[k])
        return d

    @classmethod
    def from_json(cls, d: dict[str, Any]) -> FeatureSpec:
        kw = dict(d)
        kw["inputs"] = tuple(kw["inputs"])
        for k in ("x_mean", "x_std", "y_mean", "y_std"):
            kw[k] = tuple(float(v) for v in kw.get(k, ()))
        return cls(**kw)


def user_spec(paper: bool = False, horizon: int = 10) -> FeatureSpec:
    inputs = PAPER_USER_INPUTS if paper else (*PAPER_USER_INPUTS, "handle_force_n")
    return FeatureSpec(channel="proxy", inputs=inputs, horizon=horizon)


def box_spec(paper: bool = False, horizon: int = 10) -> FeatureSpec:
    inputs = PAPER_BOX_INPUTS if paper else (*PAPER_BOX_INPUTS, "handle_force_n")
    return FeatureSpec(channel="box", inputs=inputs, horizon=horizon)


def features_at(
    spec: FeatureSpec, history: dict[str, FloatArray], targets: FloatArray
) -> FloatArray:
    """The (un-normalised) input vector for one packet.

    ``history[name]`` holds the last ``spec.history`` samples of each input series, oldest first;
    ``targets`` the target positions at T_net spacing from ``target_from`` to ``target_to``.
    """
    ref = float(history[spec.own][-1])
    parts = []
    for name in spec.inputs:
        h = np.asarray(history[name], dtype=float)
        parts.append(h - ref if name in POSITIONS else h)
    parts.append(np.asarray(targets, dtype=float) - ref)
    return np.concatenate(parts)


def trial_samples(
    spec: FeatureSpec, series: dict[str, FloatArray], target_x: FloatArray
) -> tuple[FloatArray, FloatArray]:
    """All (input, output) pairs of one user's recording on the 100-Hz grid, vectorised.

    ``series[name]`` are one user's 100-Hz series (same length N); ``target_x`` the target on the
    same grid, which may run longer than N (the future target is known). Rows are the packets k
    with a full history, a full target window and ``horizon`` future samples.
    """
    n = len(series[spec.own])
    h, m = spec.history, spec.horizon
    first = max(h - 1, -spec.target_from)
    last = min(n - 1 - m, len(target_x) - 1 - spec.target_to)
    if last < first:
        return np.zeros((0, spec.n_inputs)), np.zeros((0, m))
    ks = np.arange(first, last + 1)
    own = np.asarray(series[spec.own], dtype=float)
    ref = own[ks][:, None]
    cols = []
    hist_idx = ks[:, None] + np.arange(-h + 1, 1)[None, :]
    for name in spec.inputs:
        s = np.asarray(series[name], dtype=float)[hist_idx]
        cols.append(s - ref if name in POSITIONS else s)
    t_idx = ks[:, None] + np.arange(spec.target_from, spec.target_to + 1)[None, :]
    cols.append(np.asarray(target_x, dtype=float)[t_idx] - ref)
    x = np.concatenate(cols, axis=1)
    fut = own[ks[:, None] + np.arange(0, m + 1)[None, :]]
    y = np.diff(fut, axis=1) / spec.t_net_s
    if spec.residual:
        y = y - np.asarray(series[spec.own_velocity], dtype=float)[ks][:, None]
    return x, y
