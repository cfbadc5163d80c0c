"""Random numbers drawn from numpy in blocks and served as plain Python floats.

A per-tick numpy call (or a numpy scalar in arithmetic) costs more than the rest of a 1 kHz tick,
so every hot loop — people's motor noise, the robot's force sensor, the link emulator's jitter —
draws its numbers through one of these. Deterministic: the sequence is the generator's own.
"""

from __future__ import annotations

from collections.abc import Callable
from itertools import chain

import numpy as np
from numpy.typing import NDArray

BLOCK = 4096


class _Block:
    """The numbers of ``draw(block)``, one block after another, each drawn when the last one is
    used up (the first at the first number, as a loop over an index would).

    ``next`` is the ``__next__`` of one C iterator over them (``chain.from_iterable`` of a
    ``callable_iterator`` that draws a block per call): a number costs a C call, not a Python
    method's index arithmetic and length check — this runs a few times in every 1 ms tick.
    """

    __slots__ = ("next",)

    next: Callable[[], float]

    def __init__(self, draw: Callable[[int], NDArray[np.float64]], block: int) -> None:
        if block < 1:
            raise ValueError("block must be ≥ 1")

        def blocks() -> list[float]:
            out: list[float] = draw(block).tolist()
            return out

        # iter(f, sentinel) calls f until it returns the sentinel: never, for a list.
        self.next = chain.from_iterable(iter(blocks, None)).__next__


class NormalBlock(_Block):
    """Standard normals from ``rng``, drawn ``block`` at a time."""

    __slots__ = ()

    def __init__(self, rng: np.random.Generator, block: int = BLOCK) -> None:
        super().__init__(rng.standard_normal, block)


class UniformBlock(_Block):
    """Uniforms on [0, 1) from ``rng``, drawn ``block`` at a time."""

    __slots__ = ()

    def __init__(self, rng: np.random.Generator, block: int = 256) -> None:
        super().__init__(rng.random, block)
