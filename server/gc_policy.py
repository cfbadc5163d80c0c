"""When the cyclic garbage collector runs in the server process (design §6.7).

Under load the server allocates ~10 objects per relayed packet (frames, messages), nearly all
freed at once by reference counting, so CPython's default thresholds (700, 10, 10) ran a young
collection every few hundred packets and a full one every few seconds, and a full collection
walks every live object: a measured 20–80 ms stall at 90–150 terminals, which was the p99.
:func:`tune_gc` moves everything alive at start-up out of the collector's sight and makes
threshold-driven collections rare; what the rooms keep per tick is kept in untracked columns
(server.referee) so that rare stays rare.

But some garbage is cyclic and only the collector frees it: pymunk's spaces and bodies hold
each other, so every finished trial leaves its catch field behind, about half a megabyte with
what it holds — a 10-minute soak of 30 rooms grew by 30 MiB a minute. So :class:`Collections`
also runs a full collection on the server's own schedule, every :data:`FULL_PERIOD_S`, from a
slot of the 100 Hz tick, timing each one.
"""

from __future__ import annotations

import gc
import time
from collections import deque
from typing import Any, Final

#: A full collection this often (server-clock seconds): a finished trial's catch field waits at
#: most this long, and at 100 live rooms a collection walks ~30 000 objects (≈ 10 ms here).
FULL_PERIOD_S: Final = 30.0
#: How many recent collections the statistics cover.
STATS_WINDOW: Final = 20


def tune_gc() -> None:
    """Freeze what start-up made and raise the thresholds (see the module's docstring)."""
    gc.freeze()
    gc.set_threshold(100_000, 50, 100)


class Collections:
    """The server's scheduled full collections: :meth:`run_if_due` from the tick."""

    def __init__(self, period_s: float = FULL_PERIOD_S) -> None:
        self.period_s = period_s
        self._due_s: float | None = None
        self.count = 0
        #: (seconds the collection took, objects it freed) of the recent collections.
        self.recent: deque[tuple[float, int]] = deque(maxlen=STATS_WINDOW)

    def run_if_due(self, now_s: float) -> bool:
        """Collect if a period has passed since the last collection (the first call only starts
        the schedule); True if it did."""
        if self._due_s is None:
            self._due_s = now_s + self.period_s
            return False
        if now_s < self._due_s:
            return False
        self._due_s = now_s + self.period_s
        t0 = time.perf_counter()
        freed = gc.collect()
        self.recent.append((time.perf_counter() - t0, freed))
        self.count += 1
        return True

    def stats(self) -> dict[str, Any]:
        """For /api/status: how many scheduled collections ran, and the recent ones' pauses."""
        pauses = [s for s, _ in self.recent]
        return {
            "collections": self.count,
            "last_ms": round(pauses[-1] * 1e3, 3) if pauses else None,
            "max_ms": round(max(pauses) * 1e3, 3) if pauses else None,
            "last_freed": self.recent[-1][1] if self.recent else None,
        }
