"""Clock offset estimation from ping/pong, with a minimum-RTT filter (docs/design.md §6). Pure.

A client sends ``Ping(t0)`` on its own clock; the server stamps ``t1`` at receipt and ``t2`` at
reply; the client reads ``t3`` on arrival. With a symmetric path, the offset is
θ = ((t1 − t0) + (t2 − t3))/2 and the round trip is δ = (t3 − t0) − (t2 − t1). Queues only ever
*add* delay, so the sample with the smallest δ in a recent window carries the least error
(|error| ≤ δ/2): that one sets the offset.

>>> sync = ClockSync()
>>> sync.add(t0=10.000, t1=1005.0015, t2=1005.0016, t3=10.0031)  # server clock = client + 995
>>> round(sync.offset_s, 4), round(sync.rtt_s, 4)
(995.0, 0.003)
>>> round(sync.to_server(11.0), 4)
1006.0
"""

from __future__ import annotations

import math
from collections import deque


class ClockSync:
    def __init__(self, window: int = 16) -> None:
        if window < 1:
            raise ValueError("window must be ≥ 1")
        self._samples: deque[tuple[float, float]] = deque(maxlen=window)  # (rtt, offset)
        self.offset_s = 0.0
        self.rtt_s = math.inf

    @property
    def synced(self) -> bool:
        return bool(self._samples)

    def add(self, t0: float, t1: float, t2: float, t3: float) -> None:
        rtt = (t3 - t0) - (t2 - t1)
        if not (math.isfinite(rtt) and rtt >= 0.0):
            return  # a reordered or corrupt sample: ignore rather than poison the estimate
        offset = ((t1 - t0) + (t2 - t3)) / 2.0
        self._samples.append((rtt, offset))
        self.rtt_s, self.offset_s = min(self._samples)

    def to_server(self, t_local_s: float) -> float:
        return t_local_s + self.offset_s
