"""Random numbers drawn from numpy in blocks and served as plain Python floats.

A per-tick numpy call (or a numpy scalar in arithmetic) costs more than the rest of a 1 kHz tick,
so every hot loop — people's motor noise, the robot's force sensor, the link emulator's jitter —
draws its numbers through one of these. Deterministic: the sequence is the generator's own.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
from numpy.typing import NDArray

BLOCK = 4096


class _Block:
    __slots__ = ("_block", "_buf", "_draw", "_i")

    def __init__(self, draw: Callable[[int], NDArray[np.float64]], block: int) -> None:
        if block < 1:
            raise ValueError("block must be ≥ 1")
        self._draw = draw
        self._block = block
        self._buf: list[float] = []
        self._i = 0

    def next(self) -> float:
        i = self._i
        if i >= len(self._buf):
            self._buf = self._draw(self._block).tolist()
            i = 0
        self._i = i + 1
        return self._buf[i]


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
