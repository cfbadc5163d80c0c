"""The metrics of one trial from its sampled series: one definition for headless and networked.

The headless runner passes its 1 kHz log, the server's referee its 100 Hz frames; both get the
same :class:`TrialMetrics` (definitions in :mod:`game.metrics`).

Rules, the same for both:

* samples before :data:`WARMUP_S` are not analysed: people start from rest and the remote terms
  ramp in;
* a metric that cannot be computed (no steady samples, no resistance to compare with) is None,
  never NaN, so it reads as ``null`` in JSON.

Movement quality (:mod:`game.movement`: SPARC, LDLJ, movement time, speed peaks per second,
path-length ratio) is per user, from that user's hand position at 100 Hz and the target at the same
instants (a :class:`HandTrack`), after the same warm-up. The headless runner logs at 1 kHz and
passes every 10th sample; the server has each terminal's 100 Hz state packets, stamped with their
send times, which jitter and may be lost, so it resamples them onto the 100 Hz grid first
(:func:`resampled_track`). Without hand tracks, :attr:`TrialMetrics.movement` is None.

One difference is kept on purpose, as each was recorded: the steady-sliding test smooths the box
acceleration over 50 ms, and the headless runner lets that window see the warm-up samples
(``steady_sees_warmup=True``) while the referee judges its analysed frames alone.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Final

import numpy as np
from numpy.typing import NDArray

from game import metrics
from game.metrics import FloatArray
from game.movement import MovementMetrics, movement_metrics

#: Samples before this game time (s) are not analysed.
WARMUP_S: Final = 1.0
#: The per-user movement metrics a trial reports, headless and networked alike
#: (:class:`game.movement.MovementMetrics`'s fields but its ``duration_s``, which the trial's
#: ``analysed_s`` already says).
MOVEMENT_KEYS: tuple[str, ...] = (
    "sparc",
    "ldlj",
    "movement_time_s",
    "peaks_per_s",
    "path_length_ratio",
    "peak_speed_m_s",
    "n_movements",
)

#: The rate movement metrics are computed at (Hz): the networked trials' packet rate.
MOVEMENT_FS_HZ: Final = 100.0


@dataclass(frozen=True)
class HandTrack:
    """One user's hand in one trial, sampled uniformly at :data:`MOVEMENT_FS_HZ`.

    ``t_s``: game time (s), stepping by 1/fs; ``x_m``: the hand (handle) position (m);
    ``target_m``: the target's position at the same instants (m). All 1-D, one length.
    """

    t_s: FloatArray
    x_m: FloatArray
    target_m: FloatArray


def resampled_track(
    t_s: FloatArray,
    x_m: FloatArray,
    target_at: Callable[[float, float, int], FloatArray],
    *,
    end_s: float,
    fs: float = MOVEMENT_FS_HZ,
) -> HandTrack:
    """A :class:`HandTrack` from hand samples at irregular game times ``t_s`` (any order).

    The grid is k/fs for the k with k/fs in [max(first sample, 0), min(last sample, end_s)];
    the hand is linearly interpolated onto it (a lost packet bridged, as
    :func:`game.movement.movement_metrics` bridges a dropped frame), never extrapolated. Of
    samples with one time stamp the last given is kept. ``target_at(t0, dt, n)`` gives the target
    at t0 + k·dt, k < n (:meth:`game.trajectory.Trajectory.sequence`).
    """
    t = np.asarray(t_s, dtype=np.float64)
    x = np.asarray(x_m, dtype=np.float64)
    if t.shape != x.shape or t.ndim != 1:
        raise ValueError("t_s and x_m must be 1-D and of one length")
    empty = np.zeros(0, dtype=np.float64)
    if t.size == 0:
        return HandTrack(empty, empty, empty)
    # Stable sort, then keep the last of each run of equal times.
    order = np.argsort(t, kind="stable")
    t, x = t[order], x[order]
    last = np.concatenate((t[1:] != t[:-1], [True]))
    t, x = t[last], x[last]
    k0 = max(0, math.ceil(t[0] * fs - 1e-9))
    k1 = math.floor(min(t[-1], end_s) * fs + 1e-9)
    if k1 < k0:
        return HandTrack(empty, empty, empty)
    grid = np.arange(k0, k1 + 1, dtype=np.float64) / fs
    target = np.asarray(target_at(k0 / fs, 1.0 / fs, k1 - k0 + 1), dtype=np.float64)
    return HandTrack(grid, np.interp(grid, t, x), target)


def movement_report(m: MovementMetrics) -> dict[str, float | int | None]:
    """The :data:`MOVEMENT_KEYS` of ``m``, as a trial reports them per user."""
    j = m.to_json()
    return {k: j[k] for k in MOVEMENT_KEYS}


def user_movement(
    track: HandTrack, warmup_s: float = WARMUP_S, fs: float = MOVEMENT_FS_HZ
) -> MovementMetrics:
    """Movement metrics of one user's track, from the samples at or after the warm-up."""
    a = analysed(np.asarray(track.t_s, dtype=np.float64), warmup_s)
    return movement_metrics(track.t_s[a], track.x_m[a], track.target_m[a], fs)


