"""Shared plumbing of the benchmarks: result files, machine facts, summary statistics.

Parallel trials are :mod:`harness.parallel`, which the CLI uses too.
"""

from __future__ import annotations

import json
import os
import platform
import sys
import time
from collections.abc import Callable, Iterable
from pathlib import Path
from typing import Any

RESULTS_DIR = Path(__file__).resolve().parent / "results"


def machine_info() -> dict[str, Any]:
    return {
        "python": platform.python_version(),
        "machine": platform.machine(),
        "cpus": os.cpu_count(),
        "date": time.strftime("%Y-%m-%d"),
    }


def write_result(name: str, data: dict[str, Any], out_dir: Path | None = None) -> Path:
    directory = out_dir or RESULTS_DIR
    directory.mkdir(parents=True, exist_ok=True)
    path = directory / f"{name}.json"
    path.write_text(json.dumps(data, indent=2, sort_keys=False) + "\n")
    return path


def publish(
    name: str,
    result: dict[str, Any],
    out_dir: Path | None,
    as_json: bool,
    plot: Callable[[Path], None] | None,
    table: Callable[[], None],
) -> Path:
    """Write ``bench/results/<name>.json`` (+ its PNG), then print the JSON or the table."""
    path = write_result(name, result, out_dir)
    if plot is not None:
        plot(path.with_suffix(".png"))
    if as_json:
        sys.stdout.write(json.dumps(result) + "\n")
    else:
        table()
        print(f"wrote {path}")
    return path


def mean(values: Iterable[float]) -> float:
    vals = [v for v in values if v is not None]
    return sum(vals) / len(vals) if vals else float("nan")


def sd(values: Iterable[float]) -> float:
    vals = [v for v in values if v is not None]
    if len(vals) < 2:
        return 0.0
    m = sum(vals) / len(vals)
    return float((sum((v - m) ** 2 for v in vals) / (len(vals) - 1)) ** 0.5)
