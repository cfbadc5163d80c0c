"""Signal-dependent motor noise, cheap enough for a 1 kHz loop (numbers drawn in blocks)."""

from __future__ import annotations

import math

import numpy as np

from game.random_blocks import BLOCK, NormalBlock, UniformBlock

__all__ = ["BLOCK", "MotorNoise", "NormalBlock", "UniformBlock"]


class MotorNoise:
    """Signal-dependent motor noise, low-passed like muscle force.

    ``sample(F)`` returns ``(const_n + frac·|F|)·z`` where z is a first-order low-pass of white
    noise, z_k = a·z_{k−1} + √(1−a²)·w_k with a = exp(−dt/τ): the √(1−a²) keeps Var z = 1, so the
    output SD is exactly the Harris & Wolpert (1998) law SD = c0 + c·|F| whatever τ is, and the
    spectrum rolls off above 1/(2πτ) ≈ 4–5 Hz as muscle twitch dynamics would make it.
    """

    __slots__ = ("_a", "_b", "_const", "_frac", "_normals", "_z")

    def __init__(
        self,
        const_n: float,
        frac: float,
        tau_s: float,
        dt_s: float,
        rng: np.random.Generator,
        block: int = BLOCK,
    ) -> None:
        if const_n < 0.0 or frac < 0.0:
            raise ValueError("noise SD terms must be ≥ 0")
        if tau_s <= 0.0 or dt_s <= 0.0:
            raise ValueError("tau_s and dt_s must be > 0")
        self._const = float(const_n)
        self._frac = float(frac)
        self._a = math.exp(-dt_s / tau_s)
        self._b = math.sqrt(1.0 - self._a * self._a)
        self._normals = NormalBlock(rng, block)
        # Start in the stationary distribution, so the first samples have the same SD as later ones.
        self._z = self._normals.next()

    @property
    def lag1_autocorrelation(self) -> float:
        """Theoretical lag-1 autocorrelation of z (= a)."""
        return self._a

    def sample(self, command_n: float) -> float:
        z = self._a * self._z + self._b * self._normals.next()
        self._z = z
        return (self._const + self._frac * abs(command_n)) * z
