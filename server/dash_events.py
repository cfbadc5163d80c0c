"""The room-list events a therapist dashboard is pushed, as typed values and their JSON, and how a
server finds the events of its own rooms.

One vocabulary for both shapes of the server, so the dashboard has one code path: a lone server
tells its dashboards about its own rooms directly; in a cluster every node writes its rooms to the
Redis room directory, the directory publishes these same events on its channel
(:mod:`server.cluster.directory`), and every node hands what it hears to its own dashboards
(:mod:`server.cluster.subscriber`, :mod:`server.dash_stream`).

The JSON of each event (one object; ``t_s`` is the publisher's wall clock, ``time.time()``):

================  ==================================  ==============================================
``type``          other fields                        when
================  ==================================  ==============================================
``room_created``  ``room``: a listing                 a room is listed for the first time
``room_changed``  ``room``: a listing                 its summary differs from the one listed before
``room_closed``   ``room_id``, ``node_id``            the room closed (or crashed)
``node_joined``   ``node_id``, ``base_url``,          a node registered (``rooms`` empty: a new
                  ``rooms``: listings                 incarnation has none) or came back after it
                                                      had been declared dead (the rooms it still
                                                      lists)
``node_dead``     ``node_id``                         a live node found the node's heartbeat lapsed
``node_left``     ``node_id``                         the node shut down cleanly (its rooms'
                                                      ``room_closed`` come first)
================  ==================================  ==============================================

A *listing* is a room's summary (:func:`server.room_views.summary`: ``name``, ``state``, ``users``,
``condition``, ``trials_done``, ``phase``) plus its ``id`` and the ``node_id`` hosting it (null on a
lone server).
"""

from __future__ import annotations

import json
import time
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any, Literal, TypeAlias

ListedKind = Literal["room_created", "room_changed"]
GoneKind = Literal["node_dead", "node_left"]


@dataclass(frozen=True)
class RoomListed:
    kind: ListedKind
    #: The listing: the room's summary plus ``id`` and ``node_id``.
    room: Mapping[str, Any]
    t_s: float = field(default_factory=time.time)

    @property
    def room_id(self) -> str:
        return str(self.room["id"])


@dataclass(frozen=True)
class RoomClosed:
    room_id: str
    node_id: str | None
    t_s: float = field(default_factory=time.time)


@dataclass(frozen=True)
class NodeJoined:
    node_id: str
    base_url: str
    rooms: tuple[Mapping[str, Any], ...] = ()
    t_s: float = field(default_factory=time.time)


@dataclass(frozen=True)
class NodeGone:
    kind: GoneKind
    node_id: str
    t_s: float = field(default_factory=time.time)


DashEvent: TypeAlias = RoomListed | RoomClosed | NodeJoined | NodeGone


def listing(room_id: str, summary: Mapping[str, Any], node_id: str | None) -> dict[str, Any]:
    """A room's entry in the room list: its summary, its id and the node hosting it."""
    return {**summary, "id": room_id, "node_id": node_id}


def to_json(event: DashEvent) -> dict[str, Any]:
    match event:
        case RoomListed(kind, room, t_s):
            return {"type": kind, "room": dict(room), "t_s": t_s}
        case RoomClosed(room_id, node_id, t_s):
            return {"type": "room_closed", "room_id": room_id, "node_id": node_id, "t_s": t_s}
        case NodeJoined(node_id, base_url, rooms, t_s):
            return {
                "type": "node_joined",
                "node_id": node_id,
                "base_url": base_url,
                "rooms": [dict(r) for r in rooms],
                "t_s": t_s,
            }
        case NodeGone(kind, node_id, t_s):
            return {"type": kind, "node_id": node_id, "t_s": t_s}


def encode(event: DashEvent) -> str:
    # allow_nan=False: a summary is JSON data, and a browser's JSON.parse refuses NaN.
    return json.dumps(to_json(event), allow_nan=False, separators=(",", ":"))


def _listing(value: Any) -> dict[str, Any]:
    if not isinstance(value, dict) or not isinstance(value.get("id"), str):
        raise ValueError("a listing is an object with a string id")
    node = value.get("node_id")
    if node is not None and not isinstance(node, str):
        raise ValueError("a listing's node_id is a string or null")
    return value


def _opt_str(value: Any) -> str | None:
    if value is not None and not isinstance(value, str):
        raise ValueError("expected a string or null")
    return value


def _str(value: Any) -> str:
    if not isinstance(value, str):
        raise ValueError("expected a string")
    return value


def decode(raw: str | bytes) -> DashEvent:
    """An event from its JSON; ValueError if it is not one (the channel is shared, so a reader
    checks what it hands on to browsers)."""
    data = json.loads(raw)
    if not isinstance(data, dict):
        raise ValueError("an event is a JSON object")
    kind, t_s = data.get("type"), data.get("t_s")
    if not isinstance(t_s, int | float) or isinstance(t_s, bool):
        raise ValueError("an event has a number t_s")
    t = float(t_s)
    if kind == "room_created" or kind == "room_changed":
        return RoomListed(kind, _listing(data.get("room")), t)
    if kind == "room_closed":
        return RoomClosed(_str(data.get("room_id")), _opt_str(data.get("node_id")), t)
    if kind == "node_joined":
        rooms = data.get("rooms")
        if not isinstance(rooms, list):
            raise ValueError("node_joined has a list of rooms")
        return NodeJoined(
            _str(data.get("node_id")),
            _str(data.get("base_url")),
            tuple(_listing(r) for r in rooms),
            t,
        )
    if kind == "node_dead" or kind == "node_left":
        return NodeGone(kind, _str(data.get("node_id")), t)
    raise ValueError(f"unknown event type {kind!r}")


class ListingWatch:
    """What this server last listed for each of its live rooms, and what changed since.

    Sans-IO: :meth:`diff` takes the rooms' current summaries and returns the events that turn the
    last listing into this one (a summary is compared as data, so any field that changes is a
    change and nothing else is).
    """

    def __init__(self, node_id: str | None = None) -> None:
        self.node_id = node_id
        self._last: dict[str, dict[str, Any]] = {}

    def diff(self, summaries: Mapping[str, Mapping[str, Any]]) -> list[RoomListed | RoomClosed]:
        now = time.time()
        events: list[RoomListed | RoomClosed] = []
        for room_id, summary in summaries.items():
            old = self._last.get(room_id)
            if old is None or old != summary:
                kind: ListedKind = "room_created" if old is None else "room_changed"
                events.append(RoomListed(kind, listing(room_id, summary, self.node_id), now))
        events += [
            RoomClosed(room_id, self.node_id, now)
            for room_id in self._last
            if room_id not in summaries
        ]
        self._last = {room_id: dict(s) for room_id, s in summaries.items()}
        return events

    def mark(self, room_id: str, summary: Mapping[str, Any]) -> dict[str, Any]:
        """A room listed by other means (a node announces a new room together with its join
        tokens): the next :meth:`diff` counts from this summary. Returns it (a copy)."""
        self._last[room_id] = dict(summary)
        return dict(summary)

    def listed(self) -> dict[str, dict[str, Any]]:
        """The summaries as last listed, by room id (a copy)."""
        return {room_id: dict(s) for room_id, s in self._last.items()}


__all__ = [
    "DashEvent",
    "ListingWatch",
    "NodeGone",
    "NodeJoined",
    "RoomClosed",
    "RoomListed",
    "decode",
    "encode",
    "listing",
    "to_json",
]
