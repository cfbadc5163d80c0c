"""Where each live room's session stands (schema v6), so that the room can be reopened.

A server restarted on its records, or a cluster node adopting the rooms of a node that died,
rebuilds each open room from what is here: the room's config and join tokens (hashes) were
recorded when it was created (server.records.rooms); its progress — trials started, the session
plan's position — is saved whenever it changes. A closed room is never reopened.
"""

from __future__ import annotations

import json
from typing import Any

from server.records import validation as v
from server.records.backend import upsert
from server.records.core import ROOM_COLUMNS, StoreCore, room_record
from server.records.model import OpenRoomRecord, RecordsError, TokenRecord


class ProgressRecords(StoreCore):
    def save_progress(
        self, room_id: str, trials_done: int, plan: dict[str, Any], now_s: float
    ) -> None:
        """Record where a room's session stands (replacing what was recorded before)."""
        done = v.as_int(trials_done, "trials_done")
        updated = v.as_real(now_s, "now_s")
        try:
            plan_json = json.dumps(plan, sort_keys=True, allow_nan=False)
        except (TypeError, ValueError) as e:
            raise RecordsError(f"a room's plan position must be plain JSON data: {e}") from e
        with self._tx(write=True) as c:
            p = c.placeholder
            if not c.execute(f"SELECT 1 FROM rooms WHERE id = {p}", (room_id,)).fetchone():
                raise RecordsError(f"unknown room {room_id!r}")
            upsert(
                c,
                "room_progress",
                "room_id",
                {"room_id": room_id, "trials_done": done, "plan": plan_json, "updated_s": updated},
            )

    def open_rooms(self, now_s: float, room_ids: list[str] | None = None) -> list[OpenRoomRecord]:
        """The rooms that are not closed and have saved progress (all, or those of
        ``room_ids``), oldest first, each with its tokens unexpired at ``now_s``."""
        with self._tx() as c:
            p = c.placeholder
            where = ""
            params: list[object] = []
            if room_ids is not None:
                if not room_ids:
                    return []
                where = f" AND r.id IN ({', '.join([p] * len(room_ids))})"
                params = list(room_ids)
            cols = ", ".join(f"r.{col.strip()}" for col in ROOM_COLUMNS.split(","))
            rows = c.execute(
                f"SELECT {cols}, g.trials_done, g.plan,"
                " (SELECT MAX(t.number) FROM trials t WHERE t.room_id = r.id)"
                " FROM rooms r JOIN room_progress g ON g.room_id = r.id"
                f" WHERE r.closed_s IS NULL{where} ORDER BY r.created_s, r.id",
                params,
            ).fetchall()
            out: list[OpenRoomRecord] = []
            for row in rows:
                room = room_record(row[:6])
                trials_done, plan_json, last_number = row[6:]
                tokens = {
                    h: TokenRecord(room.id, role, int(slot), float(expires))
                    for h, role, slot, expires in c.execute(
                        "SELECT token_hash, role, slot, expires_s FROM tokens"
                        f" WHERE room_id = {p} AND expires_s >= {p} ORDER BY token_hash",
                        (room.id, now_s),
                    )
                }
                done = max(int(trials_done), int(last_number or 0))
                out.append(OpenRoomRecord(room, done, json.loads(plan_json), tokens))
        return out
