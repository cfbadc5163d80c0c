"""The referee of one trial: target, falling items, catches, score, metrics (docs/design.md §6).

Sans-IO: terminals' states come in through :meth:`Referee.observe` with the game time they were
received at, and :meth:`Referee.advance` steps the pymunk catch field at a fixed 10 ms up to a
game time. The referee's box is the mean of the latest replica from each terminal — what the
shared score is defined on — and its metrics are the headless runner's
(:func:`game.trial_metrics.trial_metrics`), sampled at the referee's 100 Hz instead of 1 kHz.
Each user's movement quality (SPARC, LDLJ, ...: :mod:`game.movement`) comes from the hand
positions of that terminal's state packets (:meth:`Referee.observe_hand`), put on the 100 Hz grid
of game time by :func:`game.trial_metrics.resampled_track`.

The 100 Hz frames are kept in columns of machine numbers (``array``), not one object per tick: a
30-s trial of a hundred rooms would otherwise hold a million tuples that the cyclic garbage
collector walks at every collection of the server process (design §6.7) and ~300 bytes a tick
of memory; a column costs 8 bytes a value and is invisible to the collector.
"""

from __future__ import annotations

from array import array
from typing import Any, NamedTuple

import numpy as np

from game.catching import CatchField, CatchSpec
from game.params import T_NET_S, WorldParams
from game.trajectory import Trajectory
from game.trial_metrics import HandTrack, movement_report, resampled_track, trial_metrics


class RefereeEvent(NamedTuple):
    kind: str  # "catch" | "miss"
    game_t_s: float
    score: float
    caught: int
    dropped: int


class Frame(NamedTuple):
    """One referee tick as it is handed to the records (:meth:`Referee.take_frames`)."""

    game_t_s: float
    target_x_m: float
    box_x_m: float
    box_v_m_s: float
    caught: int
    dropped: int


