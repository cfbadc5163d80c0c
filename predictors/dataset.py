"""The ILMP's training data: one format for simulated recordings and real trial logs.

A dataset is a directory:

- ``manifest.json`` — what was recorded: ``{"format": "haptinet-dataset", "version": 1,
  "t_net_s": 0.01, "trials": [{"file": "trial-0000.npz", "condition": …, "users": …,
  "resistance_n": …, "predictor": …, "link": {…}, "population": …, "population_seed": …,
  "trajectory_seed": …, "seed": …, "people": [{…PersonParams…}]}, …], "content_sha256": …,
  "recipe": {…the command's arguments…}}``;
- one ``.npz`` per trial (no pickle), on the 100-Hz grid of the terminals' state packets:

  ============== ======== =====================================================================
  column         shape    meaning
  ============== ======== =====================================================================
  t_s            (N,)     send time of packet k, s (0, 0.01, …)
  target_x_m     (N+T,)   target position on the same grid, T samples past the end (known ahead)
  proxy_x_m      (N, U)   each user's measured handle position, m
  proxy_v_m_s    (N, U)   its estimated velocity, m/s (filtered encoder difference)
  box_x_m        (N, U)   the user's box replica position, m
  box_v_m_s      (N, U)   its velocity, m/s
  handle_force_n (N, U)   the handle force sensor, N
  ============== ======== =====================================================================

The server's 100-Hz trial log carries the same columns, so a clinic's real recordings load with
the same :func:`load_dataset`.
"""

from __future__ import annotations

import hashlib
import json
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from predictors.features import SERIES

FORMAT = "haptinet-dataset"
VERSION = 1
#: Target samples stored past the last packet: the features look 50 T_net ahead.
TARGET_LOOKAHEAD = 60


class DatasetError(ValueError):
    pass


@dataclass
class TrialRecord:
    t_s: NDArray[np.float64]
    target_x_m: NDArray[np.float64]
    series: dict[str, NDArray[np.float64]]  # name → (N, U)
    meta: dict[str, Any]

    @property
    def users(self) -> int:
        return int(self.series["proxy_x_m"].shape[1])

    def user(self, u: int) -> dict[str, NDArray[np.float64]]:
        return {name: self.series[name][:, u] for name in SERIES}


def write_trial(directory: Path, index: int, record: TrialRecord) -> dict[str, Any]:
    """Write one trial; return its manifest entry (with the file's hash)."""
    name = f"trial-{index:04d}.npz"
    path = Path(directory) / name
    arrays = {"t_s": record.t_s, "target_x_m": record.target_x_m, **record.series}
    with path.open("wb") as fh:
        np.savez_compressed(fh, **arrays)  # type: ignore[arg-type]
    entry = dict(record.meta)
    entry["file"] = name
    entry["samples"] = len(record.t_s)
    entry["sha256"] = hashlib.sha256(path.read_bytes()).hexdigest()
    return entry


def write_manifest(directory: Path, entries: list[dict[str, Any]], recipe: dict[str, Any]) -> Path:
    digest = hashlib.sha256()
    for e in entries:
        digest.update(e["sha256"].encode())
    manifest = {
        "format": FORMAT,
        "version": VERSION,
        "t_net_s": 0.01,
        "columns": ["t_s", "target_x_m", *SERIES],
        "recipe": recipe,
        "content_sha256": digest.hexdigest(),
        "trials": entries,
    }
    path = Path(directory) / "manifest.json"
    path.write_text(json.dumps(manifest, indent=1, sort_keys=True) + "\n")
    return path


def read_manifest(directory: Path) -> dict[str, Any]:
    path = Path(directory) / "manifest.json"
    if not path.is_file():
        raise DatasetError(f"{directory}: no manifest.json — not a HaptiNet dataset")
    manifest: dict[str, Any] = json.loads(path.read_text())
    if manifest.get("format") != FORMAT or manifest.get("version") != VERSION:
        raise DatasetError(f"{directory}: not a version-{VERSION} {FORMAT} manifest")
    return manifest


def load_dataset(directory: Path, verify: bool = True) -> list[TrialRecord]:
    """Every trial of a dataset directory, checked against its manifest."""
    manifest = read_manifest(directory)
    out = []
    for entry in manifest["trials"]:
        path = Path(directory) / entry["file"]
        if verify and hashlib.sha256(path.read_bytes()).hexdigest() != entry["sha256"]:
            raise DatasetError(f"{path}: contents do not match the manifest's hash")
        with np.load(path, allow_pickle=False) as data:
            missing = [c for c in ("t_s", "target_x_m", *SERIES) if c not in data.files]
            if missing:
                raise DatasetError(f"{path}: missing columns {missing}")
            series = {name: np.asarray(data[name], dtype=float) for name in SERIES}
            out.append(
                TrialRecord(
                    t_s=np.asarray(data["t_s"], dtype=float),
                    target_x_m=np.asarray(data["target_x_m"], dtype=float),
                    series=series,
                    meta=entry,
                )
            )
    return out
