"""The server clock: the one time base every wire time and every room hook refers to."""

from __future__ import annotations

import time

#: The server clock starts here so that no client can get away with assuming it equals its own.
SERVER_CLOCK_ORIGIN_S = 1000.0


class ServerClock:
    """Monotonic seconds with an arbitrary origin: the clock every wire time refers to."""

    def __init__(self) -> None:
        self.offset_s = SERVER_CLOCK_ORIGIN_S - time.monotonic()
        self._wall_minus_server_s = time.time() - self.now()

    def now(self) -> float:
        return time.monotonic() + self.offset_s

    def wall(self, t_server_s: float) -> float:
        """The Unix time of a server time (for dates in the records)."""
        return t_server_s + self._wall_minus_server_s

    def from_wall(self, wall_s: float) -> float:
        """The server time of a Unix time (the inverse of :meth:`wall`, in this process)."""
        return wall_s - self._wall_minus_server_s

    def loop_time(self, t_server_s: float) -> float:
        """``loop.time()`` is ``time.monotonic()``: the event loop's time of a server time."""
        return t_server_s - self.offset_s
