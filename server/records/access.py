"""Who may read which room and patient: their owner (the therapist who created them), the
therapists they are shared with (schema version 8), and every administrator.

The rule itself is server.access's; this is what it reads. A room's or patient's *readers* are
the ids of the therapists who may read it besides the administrators: its owner (if the account
still exists) and those it is shared with.
"""

from __future__ import annotations

from server.records.backend import Tx, marks
from server.records.core import StoreCore
from server.records.model import RecordsError


class AccessRecords(StoreCore):
    def room_readers(self, room_id: str) -> frozenset[int] | None:
        """The room's readers (None: no such room)."""
        with self._tx() as c:
            p = c.placeholder
            row = c.execute(f"SELECT therapist_id FROM rooms WHERE id = {p}", (room_id,)).fetchone()
            if row is None:
                return None
            shared = c.execute(
                f"SELECT therapist_id FROM room_shares WHERE room_id = {p}", (room_id,)
            ).fetchall()
        return frozenset(_ids([row[0], *(r[0] for r in shared)]))

    def patient_readers(self, code: str) -> frozenset[int] | None:
        """The patient's readers (None: no such patient)."""
        with self._tx() as c:
            p = c.placeholder
            row = c.execute(
                f"SELECT id, therapist_id FROM patients WHERE code = {p}", (code,)
            ).fetchone()
            if row is None:
                return None
            shared = c.execute(
                f"SELECT therapist_id FROM patient_shares WHERE patient_id = {p}", (row[0],)
            ).fetchall()
        return frozenset(_ids([row[1], *(r[0] for r in shared)]))

    def readable_rooms(self, therapist_id: int) -> frozenset[str]:
        """The ids of the rooms a therapist owns or has been shared, closed ones included."""
        with self._tx() as c:
            p = c.placeholder
            rows = c.execute(
                f"SELECT id FROM rooms WHERE therapist_id = {p}"
                f" UNION SELECT room_id FROM room_shares WHERE therapist_id = {p}",
                (therapist_id, therapist_id),
            ).fetchall()
        return frozenset(str(r[0]) for r in rows)

    def readable_patients(self, therapist_id: int) -> frozenset[str]:
        """The codes of the patients a therapist owns or has been shared."""
        with self._tx() as c:
            p = c.placeholder
            rows = c.execute(
                f"SELECT code FROM patients WHERE therapist_id = {p} UNION"
                " SELECT pa.code FROM patient_shares s JOIN patients pa ON pa.id = s.patient_id"
                f" WHERE s.therapist_id = {p}",
                (therapist_id, therapist_id),
            ).fetchall()
        return frozenset(str(r[0]) for r in rows)

    def share_room(self, room_id: str, username: str) -> frozenset[int]:
        """Share a room with the therapist ``username``; the room's readers afterwards."""
        with self._tx(write=True) as c:
            p = c.placeholder
            if not c.execute(f"SELECT 1 FROM rooms WHERE id = {p}", (room_id,)).fetchone():
                raise RecordsError(f"unknown room {room_id!r}")
            who = _therapist_id(c, username)
            if not c.execute(
                f"SELECT 1 FROM room_shares WHERE room_id = {p} AND therapist_id = {p}",
                (room_id, who),
            ).fetchone():
                c.execute(
                    f"INSERT INTO room_shares (room_id, therapist_id) VALUES ({marks(c, 2)})",
                    (room_id, who),
                )
        readers = self.room_readers(room_id)
        assert readers is not None
        return readers

    def share_patient(self, code: str, username: str) -> frozenset[int]:
        """Share a patient with the therapist ``username``; the patient's readers afterwards."""
        with self._tx(write=True) as c:
            p = c.placeholder
            row = c.execute(f"SELECT id FROM patients WHERE code = {p}", (code,)).fetchone()
            if row is None:
                raise RecordsError(f"unknown patient code {code!r}")
            who = _therapist_id(c, username)
            if not c.execute(
                f"SELECT 1 FROM patient_shares WHERE patient_id = {p} AND therapist_id = {p}",
                (row[0], who),
            ).fetchone():
                c.execute(
                    f"INSERT INTO patient_shares (patient_id, therapist_id) VALUES ({marks(c, 2)})",
                    (row[0], who),
                )
        readers = self.patient_readers(code)
        assert readers is not None
        return readers


def _therapist_id(c: Tx, username: str) -> int:
    row = c.execute(
        f"SELECT id FROM therapists WHERE username = {c.placeholder}", (username,)
    ).fetchone()
    if row is None:
        raise RecordsError(f"unknown therapist {username!r}")
    return int(row[0])


def _ids(values: list[object]) -> list[int]:
    return [int(v) for v in values if isinstance(v, int)]
