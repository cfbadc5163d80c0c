"""The catching half of the tracking-and-catching game, on pymunk (docs/design.md §6).

Items drop from above the box so that each lands where the target will be when it lands; the box
catches an item when pymunk reports it touching the box from above (the item's centre above the box
top when the contact begins: a box that sweeps sideways into an item that has already fallen past
its top has not caught it); an item that reaches the floor is missed.
Score = 100 × caught / dropped. Pure: time is an argument of :meth:`CatchField.step`.

Coordinates: x along the rail (m), y up (m); the box centre sits at y = 0, the floor is level with
the box's bottom.

>>> from game.trajectory import make_trajectory
>>> target = make_trajectory("multisine", seed=0, duration_s=10.0)
>>> field = CatchField(CatchSpec(), target, seed=0)
>>> for k in range(5000):
...     t = k * 0.001
...     field.step(t, 0.001, target.position(t + 0.001))
>>> field.dropped, field.score
(3, 100.0)
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np
import pymunk

from game.params import RAIL_HALF_LENGTH_M, WorldParams
from game.trajectory import Trajectory

_BOX, _ITEM, _FLOOR = 1, 2, 3
#: Items share a group so they pass through each other: two items never interfere with scoring.
_ITEM_FILTER = pymunk.ShapeFilter(group=1)
_ITEM_MASS_KG = 0.01


@dataclass(frozen=True)
class CatchSpec:
    """Timing and geometry of the falling items."""

    #: Fall distance: from the item's bottom at spawn to the box top.
    drop_height_m: float = 0.40
    #: Game gravity, slow so a fall is readable: fall time = sqrt(2h/g) ≈ 0.63 s by default.
    gravity_m_s2: float = 2.0
    interval_s: float = 1.5
    #: Seeded spread of the spawn interval, uniform in ±interval_jitter_s (0: a fixed rhythm).
    interval_jitter_s: float = 0.0
    item_radius_m: float = 0.012
    #: Must match WorldParams.box_half_width_m, so it defaults to it.
    box_half_width_m: float = WorldParams.box_half_width_m
    box_half_height_m: float = 0.02
    first_drop_s: float = 1.0

    def __post_init__(self) -> None:
        for name in (
            "drop_height_m",
            "gravity_m_s2",
            "interval_s",
            "item_radius_m",
            "box_half_width_m",
            "box_half_height_m",
        ):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0.0):
                raise ValueError(f"{name} must be finite and > 0, got {value!r}")
        if not (math.isfinite(self.first_drop_s) and self.first_drop_s >= 0.0):
            raise ValueError(f"first_drop_s must be finite and ≥ 0, got {self.first_drop_s!r}")
        if not 0.0 <= self.interval_jitter_s < self.interval_s:
            raise ValueError("interval_jitter_s must be in [0, interval_s)")

    @property
    def fall_s(self) -> float:
        """Time from spawn (at rest) to touching the box top."""
        return math.sqrt(2.0 * self.drop_height_m / self.gravity_m_s2)

    @property
    def x_limit_m(self) -> float:
        """Largest |x| of a landing point: where the box centre can still get to."""
        return RAIL_HALF_LENGTH_M - self.box_half_width_m


class CatchField:
    """The falling items and the box that catches them, stepped at a fixed 1 ms.

    ``step(t, dt, box_x)`` advances from t to t + dt while the kinematic box moves to ``box_x`` (its
    velocity is set from the displacement, so pymunk sees a moving box, not a teleport; the first
    call places it). Spawning happens at the start of the step nearest the scheduled spawn time;
    ``caught``/``missed`` events carry the step's end time t + dt.
    """

    def __init__(self, spec: CatchSpec, target: Trajectory, seed: int) -> None:
        self.spec = spec
        self.target = target
        self.seed = seed
        self.events: list[tuple[float, str, float]] = []
        self._rng = np.random.default_rng(seed)
        self._fall_s = spec.fall_s
        self._x_limit = spec.x_limit_m
        self._box_top_y = spec.box_half_height_m
        self._spawn_y = spec.box_half_height_m + spec.drop_height_m + spec.item_radius_m
        self._next_spawn_s = spec.first_drop_s
        self._caught = 0
        self._missed = 0
        self._t_end_s = 0.0
        self._box_x = 0.0
        self._placed = False
        self._live: dict[pymunk.Shape, pymunk.Body] = {}

        space = pymunk.Space()
        space.gravity = (0.0, -spec.gravity_m_s2)
        box = pymunk.Body(body_type=pymunk.Body.KINEMATIC)
        box_shape = pymunk.Poly.create_box(
            box, (2.0 * spec.box_half_width_m, 2.0 * spec.box_half_height_m)
        )
        box_shape.collision_type = _BOX
        floor = pymunk.Segment(
            space.static_body,
            (-2.0 * RAIL_HALF_LENGTH_M, -spec.box_half_height_m),
            (2.0 * RAIL_HALF_LENGTH_M, -spec.box_half_height_m),
            0.0,
        )
        floor.collision_type = _FLOOR
        space.add(box, box_shape, floor)
        space.on_collision(_ITEM, _BOX, begin=self._on_box)
        space.on_collision(_ITEM, _FLOOR, begin=self._on_floor)
        self._space = space
        self._box = box

    # -- properties -------------------------------------------------------------------------------

    @property
    def dropped(self) -> int:
        """Items that have finished (caught + missed); items still falling do not count."""
        return self._caught + self._missed

    @property
    def caught(self) -> int:
        return self._caught

    @property
    def missed(self) -> int:
        return self._missed

    @property
    def score(self) -> float:
        """100 · caught / dropped; 0.0 before the first item finishes."""
        n = self._caught + self._missed
        return 100.0 * self._caught / n if n else 0.0

    @property
    def items(self) -> list[tuple[float, float]]:
        """Live item positions (x, y) in m, for drawing."""
        return [(b.position.x, b.position.y) for b in self._live.values()]

    @property
    def fall_s(self) -> float:
        return self._fall_s

    @property
    def next_spawn_s(self) -> float:
        return self._next_spawn_s

    # -- stepping ---------------------------------------------------------------------------------

    def step(self, t_s: float, dt_s: float, box_x_m: float) -> None:
        """Advance from ``t_s`` to ``t_s + dt_s`` with the box moving to ``box_x_m``."""
        box = self._box
        if self._placed:
            box.velocity = ((box_x_m - self._box_x) / dt_s, 0.0)
        else:
            box.position = (box_x_m, 0.0)
            self._space.reindex_shapes_for_body(box)
            self._placed = True
        self._box_x = box_x_m
        # Half a step of tolerance: tick times k·dt are not exact in binary, and the spawn should
        # land on the tick nearest its schedule, not one late.
        if t_s >= self._next_spawn_s - 0.5 * dt_s:
            self._spawn(t_s)
        self._t_end_s = t_s + dt_s
        self._space.step(dt_s)

    def _spawn(self, t_s: float) -> None:
        spec = self.spec
        lim = self._x_limit
        x = min(max(self.target.position(t_s + self._fall_s), -lim), lim)
        body = pymunk.Body(
            _ITEM_MASS_KG, pymunk.moment_for_circle(_ITEM_MASS_KG, 0.0, spec.item_radius_m)
        )
        body.position = (x, self._spawn_y)
        shape = pymunk.Circle(body, spec.item_radius_m)
        shape.collision_type = _ITEM
        shape.filter = _ITEM_FILTER
        self._space.add(body, shape)
        self._live[shape] = body
        self.events.append((t_s, "spawned", x))
        jitter = spec.interval_jitter_s
        gap = spec.interval_s + (float(self._rng.uniform(-jitter, jitter)) if jitter else 0.0)
        # Schedule from the plan, not from t_s, so the rhythm does not drift by tick rounding.
        self._next_spawn_s += gap

    def _finish(self, arbiter: pymunk.Arbiter, outcome: str) -> bool:
        """Retire the item of this contact; False if it does not count (see the module doc)."""
        arbiter.process_collision = False  # a caught item is taken, not bounced
        a, b = arbiter.shapes
        shape = a if a.collision_type == _ITEM else b
        body = self._live.get(shape)
        if body is None:  # already finished earlier in this step
            return False
        if outcome == "caught" and body.position.y < self._box_top_y:
            return False  # a side touch: it falls on through the box to the floor
        del self._live[shape]
        self.events.append((self._t_end_s, outcome, body.position.x))
        # Allowed inside a callback: pymunk defers the removal to the end of the step.
        self._space.remove(body, shape)
        return True

    def _on_box(self, arbiter: pymunk.Arbiter, space: pymunk.Space, data: Any) -> None:
        if self._finish(arbiter, "caught"):
            self._caught += 1

    def _on_floor(self, arbiter: pymunk.Arbiter, space: pymunk.Space, data: Any) -> None:
        if self._finish(arbiter, "missed"):
            self._missed += 1
