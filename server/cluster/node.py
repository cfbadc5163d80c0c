"""One server process as a node of a cluster: what the hub and the API call when Redis is set.

Only imported when ``haptinet serve --redis-url …`` is given; the embedded default (one process,
SQLite, no Redis) never touches it.

* At start the node subscribes to the directory's events (server.cluster.subscriber), which it
  hands to its dashboards, then registers itself (a heartbeat with a short TTL, so a dead node's
  rooms drop out of the directory within a few seconds).
* The hub lists its rooms through it: a room created here is announced with its tokens, so a join
  link that lands on another node can be resolved there and sent here; a changed room is listed
  again (the directory publishes the change); every second every room is listed again, for a
  Redis that lost its data (server.hub.RELIST_ROUNDS).
* About once a second the node looks for nodes whose heartbeat lapsed and declares them dead
  (the directory makes sure one node tells, once).
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from typing import Any

from server.cluster.directory import RoomDirectory, TokenLocation
from server.cluster.subscriber import EventSubscriber
from server.dash_events import DashEvent
from server.records import TokenRecord

log = logging.getLogger("haptinet.cluster")

#: A node silent for this long is dead to the others (its heartbeat runs every TTL/3).
NODE_TTL_S = 3.0
#: How often this node looks for dead ones: a dead node is declared within TTL + this.
SWEEP_PERIOD_S = 1.0


@dataclass(frozen=True)
class ClusterConfig:
    redis_url: str
    node_id: str
    #: How browsers and agents reach this node, e.g. ``http://127.0.0.1:8081`` (for redirects).
    public_url: str


class ClusterNode:
    def __init__(self, config: ClusterConfig) -> None:
        self.config = config
        self.directory = RoomDirectory.from_url(config.redis_url)
        self._sweeper: asyncio.Task[None] | None = None
        self._subscriber: EventSubscriber | None = None
        # A Redis outage is logged when listing first fails and when it works again, not at
        # every attempt (the hub lists four times a second).
        self._listing_failed = False

    @property
    def node_id(self) -> str:
        return self.config.node_id

    async def start(
        self, deliver: Callable[[DashEvent], None], on_live: Callable[[bool], None]
    ) -> None:
        """Subscribe (events to ``deliver``, whether subscribed to ``on_live``), register, and
        start looking for dead nodes."""
        self._subscriber = EventSubscriber(self.directory, deliver, on_live)
        self._subscriber.start()
        await self.directory.register_node(self.node_id, self.config.public_url, NODE_TTL_S)
        self._sweeper = asyncio.get_running_loop().create_task(self._sweep())

    async def stop(self) -> None:
        if self._sweeper is not None:
            self._sweeper.cancel()
            with contextlib.suppress(asyncio.CancelledError):
                await self._sweeper
        with contextlib.suppress(Exception):
            await self.directory.unregister_node(self.node_id)
        if self._subscriber is not None:
            await self._subscriber.stop()
        await self.directory.close()

    async def _sweep(self) -> None:
        while True:
            await asyncio.sleep(SWEEP_PERIOD_S)
            try:
                for node_id in await self.directory.declare_dead_nodes():
                    log.warning("cluster: node %s stopped beating and is declared dead", node_id)
            except Exception:  # Redis away for a moment: the next round tries again
                log.debug("cluster: could not look for dead nodes", exc_info=True)

    async def room_created(
        self, room_id: str, summary: dict[str, Any], tokens: Mapping[str, TokenRecord]
    ) -> None:
        # The room first: a token only resolves while its room is listed.
        await self.directory.add_room(room_id, self.node_id, summary)
        await self.directory.add_tokens(self.node_id, tokens)

    async def room_listed(self, room_id: str, summary: dict[str, Any]) -> None:
        try:
            await self.directory.add_room(room_id, self.node_id, summary)
        except Exception:  # Redis away for a moment: the next round lists it again
            if not self._listing_failed:
                log.warning("cluster: could not list rooms in the directory", exc_info=True)
            self._listing_failed = True
            return
        if self._listing_failed:
            log.warning("cluster: listing rooms in the directory works again")
            self._listing_failed = False

    async def room_closed(self, room_id: str) -> None:
        with contextlib.suppress(Exception):
            await self.directory.remove_room(room_id, self.node_id)

    async def locate(self, token_hash: str) -> TokenLocation | None:
        """Where a token that this node does not host leads (None: nowhere live)."""
        loc = await self.directory.locate_token(token_hash)
        if loc is None or loc.node_id == self.node_id:
            return None
        return loc

    async def rooms(self) -> list[dict[str, Any]]:
        return await self.directory.rooms()
