"""The records as the HTTP API asks for them: each query runs on the records writer's DB thread
(after every write handed to it before), and the handler awaits its answer.

Session and join tokens are hashed here, so a plain token never reaches the records.
"""

from __future__ import annotations

import time
from collections.abc import Mapping
from typing import Any

from server import auth
from server.records import Patient, RoomRecord, Therapist, TrialRecord
from server.records_writer import RecordsWriter


class RecordQueries:
    """Mixed into the hub: ``self.writer`` is its records writer."""

    writer: RecordsWriter

    # -- therapists and their sessions -----------------------------------------------------------

    async def session(self, token: str) -> Therapist | None:
        """The therapist logged in with this session token (None: unknown or expired)."""
        w = self.writer
        return await w.call(w.store.session, auth.token_hash(token), time.time())

    async def therapist_named(self, username: str) -> Therapist | None:
        w = self.writer
        return await w.call(w.store.therapist, username)

    async def verify_password(self, password: str, stored_hash: str) -> bool:
        """scrypt is slow on purpose: it runs on the DB thread, never on the event loop."""
        return await self.writer.call(auth.verify_password, password, stored_hash)

    async def add_session(self, token: str, therapist_id: int, expires_s: float) -> None:
        w = self.writer
        await w.call(w.store.add_session, auth.token_hash(token), therapist_id, expires_s)

    async def delete_session(self, token: str) -> None:
        w = self.writer
        await w.call(w.store.delete_session, auth.token_hash(token))

    # -- patients --------------------------------------------------------------------------------

    async def patient(self, code: str) -> Patient | None:
        w = self.writer
        return await w.call(w.store.patient, code)

    async def list_patients(self) -> list[Patient]:
        w = self.writer
        return await w.call(w.store.list_patients)

    async def add_patient(self, code: str, therapist_id: int | None, notes: str) -> Patient:
        """A new patient, created now; ``RecordsError`` if the code or notes are not valid."""
        w = self.writer
        return await w.call(w.store.add_patient, code, therapist_id, notes, time.time())

    async def update_patient(self, code: str, notes: str) -> Patient:
        w = self.writer
        return await w.call(w.store.update_patient, code, notes)

    async def patient_csv(
        self, code: str, physio: Mapping[tuple[int, int], Mapping[str, object]] | None = None
    ) -> str:
        """The patient's trials as CSV; ``physio``: the physiological analysis cells by
        (trial id, slot) (server.api_physio computes them from the recordings' files)."""
        w = self.writer
        return await w.call(w.store.patient_csv, code, physio)

    # -- rooms and trials ------------------------------------------------------------------------

    async def recorded_rooms(self) -> list[RoomRecord]:
        """Every room in the records, closed ones included, newest first."""
        w = self.writer
        return await w.call(w.store.list_rooms, True)

    async def room_record(self, room_id: str) -> RoomRecord | None:
        w = self.writer
        return await w.call(w.store.room, room_id)

    async def list_trials(
        self, room_id: str | None = None, patient: str | None = None
    ) -> list[TrialRecord]:
        w = self.writer
        return await w.call(w.store.list_trials, room_id, patient)

    async def trial(self, trial_id: int) -> TrialRecord | None:
        w = self.writer
        return await w.call(w.store.trial, trial_id)

    async def trial_metrics(self, trial_id: int) -> dict[str, Any]:
        w = self.writer
        return await w.call(w.store.trial_metrics, trial_id)

    async def trial_csv(self, trial_id: int) -> str:
        w = self.writer
        return await w.call(w.store.trial_csv, trial_id)

    # -- questionnaires --------------------------------------------------------------------------

    async def questionnaires(
        self, room_id: str | None = None, patient: str | None = None
    ) -> list[dict[str, Any]]:
        w = self.writer
        return await w.call(w.store.questionnaires, room_id, patient)

    async def add_questionnaire(
        self, room_id: str, phase: str, slot: int, answers: Mapping[str, Any]
    ) -> dict[str, Any]:
        """Store a patient's answers now; ``RecordsError`` if they are not valid."""
        w = self.writer
        return await w.call(w.store.add_questionnaire, room_id, phase, slot, answers, time.time())
