"""Seeded populations of simulated people: a person, a group (triad), a cohort (docs/design.md §4).

Every parameter in the population tables of :mod:`devices.people.params` is drawn from a triangular
distribution (low, nominal = mode, high), so draws stay inside the literature's ranges and peak at
the nominal value. "A cohort of 10 triads is one seed": ``sample_cohort(seed)`` is deterministic,
and its first group equals ``sample_group(seed)``.
"""

from __future__ import annotations

from dataclasses import replace
from typing import Any

import numpy as np

from devices.people.params import (
    GROUP_OPPOSE_PROBABILITY,
    HEALTHY_GROUP_FOLLOW_PROBABILITY,
    HEALTHY_NOMINAL,
    HEALTHY_RANGES,
    HEALTHY_STIFFNESS_MAX_N_PER_M,
    KINDS,
    PATIENT_GROUP_WEAKEST_FOLLOWS_PROBABILITY,
    PATIENT_NOMINAL,
    PATIENT_RANGES,
    PATIENT_STIFFNESS_MAX_FACTOR,
    STRATEGIES,
    TREMOR_AMPLITUDE_RANGE_M,
    TREMOR_HZ_RANGE,
    TREMOR_PROBABILITY,
    ParamRange,
    PersonParams,
)


def _draw(rng: np.random.Generator, r: ParamRange) -> float:
    if r.high == r.low:
        return r.low
    return float(rng.triangular(r.low, r.nominal, r.high))


def _check_kind(kind: str) -> None:
    if kind not in KINDS:
        raise ValueError(f"kind must be one of {KINDS}, got {kind!r}")


def sample_person(kind: str, rng: np.random.Generator, strategy: str | None = None) -> PersonParams:
    """One person of ``kind`` drawn from ``rng``; strategy ``assist`` unless given."""
    _check_kind(kind)
    if strategy is None:
        strategy = "assist"
    if strategy not in STRATEGIES:
        raise ValueError(f"strategy must be one of {STRATEGIES}, got {strategy!r}")
    ranges = HEALTHY_RANGES if kind == "healthy" else PATIENT_RANGES
    values: dict[str, Any] = {name: _draw(rng, r) for name, r in ranges.items()}
    if kind == "healthy":
        values["arm_stiffness_max_n_per_m"] = max(
            HEALTHY_STIFFNESS_MAX_N_PER_M, values["arm_stiffness_n_per_m"]
        )
        return replace(HEALTHY_NOMINAL, strategy=strategy, **values)
    # A patient's strength is a ratio of a healthy adult's (docs/design.md §4: 0.5×, 0.1–0.75).
    values["max_force_n"] = values["max_force_n"] * _draw(rng, HEALTHY_RANGES["max_force_n"])
    values["arm_stiffness_max_n_per_m"] = (
        PATIENT_STIFFNESS_MAX_FACTOR * values["arm_stiffness_n_per_m"]
    )
    # Always draw the tremor numbers, so whether a patient has tremor does not shift later draws.
    has_tremor = float(rng.random()) < TREMOR_PROBABILITY
    tremor_hz = _draw(rng, TREMOR_HZ_RANGE)
    tremor_m = _draw(rng, TREMOR_AMPLITUDE_RANGE_M)
    values["tremor_hz"] = tremor_hz if has_tremor else 0.0
    values["tremor_amplitude_m"] = tremor_m if has_tremor else 0.0
    return replace(PATIENT_NOMINAL, strategy=strategy, **values)


def _group(rng: np.random.Generator, size: int, kind: str) -> list[PersonParams]:
    people = [sample_person(kind, rng) for _ in range(size)]
    if size < 2:
        return people
    strategies = ["assist"] * size
    # Weaker partner tends to follow (docs/design.md §4; Reed & Peshkin 2008); healthy: sometimes
    # anyone.
    u_follow = float(rng.random())
    pick_follow = int(rng.integers(size))
    pick_oppose = int(rng.integers(size - 1))
    u_oppose = float(rng.random())
    follower: int | None = None
    if kind == "patient":
        if u_follow < PATIENT_GROUP_WEAKEST_FOLLOWS_PROBABILITY:
            follower = min(range(size), key=lambda i: people[i].max_force_n)
    elif u_follow < HEALTHY_GROUP_FOLLOW_PROBABILITY:
        follower = pick_follow
    if follower is not None:
        strategies[follower] = "follow"
    # Sometimes one member intermittently opposes (paper Fig. S5; Melendez-Calderon 2015).
    if u_oppose < GROUP_OPPOSE_PROBABILITY:
        others = [i for i in range(size) if i != follower]
        strategies[others[pick_oppose % len(others)]] = "oppose"
    return [replace(p, strategy=s) for p, s in zip(people, strategies, strict=True)]


def sample_group(seed: int, size: int = 3, kind: str = "healthy") -> list[PersonParams]:
    """A group (a triad by default) of one seed, with strategies assigned by seeded draw."""
    _check_kind(kind)
    if size < 1:
        raise ValueError(f"size must be ≥ 1, got {size}")
    return _group(np.random.default_rng(seed), size, kind)


def sample_cohort(
    seed: int, n_groups: int = 10, size: int = 3, kind: str = "healthy"
) -> list[list[PersonParams]]:
    """``n_groups`` groups from one seed ("a cohort of 10 triads is one seed")."""
    _check_kind(kind)
    if size < 1 or n_groups < 0:
        raise ValueError("need size ≥ 1 and n_groups ≥ 0")
    rng = np.random.default_rng(seed)
    return [_group(rng, size, kind) for _ in range(n_groups)]
