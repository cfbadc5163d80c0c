"""Shared plumbing of the benchmarks: parallel trials, result files, plots."""

from __future__ import annotations

import json
import os
import platform
import sys
import time
from collections.abc import Callable, Iterable, Sequence
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path
from typing import Any, TypeVar

from haptinet.progress import ProgressLine

RESULTS_DIR = Path(__file__).resolve().parent / "results"

A = TypeVar("A")
R = TypeVar("R")


def default_workers() -> int:
    return max(1, os.cpu_count() or 1)


def run_parallel(
    fn: Callable[[A], R], items: Sequence[A], workers: int, label: str, quiet: bool = False
) -> list[R]:
    """Map ``fn`` over ``items`` in worker processes, in order, with a progress line."""
    progress = None if quiet else ProgressLine(label)
    out: list[R] = []
    if workers <= 1:
        for k, item in enumerate(items):
            out.append(fn(item))
            if progress:
                progress((k + 1) / len(items), f"{k + 1}/{len(items)} trials")
        return out
    with ProcessPoolExecutor(max_workers=workers) as pool:
        for k, r in enumerate(pool.map(fn, items, chunksize=1)):
            out.append(r)
            if progress:
                progress((k + 1) / len(items), f"{k + 1}/{len(items)} trials")
    return out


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