@dataclass(frozen=True)
class TrialMetrics:
    #: How much game time was analysed (s).
    analysed_s: float
    tracking_mae_cm: float
    #: Per user, in slot order.
    applied_force_n: list[float]
    resultant_force_n: float
    steady_resultant_force_n: float | None
    steady_fraction: float
    force_error_vs_target_pct: float | None
    #: Per user; None when the task has no resistance to share.
    normalised_effort: list[float] | None
    #: Per user (in the order of the ``hands`` given); None when no hand tracks were given.
    movement: list[MovementMetrics] | None = None


def analysed(t_s: FloatArray, warmup_s: float = WARMUP_S) -> NDArray[np.bool_]:
    """The samples a trial's metrics look at: those at or after the warm-up."""
    return t_s >= warmup_s


def trial_metrics(
    t_s: FloatArray,
    box_x: FloatArray,
    box_v: FloatArray,
    target_x: FloatArray,
    handle_force: FloatArray,
    dt_s: float,
    resistance_n: float,
    *,
    warmup_s: float = WARMUP_S,
    steady_sees_warmup: bool = True,
    hands: Sequence[HandTrack] | None = None,
) -> TrialMetrics | None:
    """Metrics of the samples at ``t_s`` (``handle_force``: samples × users); None when no
    sample lies after the warm-up.

    ``hands``: one :class:`HandTrack` per user (100 Hz, whatever rate ``t_s`` has); with them,
    :attr:`TrialMetrics.movement` holds each user's :func:`user_movement` (same ``warmup_s``).
    """
    a = analysed(t_s, warmup_s)
    if not a.any():
        return None
    forces = handle_force[a]
    applied = metrics.applied_force_n(forces)
    steady = (
        metrics.steady_mask(box_v, dt_s)[a]
        if steady_sees_warmup
        else metrics.steady_mask(box_v[a], dt_s)
    )
    R = resistance_n
    any_steady = bool(steady.any())
    steady_force = metrics.resultant_force_n(forces[steady]) if any_steady else None
    return TrialMetrics(
        analysed_s=int(np.count_nonzero(a)) * dt_s,
        tracking_mae_cm=metrics.tracking_mae_cm(box_x[a], target_x[a]),
        applied_force_n=applied,
        resultant_force_n=metrics.resultant_force_n(forces),
        steady_resultant_force_n=steady_force,
        steady_fraction=float(np.mean(steady)),
        force_error_vs_target_pct=(
            metrics.force_error_pct(steady_force, R) if R > 0 and steady_force is not None else None
        ),
        normalised_effort=metrics.normalised_effort(applied, R) if R > 0 else None,
        movement=None if hands is None else [user_movement(h, warmup_s) for h in hands],
    )
