"""Failover: a live node adopts the rooms of a node that stopped heartbeating.

Twice a second (server.cluster.node.SWEEP_PERIOD_S) each node declares dead the nodes whose
heartbeat lapsed, asks the directory for the rooms still listed by dead nodes
(``RoomDirectory.orphans``) and tries to claim each one; the claim is an atomic compare-and-set
in Redis, so exactly one node wins a room however many try. The winner rebuilds the room from
what the directory kept (config, hashed tokens, trials started, the plan's position) through the
hub's ``adopt_room`` — the same path a restarted lone server takes (``Hub.reopen_room``): the
interrupted trial is recorded as aborted at its last flush in the shared records, and the room
waits between trials for its terminals and a Start. The hub then lists the room as its own (a
``room_created`` on the directory's channel, with this node's id), and the dead node's join links
lead here (terminals and pages that knew only the dead node come back through any live one,
which redirects them). Between the claim and the listing its tokens are "in transit": a node
asked for one answers ``unavailable`` (try again shortly), not ``auth``.

A node restarted under the same id first takes back what its former incarnation listed (a whole
cluster restarted on the same Redis keeps its rooms).
"""

from __future__ import annotations

import logging
from collections.abc import Awaitable, Callable

from redis.exceptions import RedisError

from server.cluster.directory import RoomDirectory, SavedRoom, honour_cancel
from server.records import OpenRoomRecord, RoomRecord

log = logging.getLogger("haptinet.cluster")

#: The hub's ``adopt_room``: the rebuilt (and listed) room, or None if it cannot be rebuilt.
Reopen = Callable[[OpenRoomRecord], Awaitable[object | None]]


def open_room_record(saved: SavedRoom) -> OpenRoomRecord:
    """The directory's copy of a room in the shape the records give a restarted server."""
    room = RoomRecord(
        saved.room_id, saved.name, saved.config, saved.therapist_id, saved.created_s, None
    )
    return OpenRoomRecord(room, saved.trials_done, saved.plan, saved.tokens)


class Adopter:
    def __init__(self, directory: RoomDirectory, node_id: str, reopen: Reopen) -> None:
        self.directory = directory
        self.node_id = node_id
        self._reopen = reopen

    async def adopt_orphans(self) -> list[str]:
        """Claim and reopen what dead nodes left; the room ids this node adopted."""
        adopted = []
        for room_id, dead in await self.directory.orphans():
            honour_cancel()
            if await self.adopt(room_id, dead):
                adopted.append(room_id)
        return adopted

    async def adopt(self, room_id: str, dead_node: str) -> bool:
        """Take one room over from ``dead_node``; False if another node got it first (or the
        room could not be rebuilt: it is then unlisted, its tokens refused from now on)."""
        if not await self.directory.claim_room(room_id, dead_node, self.node_id):
            return False
        saved = await self.directory.saved_room(room_id)
        room = None
        if saved is not None:
            try:
                room = await self._reopen(open_room_record(saved))
            except Exception:
                # The records were away (the shared PostgreSQL): the hub may hold the room
                # already, and its listing round lists it within a second if so.
                log.exception(
                    "cluster: room %s adopted from %s, reopening failed", room_id, dead_node
                )
                return True
        if room is None:
            log.error(
                "cluster: room %s of node %s cannot be rebuilt from the directory: unlisted",
                room_id,
                dead_node,
            )
            await self.directory.remove_room(room_id, self.node_id)
            return False
        log.warning("cluster: node %s adopted room %s of node %s", self.node_id, room_id, dead_node)
        return True

    async def take_back(self, former: list[str]) -> None:
        """Adopt ``former`` (this node id's rooms before a restart) from itself."""
        for room_id in former:
            honour_cancel()
            try:
                await self.adopt(room_id, self.node_id)
            except (RedisError, OSError):
                log.warning("cluster: could not take back room %s", room_id, exc_info=True)
