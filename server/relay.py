"""A room's relay: one emulated link (``game.latency.Link``) per directed pair of slots. Sans-IO.

A terminal's state goes to every partner through the link i→j, which holds it for the room's
emulated delay; :meth:`Relay.poll` hands out what is due and :meth:`Relay.next_due` says when to
call it next. Links with no delay, jitter or loss are skipped: their frames go straight to the
partner's connection, and a room whose links are all 0 ms never needs a relay timer.

A frame may come in two encodings, one per wire protocol version (docs/protocol.md,
"Versions"): each partner gets the one its connection speaks, chosen when it is handed out (a
slot that reconnects with another version mid-flight gets what its new connection reads).
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Protocol

from game.latency import Link
from game.seeds import room_link_seed
from server.config import RoomConfig

#: Partner packets due within this of now go out in the same batch: the event loop's timers
#: resolve to ~1 ms anyway, and batching keeps one timer per room instead of one per packet.
RELAY_BATCH_S = 0.0005


class Connected(Protocol):
    """What the relay needs of a slot: its connection key while connected (None: away) and the
    wire protocol version that connection speaks."""

    @property
    def key(self) -> int | None: ...

    @property
    def protocol(self) -> int: ...


#: A frame as (version-1 bytes, version-2 bytes); the same object twice when they agree.
Frames = tuple[bytes, bytes]


class Relay:
    """The directed links between a room's ``config.users`` slots."""

    def __init__(self, config: RoomConfig, link_seed: int = 0) -> None:
        n = config.users
        self._links: dict[tuple[int, int], Link[Frames]] = {
            (i, j): Link(config.link_profile(i, j), room_link_seed(link_seed, i, j))
            for i in range(n)
            for j in range(n)
            if i != j
        }
        self._zero_delay = {
            k: lk.profile.delay_ms == 0 and lk.profile.jitter_ms == 0 and lk.profile.loss == 0
            for k, lk in self._links.items()
        }
        #: Every link 0 ms: nothing ever waits in a link, so there is never a relay timer to set.
        self._all_zero = all(self._zero_delay.values())

    def forward(
        self,
        slot: int,
        frame: bytes,
        now_s: float,
        slots: Sequence[Connected],
        outbox: list[tuple[int, bytes]],
        frame_v1: bytes | None = None,
    ) -> None:
        """Send ``slot``'s partner frame to every other slot: at once over 0-ms links (into
        ``outbox``), otherwise into the link, which holds it for its emulated delay.
        ``frame_v1``: its encoding for version-1 connections, if that differs."""
        frames: Frames = (frame if frame_v1 is None else frame_v1, frame)
        for j, other in enumerate(slots):
            if j == slot:
                continue
            if self._zero_delay[(slot, j)]:
                if other.key is not None:
                    outbox.append((other.key, frames[other.protocol >= 2]))
            else:
                self._links[(slot, j)].send(now_s, frames)

    def next_due(self) -> float | None:
        """When the earliest frame held in a link is due (None: nothing is held)."""
        if self._all_zero:
            return None
        due = [t for lk in self._links.values() if (t := lk.next_arrival()) is not None]
        return min(due) if due else None

    def poll(
        self, now_s: float, slots: Sequence[Connected], outbox: list[tuple[int, bytes]]
    ) -> None:
        """Move the frames due by ``now_s`` (within a batch) to ``outbox``; a frame for a slot
        that is not connected now is dropped, as the network would."""
        limit = now_s + RELAY_BATCH_S
        for (_i, j), link in self._links.items():
            if link.in_flight:
                other = slots[j]
                key, v2 = other.key, other.protocol >= 2
                for frames in link.deliver(limit):
                    if key is not None:
                        outbox.append((key, frames[v2]))
