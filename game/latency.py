"""Sans-IO emulation of one directed network link: delay, jitter, loss, optional reordering.

Used by the headless runner (virtual time) and by the server (wall clock): both only call
``send(t, item)`` and ``deliver(t)`` with their own notion of time.

Delivery convention: an item sent at ``t_s`` with total delay ``d`` is returned by the first
``deliver(t)`` call with ``t ≥ t_s + d − 1 ns``. The nanosecond absorbs binary rounding of tick
times (``0.001 * k``), so on a 1 ms tick grid an item sent on a tick with a whole-millisecond delay
comes out exactly ``d`` later, never one tick late.

>>> link: Link[str] = Link(parse_profile("30ms"), seed=0)
>>> link.send(0.010, "a")
>>> link.deliver(0.039), link.deliver(0.040)
([], ['a'])
"""

from __future__ import annotations

import heapq
import itertools
import math
import re
from collections import deque
from dataclasses import dataclass
from typing import Generic, TypeVar

import numpy as np

from game.random_blocks import NormalBlock, UniformBlock

T = TypeVar("T")

#: Tolerance on the arrival comparison (see the module docstring).
ARRIVAL_TOLERANCE_S = 1e-9
#: Random numbers are drawn in blocks: a scalar Generator call costs ~1 µs, a block entry ~10 ns.
_BLOCK = 256


@dataclass(frozen=True)
class LinkProfile:
    """Statistics of one directed link. ``delay_ms`` is the mean one-way delay."""

    delay_ms: float = 0.0
    #: SD of a Gaussian added to the delay, truncated so the total is never negative. Unless
    #: ``reorder``, an item is delivered no earlier than the one sent before it (a real path keeps
    #: order: jitter comes from queues), which trims the SD slightly when jitter ≳ send period / 3.
    jitter_ms: float = 0.0
    loss: float = 0.0
    reorder: bool = False
    name: str = ""

    def __post_init__(self) -> None:
        for key in ("delay_ms", "jitter_ms"):
            value = getattr(self, key)
            if isinstance(value, bool) or not isinstance(value, (int, float)):
                raise ValueError(f"{key} must be a number, got {value!r}")
            if not (math.isfinite(value) and value >= 0.0):
                raise ValueError(f"{key} must be finite and ≥ 0, got {value!r}")
        if isinstance(self.loss, bool) or not isinstance(self.loss, (int, float)):
            raise ValueError(f"loss must be a number, got {self.loss!r}")
        if not (math.isfinite(self.loss) and 0.0 <= self.loss <= 1.0):
            raise ValueError(f"loss must be a probability in [0, 1], got {self.loss!r}")
        if not isinstance(self.reorder, bool):
            raise ValueError(f"reorder must be a bool, got {self.reorder!r}")
        if not isinstance(self.name, str) or "," in self.name or "=" in self.name:
            raise ValueError(f"name must be a string without ',' or '=', got {self.name!r}")
        if self.name != self.name.strip():
            raise ValueError(f"name must not start or end with spaces, got {self.name!r}")

    def to_text(self) -> str:
        """The ``key=value`` form that :func:`parse_profile` reads back to an equal profile."""
        parts = [
            f"delay={self.delay_ms!r}",
            f"jitter={self.jitter_ms!r}",
            f"loss={self.loss!r}",
            f"reorder={int(self.reorder)}",
        ]
        if self.name:
            parts.append(f"name={self.name}")
        return ",".join(parts)


def _constant(ms: float) -> LinkProfile:
    return LinkProfile(delay_ms=ms, name=f"{ms:g}ms")


#: Named profiles: the paper's constant delays and its three intercity links (Fig. 4B means; the
#: jitter is our estimate of "a few ms" — the paper shows distributions, not their SDs).
PROFILES: dict[str, LinkProfile] = {
    **{p.name: p for p in (_constant(ms) for ms in (0.0, 10.0, 30.0, 50.0, 100.0))},
    "intercity-ab": LinkProfile(delay_ms=34.5, jitter_ms=2.5, name="intercity-ab"),
    "intercity-ac": LinkProfile(delay_ms=40.1, jitter_ms=3.0, name="intercity-ac"),
    "intercity-bc": LinkProfile(delay_ms=43.8, jitter_ms=3.5, name="intercity-bc"),
}

_NUMBER_MS = re.compile(r"^([-+]?(?:[0-9]+(?:\.[0-9]*)?|\.[0-9]+))\s*(?:ms)?$")


