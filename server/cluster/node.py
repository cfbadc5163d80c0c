"""One server process as a node of a cluster: what the hub and the API call when Redis is set.

Only imported when ``haptinet serve --redis-url …`` is given; the embedded default (one process,
SQLite, no Redis) never touches it.

* At start the node subscribes to the directory's events (server.cluster.subscriber), which it
  hands to its dashboards, reads what its former incarnation listed (a restart under the same
  id), then registers itself (a heartbeat with a short TTL, so a dead node is noticed within a
  few seconds) and takes those rooms back.
* The hub lists its rooms through it: a room created here is announced with its tokens, its
  config and its progress, so a join link that lands on another node can be resolved there and
  sent here, and so that another node can rebuild the room if this one dies; each change of a
  room's progress follows, in order. A changed room is listed again (the directory publishes the
  change); every second every room is listed again, for a Redis that lost its data
  (server.hub.RELIST_ROUNDS). A room another node has adopted in the meantime (this node was
  taken for dead) is refused to it: the node lets the room go (the hub's ``release_room``).
* Twice a second the node looks for nodes whose heartbeat lapsed, declares them dead (the
  directory makes sure one node tells, once) and adopts the rooms of dead nodes
  (:mod:`server.cluster.adoption`).
* A node that stops cleanly leaves at once, its rooms still listed: another node adopts them.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

from redis.exceptions import RedisError

from server.cluster.adoption import Adopter, Reopen
from server.cluster.directory import RoomDirectory, TokenLocation, honour_cancel
from server.cluster.subscriber import EventSubscriber
from server.dash_events import DashEvent
from server.record_ops import ProgressSaved, RecordOp
from server.records import TokenRecord

if TYPE_CHECKING:
    from server.room import Room

log = logging.getLogger("haptinet.cluster")

#: A node silent for this long is dead to the others (its heartbeat runs every TTL/3).
NODE_TTL_S = 3.0
#: How often this node looks for dead nodes and rooms to adopt: with the TTL, a killed node's
#: rooms are open again elsewhere within about TTL + this + the time to rebuild them.
SWEEP_PERIOD_S = 0.5
#: How long a progress that Redis refused to take waits before it is tried again.
RETRY_PROGRESS_S = 1.0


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
        self._tasks: list[asyncio.Task[None]] = []
        self._subscriber: EventSubscriber | None = None
        self._release: Callable[[str], None] = lambda room_id: None
        #: Progress to write to the directory, in the order the rooms made it.
        self._progress: asyncio.Queue[ProgressSaved] = asyncio.Queue()
        # A Redis outage is logged when listing first fails and when it works again, not at
        # every attempt (the hub lists four times a second).
        self._listing_failed = False

    @property
    def node_id(self) -> str:
        return self.config.node_id

    async def start(
        self,
        deliver: Callable[[DashEvent], None],
        on_live: Callable[[bool], None],
        reopen: Reopen,
        release: Callable[[str], None],
    ) -> None:
        """Subscribe (events to ``deliver``, whether subscribed to ``on_live``), register, and
        start looking for dead nodes and their rooms. ``reopen``: rebuild a room and list it
        (the hub's ``adopt_room``); ``release``: let go of a room another node now hosts."""
        self._release = release
        self._subscriber = EventSubscriber(self.directory, deliver, on_live)
        self._subscriber.start()
        # Read before registering, which starts the new incarnation with an empty list.
        former = await self.directory.listed_by(self.node_id)
        await self.directory.register_node(self.node_id, self.config.public_url, NODE_TTL_S)
        adopter = Adopter(self.directory, self.node_id, reopen)
        loop = asyncio.get_running_loop()
        self._tasks = [
            loop.create_task(self._sweep(adopter, former), name="cluster-sweep"),
            loop.create_task(self._write_progress(), name="cluster-progress"),
        ]

    async def stop(self) -> None:
        for task in self._tasks:
            task.cancel()
        for task in self._tasks:
            with contextlib.suppress(asyncio.CancelledError):
                await task
        # Its rooms stay listed: another node adopts them now (the records keep them open
        # too), as a lone server's rooms survive its restart.
        with contextlib.suppress(Exception):
            await self.directory.leave(self.node_id)
        if self._subscriber is not None:
            await self._subscriber.stop()
        await self.directory.close()

    async def _sweep(self, adopter: Adopter, former: list[str]) -> None:
        await adopter.take_back(former)
        while True:
            honour_cancel()
            try:
                for node_id in await self.directory.declare_dead_nodes():
                    log.warning("cluster: node %s stopped beating and is declared dead", node_id)
                await adopter.adopt_orphans()
            except (RedisError, OSError):  # Redis away for a moment: the next round tries again
                log.debug("cluster: could not look for dead nodes", exc_info=True)
            await asyncio.sleep(SWEEP_PERIOD_S)

    def saw_records(self, ops: Sequence[RecordOp]) -> None:
        """What a room handed to the records: its progress goes to the directory too."""
        for op in ops:
            if isinstance(op, ProgressSaved):
                self._progress.put_nowait(op)

    async def _write_progress(self) -> None:
        while True:
            honour_cancel()
            op = await self._progress.get()
            while True:
                honour_cancel()
                try:
                    await self.directory.save_progress(op.room_id, self.node_id, op.number, op.plan)
                    break
                except (RedisError, OSError):
                    # Keep the order: a later progress must not be overtaken by this one.
                    log.warning("cluster: could not save room %s's progress", op.room_id)
                    await asyncio.sleep(RETRY_PROGRESS_S)

    async def room_created(
        self,
        room: Room,
        therapist_id: int | None,
        created_s: float,
        summary: dict[str, Any],
        tokens: Mapping[str, TokenRecord],
    ) -> None:
        # The room first: a token only resolves while its room is listed.
        await self.directory.add_room(room.id, self.node_id, summary)
        progress = room.progress()
        await self.directory.save_room(
            room.id,
            self.node_id,
            room.config.name,
            room.config.to_json(),
            therapist_id,
            created_s,
            progress.number,
            progress.plan,
        )
        await self.directory.add_tokens(self.node_id, tokens)

    async def room_listed(self, room_id: str, summary: dict[str, Any]) -> None:
        try:
            mine = await self.directory.add_room(room_id, self.node_id, summary)
        except Exception:  # Redis away for a moment: the next round lists it again
            if not self._listing_failed:
                log.warning("cluster: could not list rooms in the directory", exc_info=True)
            self._listing_failed = True
            return
        if self._listing_failed:
            log.warning("cluster: listing rooms in the directory works again")
            self._listing_failed = False
        if not mine:
            log.error(
                "cluster: room %s is hosted by another node now (this one was taken for dead): "
                "letting it go",
                room_id,
            )
            self._release(room_id)

    async def room_closed(self, room_id: str) -> None:
        with contextlib.suppress(Exception):
            await self.directory.remove_room(room_id, self.node_id)

    async def locate(self, token_hash: str) -> TokenLocation | None:
        """Where a token that this node does not host leads (None: nowhere live)."""
        loc = await self.directory.locate_token(token_hash)
        if loc is None or loc.node_id == self.node_id:
            return None
        return loc

    async def in_transit(self, token_hash: str) -> bool:
        """Is the token's room between nodes (its node died, its adopter is not serving it
        yet)? Then the token is good again in a moment."""
        return await self.directory.token_in_transit(token_hash)

    async def rooms(self) -> list[dict[str, Any]]:
        return await self.directory.rooms()

    async def node_urls(self) -> list[str]:
        """The live nodes' public URLs (this one's included), by node id."""
        return [n.base_url for n in await self.directory.nodes()]
