"""The room registry: the live rooms of this server and their join tokens, in memory.

Tokens are persisted too (as hashes, by the records writer), but a hello is answered from here so
that a join never waits for the disk; the plain tokens of each room created here are kept so that
the dashboard can show its join links again. A room reopened after a restart, or adopted from a
dead cluster node (:meth:`RoomRegistry.reopen`), has its tokens' hashes only: the terminals and
pages that hold the tokens come back with them, but its join links cannot be shown again.
"""

from __future__ import annotations

import dataclasses
import secrets
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

from server import auth, room_views
from server.config import RoomConfig
from server.records import TokenRecord
from server.room import Room

#: After its room closes, a terminal's token still uploads that room's recordings for this long
#: (and never past its own expiry): an agent uploads a trial's EEG and sEMG a few seconds after
#: the trial's end (devices/agent/physio_link.py), and a therapist may close the room at once.
UPLOAD_GRACE_S = 600.0


@dataclass
class Tokens:
    terminals: list[str]
    patients: list[str]
    viewer: str


class RoomRegistry:
    def __init__(self) -> None:
        self.rooms: dict[str, Room] = {}
        #: token hash → its record, for live rooms.
        self.tokens: dict[str, TokenRecord] = {}
        #: The plain tokens of each live room.
        self.room_tokens: dict[str, Tokens] = {}
        #: token hash → its record, for closed rooms' terminals, until the upload grace ends.
        self.closed_uploads: dict[str, TokenRecord] = {}

    def create(
        self, config: RoomConfig, now_s: float, wall_s: float
    ) -> tuple[Room, Tokens, dict[str, TokenRecord]]:
        """A new live room opened at server time ``now_s``, its tokens (valid for the config's
        token lifetime from Unix time ``wall_s``) and their records by token hash."""
        room_id = secrets.token_hex(5)
        room = Room(room_id, config, now_s, link_seed=len(self.rooms) + 1)
        self.rooms[room_id] = room
        expires = wall_s + config.token_ttl_s
        tokens = Tokens(
            terminals=[auth.new_token() for _ in range(config.users)],
            patients=[auth.new_token() for _ in range(config.users)],
            viewer=auth.new_token(),
        )
        records: dict[str, TokenRecord] = {}
        for role, slot, tok in (
            *(("terminal", i, t) for i, t in enumerate(tokens.terminals)),
            *(("patient", i, t) for i, t in enumerate(tokens.patients)),
            ("viewer", -1, tokens.viewer),
        ):
            rec = TokenRecord(room_id, role, slot, expires)
            h = auth.token_hash(tok)
            self.tokens[h] = rec
            records[h] = rec
        self.room_tokens[room_id] = tokens
        return room, tokens, records

    def reopen(
        self,
        room_id: str,
        config: RoomConfig,
        now_s: float,
        trials_done: int,
        plan: Mapping[str, Any],
        tokens: Mapping[str, TokenRecord],
    ) -> Room:
        """A room rebuilt between trials from its saved state (``Room.reopened``), with its join
        tokens by hash. ValueError if the saved plan position does not fit its config."""
        room = Room.reopened(
            room_id, config, now_s, trials_done, plan, link_seed=len(self.rooms) + 1
        )
        self.rooms[room_id] = room
        for h, rec in tokens.items():
            if rec.room_id == room_id:
                self.tokens[h] = rec
        return room

    def get(self, room_id: str) -> Room | None:
        return self.rooms.get(room_id)

    def is_live(self, room: Room) -> bool:
        """False once the room was closed (or crashed) and forgotten."""
        return room.id in self.rooms

    def live(self) -> list[Room]:
        """The live rooms, oldest first (a copy: hooks may close rooms while it is walked)."""
        return list(self.rooms.values())

    def lookup(self, token: str, wall_s: float) -> TokenRecord | None:
        """The record of a live room's token, unless it expired before ``wall_s``."""
        rec = self.tokens.get(auth.token_hash(token))
        if rec is None or rec.expires_s < wall_s:
            return None
        return rec

    def join_tokens(self, room_id: str) -> Tokens | None:
        return self.room_tokens.get(room_id)

    def token_records(self, room_id: str) -> dict[str, TokenRecord]:
        return {h: rec for h, rec in self.tokens.items() if rec.room_id == room_id}

    def forget(self, room_id: str, closed_at_s: float | None = None) -> None:
        """The room is gone from this server: it and its tokens are gone from memory, except
        that, if it was closed at Unix time ``closed_at_s`` (None: it lives on elsewhere, e.g.
        another node took it over), its terminals' tokens still upload recordings for
        ``UPLOAD_GRACE_S``."""
        self.rooms.pop(room_id, None)
        self.room_tokens.pop(room_id, None)
        for h in [h for h, rec in self.tokens.items() if rec.room_id == room_id]:
            rec = self.tokens.pop(h)
            if closed_at_s is not None and rec.role == "terminal":
                until = min(rec.expires_s, closed_at_s + UPLOAD_GRACE_S)
                self.closed_uploads[h] = dataclasses.replace(rec, expires_s=until)
        if closed_at_s is not None:
            self._drop_ended_graces(closed_at_s)

    def lookup_closed_upload(self, token: str, wall_s: float) -> TokenRecord | None:
        """The record of a closed room's terminal token at Unix time ``wall_s`` while it may
        still upload (None: unknown, or its grace is over)."""
        self._drop_ended_graces(wall_s)
        return self.closed_uploads.get(auth.token_hash(token))

    def _drop_ended_graces(self, wall_s: float) -> None:
        for h in [h for h, rec in self.closed_uploads.items() if rec.expires_s < wall_s]:
            del self.closed_uploads[h]

    def summaries(self) -> dict[str, dict[str, Any]]:
        """Each live room's entry in the dashboards' room list (room_views.summary), by id."""
        return {room.id: room_views.summary(room) for room in self.rooms.values()}
