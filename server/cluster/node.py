"""One server process as a node of a cluster: what the hub and the API call when Redis is set.

Only imported when ``haptinet serve --redis-url …`` is given; the embedded default (one process,
SQLite, no Redis) never touches it.

* At start the node registers itself (a heartbeat with a short TTL, so a dead node's rooms drop
  out of the directory within a few seconds) and every second re-announces its live rooms'
  summaries.
* A room created here is announced with its tokens, so a join link that lands on another node
  can be resolved there and sent here.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from typing import Any

from server.cluster.directory import RoomDirectory, TokenLocation
from server.records import TokenRecord

log = logging.getLogger("haptinet.cluster")

#: A node silent for this long is dead to the others (its heartbeat runs every TTL/3).
NODE_TTL_S = 3.0
ANNOUNCE_PERIOD_S = 1.0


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
        self._announcer: asyncio.Task[None] | None = None

    @property
    def node_id(self) -> str:
        return self.config.node_id

    async def start(self, summaries: Callable[[], Mapping[str, dict[str, Any]]]) -> None:
        await self.directory.register_node(self.node_id, self.config.public_url, NODE_TTL_S)
        self._announcer = asyncio.get_running_loop().create_task(self._announce(summaries))

    async def stop(self) -> None:
        if self._announcer is not None:
            self._announcer.cancel()
            with contextlib.suppress(asyncio.CancelledError):
                await self._announcer
        with contextlib.suppress(Exception):
            await self.directory.unregister_node(self.node_id)
        await self.directory.close()

    async def _announce(self, summaries: Callable[[], Mapping[str, dict[str, Any]]]) -> None:
        while True:
            await asyncio.sleep(ANNOUNCE_PERIOD_S)
            try:
                for room_id, summary in summaries().items():
                    await self.directory.add_room(room_id, self.node_id, summary)
            except Exception:  # Redis away for a moment: the next round tries again
                log.warning("cluster: could not announce rooms", exc_info=True)

    async def room_created(
        self, room_id: str, summary: dict[str, Any], tokens: Mapping[str, TokenRecord]
    ) -> None:
        # The room first: a token only resolves while its room is listed.
        await self.directory.add_room(room_id, self.node_id, summary)
        await self.directory.add_tokens(self.node_id, tokens)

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
