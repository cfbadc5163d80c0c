"""Lateness of the 1 kHz loop's ticks against their deadlines: per report window and per run.

The window (about 1 s) keeps every sample and gives exact percentiles for the ~1 Hz report. The
run keeps a 10-µs histogram up to 100 ms instead (an hour would otherwise be 3.6 M samples), so
the run's p50/p99 are exact to one bin and the maximum is exact.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Final

BIN_S: Final = 1e-5
N_BINS: Final = 10_000  # 100 ms; later samples go to one overflow bin


@dataclass(frozen=True)
class WindowStats:
    p50_s: float
    p99_s: float
    max_s: float
    #: Ticks more than ``late_after_s`` late, plus ticks skipped by an overrun.
    late_ticks: int
    ticks: int


@dataclass(frozen=True)
class RunStats:
    p50_s: float
    p99_s: float
    max_s: float
    ticks: int
    late_ticks: int
    overruns: int
    skipped_ticks: int


def _pick(sorted_values: list[float], q: float) -> float:
    # Nearest rank: the value with at least q of the samples at or below it.
    n = len(sorted_values)
    return sorted_values[min(n - 1, max(0, int(q * n + 0.999999) - 1))]


class LatenessStats:
    def __init__(self, late_after_s: float = 0.001) -> None:
        self.late_after_s = late_after_s
        self._window: list[float] = []
        self._window_late = 0
        self._hist = [0] * (N_BINS + 1)
        self.ticks = 0
        self.late_ticks = 0
        self.max_s = 0.0
        self.overruns = 0
        self.skipped_ticks = 0

    def add(self, lateness_s: float) -> None:
        if lateness_s < 0.0:
            lateness_s = 0.0
        self._window.append(lateness_s)
        # floor, not int(): the same bin for a lateness ≥ 0, without a type call (int() of a
        # float costs several times math.floor's C call, every tick).
        i = math.floor(lateness_s / BIN_S)
        self._hist[i if i < N_BINS else N_BINS] += 1
        self.ticks += 1
        if lateness_s > self.max_s:
            self.max_s = lateness_s
        if lateness_s > self.late_after_s:
            self._window_late += 1
            self.late_ticks += 1

    def skipped(self, n_ticks: int) -> None:
        """An overrun: ``n_ticks`` were never run."""
        self.overruns += 1
        self.skipped_ticks += n_ticks
        self._window_late += n_ticks

    def take_window(self) -> WindowStats:
        """Statistics of the window since the last call; starts a new window."""
        values = sorted(self._window)
        late = self._window_late
        self._window = []
        self._window_late = 0
        if not values:
            return WindowStats(0.0, 0.0, 0.0, late, 0)
        return WindowStats(_pick(values, 0.5), _pick(values, 0.99), values[-1], late, len(values))

    def run(self) -> RunStats:
        return RunStats(
            self._hist_quantile(0.5),
            self._hist_quantile(0.99),
            self.max_s,
            self.ticks,
            self.late_ticks,
            self.overruns,
            self.skipped_ticks,
        )

    def _hist_quantile(self, q: float) -> float:
        if self.ticks == 0:
            return 0.0
        need = q * self.ticks
        seen = 0
        for i, count in enumerate(self._hist):
            seen += count
            if seen >= need and count:
                # The bin's upper edge: never reports a percentile better than measured.
                return min((i + 1) * BIN_S, self.max_s)
        return self.max_s
