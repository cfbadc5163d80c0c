"""The metrics of one trial from its sampled series: one definition for headless and networked.

The headless runner passes its 1 kHz log, the server's referee its 100 Hz frames; both get the
same :class:`TrialMetrics` (definitions in :mod:`game.metrics`).

Rules, the same for both:

* samples before :data:`WARMUP_S` are not analysed: people start from rest and the remote terms
  ramp in;
* a metric that cannot be computed (no steady samples, no resistance to compare with) is None,
  never NaN, so it reads as ``null`` in JSON.

One difference is kept on purpose, as each was recorded: the steady-sliding test smooths the box
acceleration over 50 ms, and the headless runner lets that window see the warm-up samples
(``steady_sees_warmup=True``) while the referee judges its analysed frames alone.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Final

import numpy as np
from numpy.typing import NDArray

from game import metrics
from game.metrics import FloatArray

#: Samples before this game time (s) are not analysed.
WARMUP_S: Final = 1.0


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
) -> TrialMetrics | None:
    """Metrics of the samples at ``t_s`` (``handle_force``: samples × users); None when no
    sample lies after the warm-up."""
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
    )
