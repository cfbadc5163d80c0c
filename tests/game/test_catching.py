"""The catching game: a perfect tracker catches all, a parked box none; spawns aim at landing."""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
import pytest

from game.catching import CatchField, CatchSpec
from game.params import WorldParams
from game.trajectory import Trajectory, make_trajectory

DT = 0.001


def _run(field: CatchField, box_x: Callable[[float], float] | float, duration_s: float) -> None:
    """Step at 1 ms for ``duration_s`` with the box at ``box_x(t)`` (or parked at ``box_x``)."""
    for k in range(round(duration_s / DT)):
        t = k * DT
        field.step(t, DT, box_x(t) if callable(box_x) else box_x)


class _Constant:
    """A target parked at one place (outside the rail, to test clipping)."""

    def __init__(self, x: float) -> None:
        self.x = x

    def position(self, t_s: float) -> float:
        return self.x

    def velocity(self, t_s: float) -> float:
        return 0.0

    def sequence(self, t0_s: float, dt_s: float, n: int) -> np.ndarray:
        return np.full(n, self.x)

    def reversals(self, t0_s: float, t1_s: float) -> list[float]:
        return []


@pytest.mark.parametrize("kind", ["multisine", "strokes"])
@pytest.mark.parametrize("seed", [0, 1, 2])
def test_box_on_the_target_catches_everything(kind: str, seed: int) -> None:
    target = make_trajectory(kind, seed=seed, duration_s=30.0)
    field = CatchField(CatchSpec(), target, seed=seed)
    _run(field, target.position, 30.0)
    assert field.dropped >= 18  # spawns at 1.0, 2.5, … 28.0 land before 30 s
    assert field.caught == field.dropped
    assert field.score == 100.0


def test_box_parked_at_the_rail_end_catches_nothing() -> None:
    target = make_trajectory("multisine", seed=0, duration_s=30.0)
    field = CatchField(CatchSpec(), target, seed=0)
    _run(field, 0.27, 30.0)
    assert field.dropped >= 18
    assert field.caught == 0
    assert field.missed == field.dropped
    assert field.score == 0.0
    assert [e for e in field.events if e[1] == "caught"] == []


def test_spawn_x_is_the_target_at_landing_time() -> None:
    spec = CatchSpec()
    target = make_trajectory("multisine", seed=4, duration_s=20.0)
    field = CatchField(spec, target, seed=0)
    _run(field, target.position, 20.0)
    spawned = [(t, x) for t, kind, x in field.events if kind == "spawned"]
    caught = [t for t, kind, _ in field.events if kind == "caught"]
    assert len(spawned) >= 12
    assert field.fall_s == pytest.approx(np.sqrt(2 * spec.drop_height_m / spec.gravity_m_s2))
    for (t_spawn, x), t_caught in zip(spawned, caught, strict=False):
        assert x == target.position(t_spawn + field.fall_s)
        # pymunk's fall takes the time the spawn was aimed at (within two ticks).
        assert t_caught - t_spawn == pytest.approx(field.fall_s, abs=2 * DT)
    # The first spawn is at first_drop_s, then every interval_s.
    np.testing.assert_allclose(np.diff([t for t, _ in spawned]), spec.interval_s, atol=DT)
    assert spawned[0][0] == pytest.approx(spec.first_drop_s, abs=DT / 2)


def test_spawn_is_clipped_inside_the_rail() -> None:
    target: Trajectory = _Constant(0.5)
    spec = CatchSpec()
    field = CatchField(spec, target, seed=0)
    limit = 0.30 - WorldParams.box_half_width_m
    _run(field, limit, 5.0)  # a box at the rail limit can still catch it
    xs = [x for _, kind, x in field.events if kind == "spawned"]
    assert xs and all(x == pytest.approx(limit) for x in xs)
    assert field.caught == field.dropped > 0


def test_a_box_that_moves_away_misses() -> None:
    target = make_trajectory("multisine", seed=1, duration_s=10.0)
    field = CatchField(CatchSpec(), target, seed=0)
    # Half a box width plus the item radius off the target: just out of reach.
    off = CatchSpec().box_half_width_m + CatchSpec().item_radius_m + 0.005
    _run(field, lambda t: target.position(t) + off, 10.0)
    assert field.dropped > 0 and field.caught == 0


def test_items_and_score_while_falling() -> None:
    target = make_trajectory("multisine", seed=2, duration_s=10.0)
    spec = CatchSpec()
    field = CatchField(spec, target, seed=0)
    assert field.score == 0.0 and field.items == []
    _run(field, target.position, spec.first_drop_s + 0.2)
    (x, y), *_ = field.items
    assert field.dropped == 0 and field.score == 0.0
    assert x == target.position(spec.first_drop_s + field.fall_s)
    assert spec.box_half_height_m < y < spec.box_half_height_m + spec.drop_height_m + 0.02


def test_deterministic_and_seed_moves_jittered_spawns() -> None:
    target = make_trajectory("strokes", seed=3, duration_s=20.0)
    spec = CatchSpec(interval_jitter_s=0.4)

    def events(seed: int) -> list[tuple[float, str, float]]:
        field = CatchField(spec, target, seed=seed)
        _run(field, lambda t: 0.6 * target.position(t), 20.0)
        return field.events

    assert events(1) == events(1)
    assert events(1) != events(2)
    gaps = np.diff([t for t, kind, _ in events(1) if kind == "spawned"])
    assert np.all(gaps >= spec.interval_s - spec.interval_jitter_s - DT)
    assert np.all(gaps <= spec.interval_s + spec.interval_jitter_s + DT)


def test_bad_spec_is_rejected() -> None:
    with pytest.raises(ValueError):
        CatchSpec(gravity_m_s2=0.0)
    with pytest.raises(ValueError):
        CatchSpec(interval_jitter_s=2.0)
