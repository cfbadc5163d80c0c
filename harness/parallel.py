"""Independent trials in worker processes, in order, with a progress line."""

from __future__ import annotations

import os
from collections.abc import Callable, Sequence
from concurrent.futures import ProcessPoolExecutor
from typing import TypeVar

from harness.progress import ProgressLine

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
