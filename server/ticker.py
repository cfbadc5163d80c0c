"""The server's two clocks of work: the 100 Hz tick and the relay timers.

:class:`Ticker` calls its work every :data:`TICK_S` against absolute deadlines (the referees, the
autostart loop and the reconnect windows run in it) and keeps how late each tick fired.
:class:`RelayTimers` keeps one event-loop timer per room, set for when the earliest packet held in
its emulated links is due.
"""

from __future__ import annotations

import asyncio
import time
from collections import deque
from collections.abc import Callable
from typing import Any

from server.clock import ServerClock
from server.lateness import Lateness
from server.relay import RELAY_BATCH_S
from server.room import Room

TICK_S = 0.010
#: The rooms tick in this many slices, one slice every ``TICK_S / TICK_SLICES``: every room still
#: ticks every ``TICK_S``, but the event loop is never held for all rooms' referee steps at once
#: (100 rooms of physics in one callback hold back every packet that arrives meanwhile; the load
#: test's p99 — bench/README.md, loadtest).
TICK_SLICES = 5
#: The referee tick's lateness statistics cover the last this many ticks (10 s at 100 Hz).
TICK_WINDOW = 1000


class Ticker:
    """Runs ``work(k)`` every ``TICK_S / slices`` on the running event loop once started, with
    ``k`` cycling through ``0 … slices − 1``: slice ``k`` of the work runs every :data:`TICK_S`."""

    def __init__(self, work: Callable[[int], None], slices: int = TICK_SLICES) -> None:
        if slices < 1:
            raise ValueError("a ticker needs at least one slice")
        self._work = work
        self.slices = slices
        self.period_s = TICK_S / slices
        self._task: asyncio.Task[None] | None = None
        #: Lateness (s) of the last :data:`TICK_WINDOW` slice runs against their deadlines.
        self.lateness: deque[float] = deque(maxlen=TICK_WINDOW)
        self.ticks = 0

    def start(self) -> None:
        self._task = asyncio.get_running_loop().create_task(self._tick_forever())

    def cancel(self) -> None:
        if self._task is not None:
            self._task.cancel()

    async def _tick_forever(self) -> None:
        next_t = time.monotonic()
        k = 0
        period = self.period_s
        slices = self.slices
        while True:
            next_t += period
            delay = next_t - time.monotonic()
            if delay < -0.1:
                next_t = time.monotonic()  # a long stall: do not fire a burst of catch-up ticks
            await asyncio.sleep(max(0.0, delay))
            self.lateness.append(time.monotonic() - next_t)
            self.ticks += 1
            self._work(k)
            k = k + 1 if k + 1 < slices else 0

    def stats(self) -> dict[str, Any]:
        """Lateness of the recent ticks against their deadlines (ms)."""
        late = sorted(self.lateness)
        if not late:
            return {"ticks": self.ticks, "window": 0, "p99_ms": None, "max_ms": None}
        p99 = late[min(len(late) - 1, int(0.99 * len(late)))]
        return {
            "ticks": self.ticks,
            "window": len(late),
            "p99_ms": round(p99 * 1e3, 3),
            "max_ms": round(late[-1] * 1e3, 3),
        }


class RelayTimers:
    """One timer per room for its next relayed packet; ``due(room)`` is called when it fires."""

    def __init__(self, clock: ServerClock, due: Callable[[Room], None]) -> None:
        self._clock = clock
        self._due = due
        self._timers: dict[str, tuple[float, asyncio.TimerHandle]] = {}
        #: How late each timer fired against its batch's emulated due time (``/metrics``): the
        #: delay the server adds to a relayed packet beyond the room's emulated link.
        self.lateness = Lateness()

    def schedule(self, room: Room) -> None:
        """Set (or bring forward) the room's timer for the earliest packet held in its links."""
        due = room.next_due()
        if due is None:
            return
        current = self._timers.get(room.id)
        if current is not None and current[0] <= due:
            return
        if current is not None:
            current[1].cancel()
        loop = asyncio.get_running_loop()
        # epoll rounds a timeout up to the next millisecond, so a timer fires 0–1 ms late: aim
        # half a batch early, and the room hands out everything due within the batch.
        handle = loop.call_at(self._clock.loop_time(due - RELAY_BATCH_S), self._fire, room)
        self._timers[room.id] = (due, handle)

    def cancel(self, room_id: str) -> None:
        timer = self._timers.pop(room_id, None)
        if timer:
            timer[1].cancel()

    def _fire(self, room: Room) -> None:
        timer = self._timers.pop(room.id, None)
        if timer is not None:
            self.lateness.observe(self._clock.now() - timer[0])
        self._due(room)
