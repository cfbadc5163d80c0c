"""Rooms (with their config) and their join tokens (hashes only)."""

from __future__ import annotations

import json
from typing import Any

from server.records import validation as v
from server.records.backend import marks
from server.records.core import ROOM_COLUMNS, StoreCore, room_record
from server.records.model import RecordsError, RoomRecord


class RoomRecords(StoreCore):
    def add_room(
        self,
        room_id: str,
        name: str,
        config: dict[str, Any],
        therapist_id: int | None,
        now_s: float,
    ) -> RoomRecord:
        v.as_text(room_id, "room id", v.MAX_ID_CHARS)
        v.as_text(name, "room name", v.MAX_ID_CHARS, empty_ok=True)
        if not isinstance(config, dict):
            raise RecordsError(f"room config must be a dict, got {type(config).__name__}")
        try:
            # allow_nan=False: NaN/Infinity are not JSON, and the browser could not parse them.
            config_json = json.dumps(config, sort_keys=True, allow_nan=False)
        except (TypeError, ValueError) as e:
            raise RecordsError(f"room config must be plain JSON data: {e}") from e
        created_s = v.as_real(now_s, "now_s")
        with self._tx(write=True) as c:
            p = c.placeholder
            if c.execute(f"SELECT 1 FROM rooms WHERE id = {p}", (room_id,)).fetchone():
                raise RecordsError(f"room {room_id!r} already exists")
            self._check_therapist(c, therapist_id)
            c.execute(
                "INSERT INTO rooms (id, name, config, therapist_id, created_s, closed_s)"
                f" VALUES ({marks(c, 5)}, NULL)",
                (room_id, name, config_json, therapist_id, created_s),
            )
        # Decoded again so the caller gets exactly what a later room() returns (e.g. tuples as
        # lists), not an alias of its own mutable dict.
        return RoomRecord(room_id, name, json.loads(config_json), therapist_id, created_s, None)

    def room(self, room_id: str) -> RoomRecord | None:
        with self._tx() as c:
            row = c.execute(
                f"SELECT {ROOM_COLUMNS} FROM rooms WHERE id = {c.placeholder}", (room_id,)
            ).fetchone()
        return None if row is None else room_record(row)

    def list_rooms(self, include_closed: bool = True) -> list[RoomRecord]:
        """Rooms, newest first (ties: the later added first)."""
        where = "" if include_closed else " WHERE closed_s IS NULL"
        with self._tx() as c:
            rows = c.execute(
                f"SELECT {ROOM_COLUMNS} FROM rooms{where}"
                f" ORDER BY created_s DESC, {c.insertion_order} DESC"
            ).fetchall()
        return [room_record(row) for row in rows]

    def close_room(self, room_id: str, now_s: float) -> None:
        """Mark a room closed (the first close time is kept) and revoke its join tokens."""
        closed_s = v.as_real(now_s, "now_s")
        with self._tx(write=True) as c:
            p = c.placeholder
            if not c.execute(f"SELECT 1 FROM rooms WHERE id = {p}", (room_id,)).fetchone():
                raise RecordsError(f"unknown room {room_id!r}")
            c.execute(
                f"UPDATE rooms SET closed_s = {p} WHERE id = {p} AND closed_s IS NULL",
                (closed_s, room_id),
            )
            # A closed room admits nobody: its join tokens go with it.
            c.execute(f"DELETE FROM tokens WHERE room_id = {p}", (room_id,))

    def add_token(
        self, token_hash: str, room_id: str, role: str, slot: int, expires_s: float
    ) -> None:
        v.token_hash(token_hash)
        v.as_text(role, "token role", v.MAX_ID_CHARS)
        slot_i = v.as_int(slot, "token slot")
        expires = v.as_real(expires_s, "expires_s")
        with self._tx(write=True) as c:
            p = c.placeholder
            row = c.execute(f"SELECT closed_s FROM rooms WHERE id = {p}", (room_id,)).fetchone()
            if row is None:
                raise RecordsError(f"unknown room {room_id!r}")
            if row[0] is not None:
                raise RecordsError(f"room {room_id!r} is closed; it takes no new tokens")
            if c.execute(f"SELECT 1 FROM tokens WHERE token_hash = {p}", (token_hash,)).fetchone():
                raise RecordsError("a join token with this hash already exists")
            c.execute(
                "INSERT INTO tokens (token_hash, room_id, role, slot, expires_s)"
                f" VALUES ({marks(c, 5)})",
                (token_hash, room_id, role, slot_i, expires),
            )
