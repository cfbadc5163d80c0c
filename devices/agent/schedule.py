"""Absolute 1-ms deadlines with ride-through catch-up. :class:`Deadlines` is pure (time in).

Tick k is due at t_k = t_start + k·period, never "period after the last tick": a late tick does
not push the later ones back, so the loop keeps its rate on average. When the process wakes late
(the VM stalls 5–19 ms now and then), every missed tick runs back-to-back with its own timestamp:
the elapsed time is integrated in 1-ms substeps, as the fixed-step world and safety layer expect.
Beyond ``max_catch_up`` missed ticks the backlog is not worth replaying (a real handle has moved
on regardless): the oldest are skipped, only the newest ``max_catch_up`` run, and one overrun is
counted.

>>> d = Deadlines(t_start_s=10.0)
>>> [round(d.deadline_s(k), 3) for k in d.due(10.0025)]   # ticks 0, 1, 2 are due
[10.0, 10.001, 10.002]
>>> list(d.due(10.0029)), round(d.next_deadline_s, 3)      # nothing new until 10.003
([], 10.003)
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable

from game.params import T_LOC_S


class Deadlines:
    def __init__(self, t_start_s: float, period_s: float = T_LOC_S, max_catch_up: int = 50) -> None:
        if not period_s > 0.0:
            raise ValueError(f"period_s must be > 0, got {period_s}")
        if max_catch_up < 1:
            raise ValueError(f"max_catch_up must be ≥ 1, got {max_catch_up}")
        self.t_start_s = t_start_s
        self.period_s = period_s
        self.max_catch_up = max_catch_up
        #: Index of the next tick not yet run.
        self.next_k = 0
        self.overruns = 0
        self.skipped_ticks = 0
        #: Ticks the latest :meth:`due` call skipped (0 unless it was an overrun).
        self.last_skipped = 0

    def deadline_s(self, k: int) -> float:
        return self.t_start_s + k * self.period_s

    @property
    def next_deadline_s(self) -> float:
        return self.deadline_s(self.next_k)

    def due(self, now_s: float) -> range:
        """The ticks to run now, oldest first; empty if the next deadline is still ahead."""
        k0 = self.next_k
        self.last_skipped = 0
        if now_s < self.deadline_s(k0):
            return range(0)
        last = math.floor((now_s - self.t_start_s) / self.period_s)
        # Float rounding must never make a tick "due" before its own deadline, nor lose one.
        while self.deadline_s(last) > now_s:
            last -= 1
        while self.deadline_s(last + 1) <= now_s:
            last += 1
        first = k0
        if last - k0 + 1 > self.max_catch_up:
            first = last - self.max_catch_up + 1
            self.overruns += 1
            self.last_skipped = first - k0
            self.skipped_ticks += first - k0
        self.next_k = last + 1
        return range(first, last + 1)


def wait_until(
    deadline_s: float,
    spin_s: float = 0.0,
    clock: Callable[[], float] = time.monotonic,
    sleep: Callable[[float], None] = time.sleep,
) -> None:
    """Sleep until ``deadline_s − spin_s``, then busy-spin to the deadline if ``spin_s > 0``.

    The kernel wakes a sleeper 50–150 µs late; spinning the last stretch removes that on a core
    of its own, and burns the core, so simulated agents sharing a machine must not spin.
    """
    remaining = deadline_s - spin_s - clock()
    if remaining > 0.0:
        sleep(remaining)
    if spin_s > 0.0:
        while clock() < deadline_s:
            pass
