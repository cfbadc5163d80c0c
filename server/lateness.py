"""How late something ran, counted in fixed buckets (sans-IO): the relay's timer against each
batch's emulated due time, exported by ``/metrics`` as a Prometheus histogram (server.metrics).

Counting is one ``bisect`` and two additions per observation, in the event loop; the export
reads the counts when scraped. Buckets in seconds, chosen around the relay's budget: the paper's
links are 30–200 ms and the server's own part should stay under a millisecond or two
(bench/README.md, loadtest: p99 ≤ 5 ms is the capacity criterion).
"""

from __future__ import annotations

import bisect
from collections.abc import Sequence
from typing import Final

#: Upper bounds (s) of the buckets; one more bucket above the last (+Inf).
BOUNDS_S: Final = (0.0005, 0.001, 0.002, 0.005, 0.01, 0.02, 0.05, 0.1, 0.5)


class Lateness:
    """Counts per bucket (``counts[i]``: observations ≤ ``bounds[i]`` and > the one before;
    the last: above every bound), their number and their sum."""

    __slots__ = ("bounds", "count", "counts", "sum_s")

    def __init__(self, bounds: Sequence[float] = BOUNDS_S) -> None:
        if list(bounds) != sorted(set(bounds)) or not bounds:
            raise ValueError("bounds must be distinct and ascending")
        self.bounds = tuple(bounds)
        self.counts = [0] * (len(self.bounds) + 1)
        self.count = 0
        self.sum_s = 0.0

    def observe(self, late_s: float) -> None:
        """One lateness (s); early counts as 0."""
        late = late_s if late_s > 0.0 else 0.0
        self.counts[bisect.bisect_left(self.bounds, late)] += 1
        self.count += 1
        self.sum_s += late

    def cumulative(self) -> list[tuple[float, int]]:
        """(upper bound, observations ≤ it) per bucket, +Inf last: Prometheus' histogram."""
        out, total = [], 0
        for bound, n in zip((*self.bounds, float("inf")), self.counts, strict=True):
            total += n
            out.append((bound, total))
        return out
