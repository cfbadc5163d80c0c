"""A small multilayer perceptron in numpy: the ILMP's inference in the 1 kHz process.

The same weights are trained in torch (``predictors/train.py``); a test holds the two to the
same outputs (≤ 1e-5). Inference is allocation-light: one matrix-vector product per layer.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

FloatArray = NDArray[np.float64]

ACTIVATIONS = ("tanh", "relu")


class NumpyMLP:
    def __init__(
        self, weights: list[FloatArray], biases: list[FloatArray], activation: str = "tanh"
    ) -> None:
        if activation not in ACTIVATIONS:
            raise ValueError(f"activation must be one of {ACTIVATIONS}, not {activation!r}")
        if len(weights) != len(biases) or not weights:
            raise ValueError("an MLP needs one bias per weight matrix, and at least one layer")
        for i, (w, b) in enumerate(zip(weights, biases, strict=True)):
            if w.ndim != 2 or b.shape != (w.shape[0],):
                raise ValueError(f"layer {i}: weight {w.shape} and bias {b.shape} do not match")
            if i and w.shape[1] != weights[i - 1].shape[0]:
                raise ValueError(
                    f"layer {i} takes {w.shape[1]} inputs, the layer before gives "
                    f"{weights[i - 1].shape[0]}"
                )
        self.weights = [np.ascontiguousarray(w, dtype=np.float64) for w in weights]
        self.biases = [np.ascontiguousarray(b, dtype=np.float64) for b in biases]
        self.activation = activation

    @property
    def n_inputs(self) -> int:
        return int(self.weights[0].shape[1])

    @property
    def n_outputs(self) -> int:
        return int(self.weights[-1].shape[0])

    def __call__(self, x: FloatArray) -> FloatArray:
        """Forward pass for one input vector (or a batch, one row per sample)."""
        h = np.asarray(x, dtype=np.float64)
        batch = h.ndim == 2
        last = len(self.weights) - 1
        for i, (w, b) in enumerate(zip(self.weights, self.biases, strict=True)):
            h = h @ w.T + b if batch else w @ h + b
            if i < last:
                h = np.tanh(h) if self.activation == "tanh" else np.maximum(h, 0.0)
        return h
