"""The force laws of the shared virtual environment (paper: Methods, eq. 1–4).

Plain functions of floats, so each line can be checked against the paper by a test and the
1 kHz loop pays only for arithmetic.
"""

from __future__ import annotations

import math
from collections.abc import Sequence


def virtual_coupling_force(
    k_n_per_m: float, b_n_s_per_m: float, x_p: float, v_p: float, x_o: float, v_o: float
) -> float:
    """Eq. 1: force of proxy P_ji on the box replica O_i (spring-damper)."""
    return k_n_per_m * (x_p - x_o) + b_n_s_per_m * (v_p - v_o)


def task_force(
    k_n_per_m: float,
    b_n_s_per_m: float,
    proxies: Sequence[tuple[float, float, float]],
    x_o: float,
    v_o: float,
) -> float:
    """Eq. 2: sum of the couplings of all proxies, each (x, v, weight).

    The weight is 1 for a live proxy; it fades to 0 when a remote proxy goes stale
    (docs/design.md §7), which turns its term off smoothly instead of with a step.
    """
    total = 0.0
    for x_p, v_p, w in proxies:
        total += w * (k_n_per_m * (x_p - x_o) + b_n_s_per_m * (v_p - v_o))
    return total


def sync_force(
    k_n_per_m: float,
    b_n_s_per_m: float,
    remote_boxes: Sequence[tuple[float, float, float]],
    x_o: float,
    v_o: float,
    n_users: int,
) -> float:
    """Eq. 3: mean synchronisation pull of the remote box replicas, each (x̂, v̂, weight)."""
    if n_users < 2:
        return 0.0
    total = 0.0
    for x_r, v_r, w in remote_boxes:
        total += w * (k_n_per_m * (x_r - x_o) + b_n_s_per_m * (v_r - v_o))
    return total / (n_users - 1)


def coulomb_friction(
    resistance_n: float, v_eps_m_s: float, v_free: float, mass_kg: float, dt_s: float
) -> float:
    """The task resistance −R·tanh(v/v_ε) of F_env, discretised so it cannot reverse the motion.

    ``v_free`` is the velocity the body would reach this step without friction. Near v = 0 the
    tanh law is a damper of slope R/v_ε (4000 N·s/m at 20 N): explicit at 1 ms that chatters, so
    the magnitude is capped at what brings the body exactly to rest within the step — the
    standard implicit treatment of dry friction. In steady sliding (|v| ≫ v_ε) it is exactly −R.
    """
    if v_free == 0.0:
        return 0.0
    magnitude = resistance_n * math.tanh(abs(v_free) / v_eps_m_s)
    stop = mass_kg * abs(v_free) / dt_s
    if magnitude > stop:
        magnitude = stop
    return -magnitude if v_free > 0.0 else magnitude


def end_stop_force(
    x: float, v: float, limit_m: float, k_n_per_m: float, b_n_s_per_m: float
) -> float:
    """Rail end stops: a stiff spring-damper wall beyond ±limit, one-sided (it only pushes back)."""
    if x > limit_m:
        f = -k_n_per_m * (x - limit_m) - b_n_s_per_m * v
        return f if f < 0.0 else 0.0
    if x < -limit_m:
        f = -k_n_per_m * (x + limit_m) - b_n_s_per_m * v
        return f if f > 0.0 else 0.0
    return 0.0
