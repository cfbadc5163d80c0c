"""The paper's post-phase questionnaire (schema v2): four items, 1–5 each."""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

from server.records import validation as v
from server.records.backend import marks
from server.records.core import StoreCore
from server.records.model import QUESTIONNAIRE_ITEMS, RecordsConflict, RecordsError

#: Asked after every phase; the cooperation items are not asked after a solo phase.
REQUIRED_ITEMS: tuple[str, ...] = ("engagement", "haptic_realism")


class QuestionnaireRecords(StoreCore):
    def add_questionnaire(
        self,
        room_id: str,
        phase: str,
        slot: int,
        answers: Mapping[str, int | None],
        now_s: float,
    ) -> dict[str, Any]:
        """Store a patient's answers after ``phase``, with the latest trial of that phase in the
        room and the patient who sat in ``slot`` then. Engagement and haptic realism are required;
        the cooperation items may be None (not asked after a solo phase).

        One answer per (room, phase, slot): a plan's phase names are distinct, so the phase's
        name in its room is the phase instance. A phase the room has run no trial of is refused
        (RecordsError), and so is a second answer (RecordsConflict); nothing is stored then."""
        slot_i = v.as_int(slot, "slot")
        phase_t = v.as_text(phase, "phase", v.MAX_ID_CHARS)
        unknown = sorted(set(answers) - set(QUESTIONNAIRE_ITEMS))
        if unknown:
            raise RecordsError(f"unknown questionnaire item(s) {unknown}")
        values: list[int | None] = []
        for item in QUESTIONNAIRE_ITEMS:
            answer = answers.get(item)
            if answer is None and item not in REQUIRED_ITEMS:
                values.append(None)
                continue
            if type(answer) is not int or not 1 <= answer <= 5:
                raise RecordsError(f"{item} must be an integer from 1 to 5, got {answer!r}")
            values.append(answer)
        with self._tx(write=True) as c:
            p = c.placeholder
            if c.execute(f"SELECT 1 FROM rooms WHERE id = {p}", (room_id,)).fetchone() is None:
                raise RecordsError(f"unknown room {room_id!r}")
            trial = c.execute(
                f"SELECT id FROM trials WHERE room_id = {p} AND phase = {p}"
                " ORDER BY started_s DESC, id DESC LIMIT 1",
                (room_id, phase_t),
            ).fetchone()
            if trial is None:
                raise RecordsError(
                    f"room {room_id!r} has run no trial of a phase {phase_t!r}: "
                    "answers are taken only after a phase the room ran"
                )
            trial_id = int(trial[0])
            dup = c.execute(
                f"SELECT 1 FROM questionnaires WHERE room_id = {p} AND phase = {p} AND slot = {p}",
                (room_id, phase_t, slot_i),
            ).fetchone()
            if dup is not None:
                raise RecordsConflict(
                    f"slot {slot_i} has already answered the {phase_t} questionnaire "
                    "of this room; the first answer is kept"
                )
            seat = c.execute(
                f"SELECT patient_id FROM trial_patients WHERE trial_id = {p} AND slot = {p}",
                (trial_id, slot_i),
            ).fetchone()
            patient_id = int(seat[0]) if seat else None
            created_s = v.as_real(now_s, "now_s")
            c.execute(
                "INSERT INTO questionnaires (room_id, trial_id, phase, slot, patient_id, "
                + ", ".join(QUESTIONNAIRE_ITEMS)
                + f", created_s) VALUES ({marks(c, 10)})",
                (room_id, trial_id, phase_t, slot_i, patient_id, *values, created_s),
            )
        return {
            "room_id": room_id,
            "trial_id": trial_id,
            "phase": phase_t,
            "slot": slot_i,
            **dict(zip(QUESTIONNAIRE_ITEMS, values, strict=True)),
        }

    def questionnaires(
        self, room_id: str | None = None, patient: str | None = None
    ) -> list[dict[str, Any]]:
        """Stored answers, oldest first, filtered by room and/or patient code."""
        cols = ", ".join(f"q.{k}" for k in QUESTIONNAIRE_ITEMS)
        with self._tx() as c:
            p = c.placeholder
            clause, params = [], []
            if room_id is not None:
                clause.append(f"q.room_id = {p}")
                params.append(room_id)
            if patient is not None:
                clause.append(f"p.code = {p}")
                params.append(patient)
            where = (" WHERE " + " AND ".join(clause)) if clause else ""
            rows = c.execute(
                f"SELECT q.room_id, q.trial_id, q.phase, q.slot, p.code, {cols}, q.created_s"
                f" FROM questionnaires q LEFT JOIN patients p ON p.id = q.patient_id{where}"
                " ORDER BY q.created_s, q.id",
                params,
            ).fetchall()
        keys = (
            "room_id",
            "trial_id",
            "phase",
            "slot",
            "patient",
            *QUESTIONNAIRE_ITEMS,
            "created_s",
        )
        return [dict(zip(keys, row, strict=True)) for row in rows]