def parse_profile(text: str) -> LinkProfile:
    """Read a profile: a name (``"intercity-ab"``), a delay (``"30"``, ``"30ms"``, ``"12.5 ms"``) or
    ``key=value`` pairs (``"delay=30,jitter=2,loss=0.01,reorder=1,name=lab"``; delay/jitter in ms).

    Raises ValueError with the reason on anything else.
    """
    if not isinstance(text, str):
        raise ValueError(f"link profile must be a string, got {type(text).__name__}")
    s = text.strip()
    if not s:
        raise ValueError("empty link profile")
    if s in PROFILES:
        return PROFILES[s]
    m = _NUMBER_MS.match(s)
    if m:
        try:
            return _constant(float(m.group(1)))
        except ValueError as exc:
            raise ValueError(f"bad link profile {text!r}: {exc}") from None
    if "=" not in s:
        raise ValueError(
            f"bad link profile {text!r}: expected one of {sorted(PROFILES)}, a delay like '30ms', "
            "or key=value pairs (delay, jitter, loss, reorder, name)"
        )
    numbers = {"delay": 0.0, "jitter": 0.0, "loss": 0.0}
    reorder = False
    name = ""
    seen: set[str] = set()
    for part in s.split(","):
        key, sep, value = (x.strip() for x in part.partition("="))
        if not sep or not key:
            raise ValueError(f"bad link profile {text!r}: {part!r} is not key=value")
        if key in seen:
            raise ValueError(f"bad link profile {text!r}: {key!r} given twice")
        seen.add(key)
        if key == "name":
            name = value
        elif key == "reorder":
            if value.lower() not in ("0", "1", "true", "false"):
                raise ValueError(f"bad link profile {text!r}: reorder must be 0/1/true/false")
            reorder = value.lower() in ("1", "true")
        elif key in numbers:
            number = value[:-2] if key != "loss" and value.endswith("ms") else value
            try:
                numbers[key] = float(number)
            except ValueError:
                raise ValueError(
                    f"bad link profile {text!r}: {key}={value!r} is not a number"
                ) from None
        else:
            raise ValueError(
                f"bad link profile {text!r}: unknown key {key!r}; "
                "known: delay, jitter, loss, reorder, name"
            )
    try:
        return LinkProfile(
            delay_ms=numbers["delay"],
            jitter_ms=numbers["jitter"],
            loss=numbers["loss"],
            reorder=reorder,
            name=name,
        )
    except ValueError as exc:
        raise ValueError(f"bad link profile {text!r}: {exc}") from None


class Link(Generic[T]):
    """One directed link. Items keep their identity; each is delivered at most once."""

    def __init__(self, profile: LinkProfile, seed: int) -> None:
        self.profile = profile
        self._rng = np.random.default_rng(seed)
        self._delay_s = profile.delay_ms * 1e-3
        self._jitter_s = profile.jitter_ms * 1e-3
        self._loss = profile.loss
        self._fifo: deque[tuple[float, T]] = deque()
        self._heap: list[tuple[float, int, T]] = []
        self._order = itertools.count()  # tie-breaker: equal arrival times keep send order
        self._last_arrival_s = -math.inf
        # Two block streams on one generator, refilled in the order they run dry.
        self._normals = NormalBlock(self._rng, _BLOCK)
        self._uniforms = UniformBlock(self._rng, _BLOCK)
        self._sent = 0
        self._lost = 0
        self._delivered = 0

    @property
    def sent(self) -> int:
        return self._sent

    @property
    def lost(self) -> int:
        return self._lost

    @property
    def delivered(self) -> int:
        return self._delivered

    @property
    def in_flight(self) -> int:
        return len(self._fifo) + len(self._heap)

    def _draw_delay_s(self) -> float:
        if self._jitter_s == 0.0:
            return self._delay_s
        # Truncated Gaussian by rejection; at delay ≥ 2·jitter a retry happens < 3 % of the time.
        for _ in range(64):
            d = self._delay_s + self._jitter_s * self._normals.next()
            if d >= 0.0:
                return d
        return 0.0

    def send(self, t_s: float, item: T) -> None:
        """Put ``item`` on the link at time ``t_s``; it may be lost."""
        self._sent += 1
        if self._loss and self._uniforms.next() < self._loss:
            self._lost += 1
            return
        arrival = t_s + self._draw_delay_s()
        if self.profile.reorder:
            heapq.heappush(self._heap, (arrival, next(self._order), item))
        else:
            # In order: never before the item sent before it.
            if arrival < self._last_arrival_s:
                arrival = self._last_arrival_s
            self._last_arrival_s = arrival
            self._fifo.append((arrival, item))

    def deliver(self, t_s: float) -> list[T]:
        """Items due by ``t_s`` (arrival ≤ t_s + 1 ns), in arrival order."""
        limit = t_s + ARRIVAL_TOLERANCE_S
        fifo = self._fifo
        if fifo:
            if fifo[0][0] > limit:
                return []
            out = []
            while fifo and fifo[0][0] <= limit:
                out.append(fifo.popleft()[1])
            self._delivered += len(out)
            return out
        heap = self._heap
        if not heap or heap[0][0] > limit:
            return []
        out = []
        while heap and heap[0][0] <= limit:
            out.append(heapq.heappop(heap)[2])
        self._delivered += len(out)
        return out

    def next_arrival(self) -> float | None:
        """When the earliest item in flight is due (None if nothing is), in O(1)."""
        if self._fifo:
            return self._fifo[0][0]
        if self._heap:
            return self._heap[0][0]
        return None

    def arrival_times(self) -> list[float]:
        """Scheduled arrival times of the items in flight, ascending (for tests and plots)."""
        if self._fifo:
            return [a for a, _ in self._fifo]
        return sorted(a for a, _, _ in self._heap)
