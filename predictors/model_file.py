"""The ILMP model file: weights, feature layout and normalisation in one safe ``.npz``.

Layout (no pickle anywhere; ``numpy.load(..., allow_pickle=False)`` reads it):

- ``spec`` — UTF-8 JSON as a uint8 array::

      {"format": "haptinet-ilmp", "version": 1,
       "models": {"proxy": {"features": {...FeatureSpec...}, "activation": "tanh",
                            "layers": [n_in, 128, 128, horizon], "sha256": "<of the weights>"},
                  "box":   {...}},
       "guard": {...}, "training": {...free-form provenance...}}

- ``proxy/w0``, ``proxy/b0``, ``proxy/w1`` … and ``box/w0`` … — float64 arrays, layer by layer.

A file whose weights do not hash to what its spec says is refused as corrupted; one whose layers
do not fit its feature layout is refused as mismatched; both with the reason in the message.
"""

from __future__ import annotations

import hashlib
import json
import zipfile
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from predictors.features import FeatureSpec
from predictors.mlp import FloatArray, NumpyMLP

FORMAT = "haptinet-ilmp"
VERSION = 1
CHANNELS = ("proxy", "box")


class ModelFileError(ValueError):
    """A model file that cannot be used, with the reason."""


@dataclass
class ChannelModel:
    features: FeatureSpec
    mlp: NumpyMLP


@dataclass
class ModelBundle:
    proxy: ChannelModel
    box: ChannelModel
    guard: dict[str, float] = field(default_factory=dict)
    training: dict[str, Any] = field(default_factory=dict)

    def channel(self, name: str) -> ChannelModel:
        return self.proxy if name == "proxy" else self.box


def _digest(weights: list[FloatArray], biases: list[FloatArray]) -> str:
    h = hashlib.sha256()
    for a in (*weights, *biases):
        arr = np.ascontiguousarray(a, dtype="<f8")
        h.update(str(arr.shape).encode())
        h.update(arr.tobytes())
    return h.hexdigest()


def save_model(path: Path, bundle: ModelBundle) -> None:
    arrays: dict[str, FloatArray | np.ndarray] = {}
    models: dict[str, Any] = {}
    for name in CHANNELS:
        cm = bundle.channel(name)
        ws, bs = cm.mlp.weights, cm.mlp.biases
        for i, (w, b) in enumerate(zip(ws, bs, strict=True)):
            arrays[f"{name}/w{i}"] = w
            arrays[f"{name}/b{i}"] = b
        models[name] = {
            "features": cm.features.to_json(),
            "activation": cm.mlp.activation,
            "layers": [cm.mlp.n_inputs, *[int(w.shape[0]) for w in ws]],
            "sha256": _digest(ws, bs),
        }
    spec = {
        "format": FORMAT,
        "version": VERSION,
        "models": models,
        "guard": bundle.guard,
        "training": bundle.training,
    }
    arrays["spec"] = np.frombuffer(json.dumps(spec, sort_keys=True).encode(), dtype=np.uint8)
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    with path.open("wb") as fh:
        np.savez_compressed(fh, **arrays)  # type: ignore[arg-type]


def load_model(path: Path) -> ModelBundle:
    path = Path(path)
    if not path.is_file():
        raise ModelFileError(f"{path}: no such model file")
    try:
        with np.load(path, allow_pickle=False) as data:
            arrays = {k: data[k] for k in data.files}
    except (zipfile.BadZipFile, ValueError, OSError, EOFError) as exc:
        raise ModelFileError(f"{path}: not a readable HaptiNet ILMP model file ({exc})") from None
    if "spec" not in arrays:
        raise ModelFileError(f"{path}: no 'spec' entry — not a HaptiNet ILMP model file")
    try:
        spec = json.loads(arrays["spec"].tobytes().decode())
    except (UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise ModelFileError(f"{path}: its spec is not valid JSON ({exc})") from None
    if spec.get("format") != FORMAT:
        raise ModelFileError(f"{path}: format {spec.get('format')!r}, expected {FORMAT!r}")
    if spec.get("version") != VERSION:
        raise ModelFileError(
            f"{path}: model file version {spec.get('version')!r}; this HaptiNet reads {VERSION}"
        )
    channels = {}
    for name in CHANNELS:
        m = spec.get("models", {}).get(name)
        if m is None:
            raise ModelFileError(f"{path}: no {name!r} model in the file")
        layers = list(m["layers"])
        try:
            ws = [arrays[f"{name}/w{i}"] for i in range(len(layers) - 1)]
            bs = [arrays[f"{name}/b{i}"] for i in range(len(layers) - 1)]
        except KeyError as exc:
            raise ModelFileError(f"{path}: {name} model is missing the array {exc}") from None
        if _digest(ws, bs) != m["sha256"]:
            raise ModelFileError(f"{path}: {name} weights do not match their checksum (corrupted)")
        try:
            features = FeatureSpec.from_json(m["features"])
            mlp = NumpyMLP(ws, bs, m.get("activation", "tanh"))
        except (TypeError, ValueError) as exc:
            raise ModelFileError(f"{path}: {name} model: {exc}") from None
        if mlp.n_inputs != features.n_inputs or mlp.n_outputs != features.horizon:
            raise ModelFileError(
                f"{path}: {name} model takes {mlp.n_inputs} inputs and gives {mlp.n_outputs} "
                f"outputs, but its features say {features.n_inputs} in and "
                f"{features.horizon} out (mismatched)"
            )
        for stat, size in (
            ("x_mean", mlp.n_inputs),
            ("x_std", mlp.n_inputs),
            ("y_mean", mlp.n_outputs),
            ("y_std", mlp.n_outputs),
        ):
            if len(getattr(features, stat)) != size:
                raise ModelFileError(f"{path}: {name} normalisation {stat} has the wrong size")
        channels[name] = ChannelModel(features, mlp)
    return ModelBundle(
        proxy=channels["proxy"],
        box=channels["box"],
        guard={k: float(v) for k, v in spec.get("guard", {}).items()},
        training=spec.get("training", {}),
    )