class Referee:
    def __init__(
        self,
        users: int,
        target: Trajectory,
        seconds: float,
        resistance_n: float,
        seed: int,
        world: WorldParams | None = None,
        tick_s: float = T_NET_S,
    ) -> None:
        self.users = users
        self.target = target
        self.seconds = seconds
        self.resistance_n = resistance_n
        self.tick_s = tick_s
        w = world or WorldParams()
        self.field = CatchField(CatchSpec(box_half_width_m=w.box_half_width_m), target, seed)
        x0 = target.position(0.0)
        self._replica = [x0] * users
        self._replica_v = [0.0] * users
        self._force = [0.0] * users
        self._seen = [False] * users
        #: Per slot: the game times and hand positions of its state packets, as received.
        self._hand_t: list[list[float]] = [[] for _ in range(users)]
        self._hand_x: list[list[float]] = [[] for _ in range(users)]
        self._t = 0.0  # game time the field has been stepped to
        # The frames, one column each (see the module's docstring); forces are users per tick.
        self._f_t = array("d")
        self._f_target = array("d")
        self._f_box_x = array("d")
        self._f_box_v = array("d")
        self._f_caught = array("q")
        self._f_dropped = array("q")
        self._f_forces = array("d")
        self._unsaved = 0

    @property
    def game_t_s(self) -> float:
        return self._t

    @property
    def done(self) -> bool:
        return self._t >= self.seconds - 1e-9

    @property
    def replicas(self) -> list[float]:
        """Each terminal's latest box replica O_i (m)."""
        return list(self._replica)

    def observe(self, slot: int, box_x_m: float, box_v_m_s: float, force_n: float) -> None:
        self._replica[slot] = box_x_m
        self._replica_v[slot] = box_v_m_s
        self._force[slot] = force_n
        self._seen[slot] = True

    def observe_hand(self, slot: int, game_t_s: float, x_m: float) -> None:
        """A terminal's hand (proxy) position ``x_m`` at game time ``game_t_s`` (its packet's
        send time), kept for the movement metrics."""
        self._hand_t[slot].append(game_t_s)
        self._hand_x[slot].append(x_m)

    def hand_tracks(self) -> list[HandTrack]:
        """Each slot's hand on the 100 Hz grid of game time, within the trial."""
        return [
            resampled_track(
                np.asarray(self._hand_t[i]),
                np.asarray(self._hand_x[i]),
                self.target.sequence,
                end_s=self.seconds,
            )
            for i in range(self.users)
        ]

    def box(self) -> tuple[float, float]:
        """Mean of the terminals' latest replicas (the shared box the score is defined on)."""
        idx = [i for i in range(self.users) if self._seen[i]] or list(range(self.users))
        n = len(idx)
        return (
            sum(self._replica[i] for i in idx) / n,
            sum(self._replica_v[i] for i in idx) / n,
        )

    def advance(self, game_t_s: float) -> list[RefereeEvent]:
        """Step the field in fixed ticks up to ``game_t_s`` (never past the trial's end)."""
        events: list[RefereeEvent] = []
        end = min(game_t_s, self.seconds)
        f = self.field
        while self._t + self.tick_s <= end + 1e-9:
            caught, dropped = f.caught, f.dropped
            box_x, box_v = self.box()
            f.step(self._t, self.tick_s, box_x)
            self._t += self.tick_s
            if f.caught > caught:
                events.append(RefereeEvent("catch", self._t, f.score, f.caught, f.dropped))
            elif f.missed > dropped - caught:
                events.append(RefereeEvent("miss", self._t, f.score, f.caught, f.dropped))
            self._f_t.append(self._t)
            self._f_target.append(self.target.position(self._t))
            self._f_box_x.append(box_x)
            self._f_box_v.append(box_v)
            self._f_caught.append(f.caught)
            self._f_dropped.append(f.dropped)
            self._f_forces.extend(self._force)
        return events

    @property
    def frame_count(self) -> int:
        return len(self._f_t)

    def take_frames(self) -> list[Frame]:
        """Frames not yet handed out (the server writes them to the records about once a second)."""
        i, n = self._unsaved, len(self._f_t)
        self._unsaved = n
        return [
            Frame(*row)
            for row in zip(
                self._f_t[i:n],
                self._f_target[i:n],
                self._f_box_x[i:n],
                self._f_box_v[i:n],
                self._f_caught[i:n],
                self._f_dropped[i:n],
                strict=True,
            )
        ]

    def metrics(self) -> tuple[dict[str, Any], list[dict[str, Any]]]:
        """Room metrics and per-user metrics, as the headless runner defines them."""
        f = self.field
        room: dict[str, Any] = {
            "score": f.score,
            "caught": f.caught,
            "dropped": f.dropped,
            "analysed_s": 0.0,
        }
        users: list[dict[str, Any]] = [{} for _ in range(self.users)]
        n = len(self._f_t)
        m = (
            trial_metrics(
                np.array(self._f_t, dtype=float),
                np.array(self._f_box_x, dtype=float),
                np.array(self._f_box_v, dtype=float),
                np.array(self._f_target, dtype=float),
                np.array(self._f_forces, dtype=float).reshape(n, self.users),
                self.tick_s,
                self.resistance_n,
                steady_sees_warmup=False,
                hands=self.hand_tracks(),
            )
            if n
            else None
        )
        if m is None:
            return room, users
        room.update(
            analysed_s=m.analysed_s,
            tracking_mae_cm=m.tracking_mae_cm,
            resultant_force_n=m.resultant_force_n,
            steady_resultant_force_n=m.steady_resultant_force_n,
            steady_fraction=m.steady_fraction,
            force_error_vs_target_pct=m.force_error_vs_target_pct,
        )
        effort = m.normalised_effort
        movement = m.movement or []
        for i in range(self.users):
            users[i] = {
                "applied_force_n": m.applied_force_n[i],
                "normalised_effort": effort[i] if effort is not None else None,
            }
            if i < len(movement):
                users[i].update(movement_report(movement[i]))
        return room, users
