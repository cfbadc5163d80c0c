"""The seed layout of a trial: which random stream takes which seed, in one place.

Every number a trial produces follows from these seeds, so the layouts are kept exactly as they
were first recorded (the golden ``haptinet sim --json`` outputs and every stored benchmark depend
on them). There are two, because a headless trial and a networked one are seeded by different
parties: one process owns a whole headless trial, while in a networked room the server owns the
target, the score and the links, and each terminal owns its own person and robot.

**Root layout** (:meth:`SeedLayout.root`: ``haptinet sim``, the benchmarks, the dataset). One root
seed S for n users. ``c[k]`` is the first 32-bit state word of child k of
``numpy.random.SeedSequence(S).spawn(4 + 4n)``:

* population ``c[0] mod 2³¹`` and trajectory ``c[1] mod 2³¹``, unless pinned by the caller;
* slot i: robot ``c[2 + 4i]``, human ``c[3 + 4i]``, link base ``c[4 + 4i]`` (``c[5 + 4i]`` spare);
* directed link i → j: ``c[4 + 4i] XOR (7919·j)``;
* the catch field (items, score): ``c[5]`` (slot 0's spare word); ``c[4n + 2]``, ``c[4n + 3]``
  are drawn and unused.

**Room layout** (:meth:`SeedLayout.room_trial`: the server's rooms; the agents' simulated people).
A room with seed S and link seed L:

* trial k (1-based): trajectory ``S + k − 1``; the catch field takes the trajectory seed;
* directed link i → j, for all the room's trials: ``1000·L + 10·i + j``;
* a simulated terminal with device seed D plays person m of ``sample_group(D, …)``: its robot
  ``SS(D, m)`` and, on trial k, its person's noise ``SS(D, m, k + 1)``, where ``SS(words…)`` is the
  first state word of ``SeedSequence`` of the words masked to 32 bits. The robot is the same
  hardware every trial; the person's noise differs from trial to trial.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Final, Literal

import numpy as np

#: Multiplier that spreads the root layout's link seeds of one sender over its receivers.
_LINK_STRIDE: Final = 7919


def _words_seed(*words: int) -> int:
    return int(np.random.SeedSequence([w & 0xFFFFFFFF for w in words]).generate_state(1)[0])


def room_trajectory_seed(room_seed: int, trial: int) -> int:
    """Trial ``trial`` (1-based) of a room: trials differ, and rooms are reproducible."""
    return room_seed + trial - 1


def room_catch_field_seed(trajectory_seed: int) -> int:
    """A room's catch field (items, score) on a trial: the trial's trajectory seed."""
    return trajectory_seed


def room_link_seed(link_seed: int, i: int, j: int) -> int:
    """The room's emulated link i → j (one per room, for all its trials)."""
    return link_seed * 1000 + i * 10 + j


def device_robot_seed(device_seed: int, member: int) -> int:
    """A simulated terminal's robot (friction-compensation error, sensor noise)."""
    return _words_seed(device_seed, member)


def device_human_seed(device_seed: int, member: int, trial: int) -> int:
    """A simulated terminal's person on trial ``trial`` (their motor noise)."""
    return _words_seed(device_seed, member, trial + 1)


@dataclass(frozen=True)
class SeedLayout:
    """The seeds of one trial's random streams. ``robot``/``human`` are empty, and ``population``
    is None, where the terminals seed their own people (the room layout)."""

    layout: Literal["root", "room"]
    trajectory: int
    catch_field: int
    #: ``(i, j, seed)`` for every directed link i → j.
    links: tuple[tuple[int, int, int], ...] = ()
    population: int | None = None
    robot: tuple[int, ...] = ()
    human: tuple[int, ...] = ()

    @classmethod
    def root(
        cls,
        seed: int,
        users: int,
        population_seed: int | None = None,
        trajectory_seed: int | None = None,
    ) -> SeedLayout:
        if users < 1:
            raise ValueError("users must be ≥ 1")
        ss = np.random.SeedSequence(seed)
        c = [int(child.generate_state(1)[0]) for child in ss.spawn(4 + 4 * users)]
        return cls(
            layout="root",
            trajectory=trajectory_seed if trajectory_seed is not None else c[1] % 2**31,
            catch_field=c[5],
            links=tuple(
                (i, j, c[4 + 4 * i] ^ (j * _LINK_STRIDE))
                for i in range(users)
                for j in range(users)
                if i != j
            ),
            population=population_seed if population_seed is not None else c[0] % 2**31,
            robot=tuple(c[2 + 4 * i] for i in range(users)),
            human=tuple(c[3 + 4 * i] for i in range(users)),
        )

    @classmethod
    def room_trial(cls, room_seed: int, trial: int, users: int, link_seed: int) -> SeedLayout:
        traj = room_trajectory_seed(room_seed, trial)
        return cls(
            layout="room",
            trajectory=traj,
            catch_field=room_catch_field_seed(traj),
            links=tuple(
                (i, j, room_link_seed(link_seed, i, j))
                for i in range(users)
                for j in range(users)
                if i != j
            ),
        )

    @classmethod
    def terminal_view(cls, trajectory_seed: int) -> SeedLayout:
        """What one networked terminal knows of its room's layout: the target's seed (the links
        are the real network's, the score is the server's, the person and robot its own)."""
        return cls(
            layout="room",
            trajectory=trajectory_seed,
            catch_field=room_catch_field_seed(trajectory_seed),
        )

    def link(self, i: int, j: int) -> int:
        for a, b, seed in self.links:
            if a == i and b == j:
                return seed
        raise KeyError(f"the {self.layout} layout has no link {i}→{j}")
