"""Removing personal data: erasing one patient, and the retention of the 100 Hz logs.

Erasure (a patient's right to it): everything recorded of the patient goes, in one transaction —

* a trial they played alone (one user): the whole trial (its log, frames, metrics, devices,
  physiological recordings);
* a trial they shared: their slot's part only — its rows of the 100 Hz log (blocks are rewritten
  without them), its per-user metrics, its hardware row, its physiological recording's row
  (schema v10; the records do not know the data directory: the API's and the command's erase
  remove the file too, server.physio_files), its seat. The partners' rows, the room's
  metrics and the shared box's frames stay: they are the other patients' records (and the box
  is the room's, not one arm's);
* their questionnaire answers; their code in the configs of the rooms they were seated in;
* whom they were shared with (schema version 8), and the patient row itself.

The audit log keeps its entries (who erased whom, by pseudonymous code): that is what it is for.

Retention: the 100 Hz logs and the referee's frames of trials that ended before a date are
removed, and their per-trial metrics kept — what a clinic's protocol usually asks after a study's
analysis window (``haptinet records purge-logs --older-than DAYS``).
"""

from __future__ import annotations

import json
from dataclasses import dataclass

from server.records import log_block
from server.records.backend import Tx
from server.records.core import StoreCore
from server.records.model import RecordsError


@dataclass(frozen=True)
class Erased:
    """What erasing one patient removed."""

    code: str
    trials_deleted: int
    slots_removed: int
    log_rows_removed: int
    questionnaires_removed: int
    rooms_updated: int

    def said(self) -> str:
        """What was removed, in one sentence: the command prints it, the audit entry keeps it."""
        return (
            f"{self.trials_deleted} trials deleted, {self.slots_removed} shared trials' slots "
            f"removed, {self.log_rows_removed} log rows, {self.questionnaires_removed} answers, "
            f"{self.rooms_updated} room configs"
        )


_WHOLE_TRIAL_TABLES = (
    "trial_log",
    "trial_log_blocks",
    "trial_frames",
    "metrics",
    "trial_devices",
    "physio_recordings",
    "trial_patients",
    "questionnaires",
)


class ErasureRecords(StoreCore):
    def erase_patient(self, code: str) -> Erased:
        """Erase every record of patient ``code`` (the module's docstring); RecordsError if
        there is no such patient."""
        with self._tx(write=True) as c:
            p = c.placeholder
            patient = self._patient(c, code)
            if patient is None:
                raise RecordsError(f"unknown patient code {code!r}")
            seats = c.execute(
                "SELECT tp.trial_id, tp.slot, t.users FROM trial_patients tp"
                f" JOIN trials t ON t.id = tp.trial_id WHERE tp.patient_id = {p}",
                (patient.id,),
            ).fetchall()
            deleted = removed_slots = rows = 0
            for trial_id, slot, users in seats:
                if int(users) == 1:
                    rows += self._log_rows(c, trial_id, None)
                    for table in _WHOLE_TRIAL_TABLES:
                        c.execute(f"DELETE FROM {table} WHERE trial_id = {p}", (trial_id,))
                    c.execute(f"DELETE FROM trials WHERE id = {p}", (trial_id,))
                    deleted += 1
                    continue
                rows += self._log_rows(c, trial_id, int(slot))
                for table in (
                    "trial_log",
                    "metrics",
                    "trial_devices",
                    "physio_recordings",
                    "trial_patients",
                ):
                    c.execute(
                        f"DELETE FROM {table} WHERE trial_id = {p} AND slot = {p}",
                        (trial_id, slot),
                    )
                removed_slots += 1
            answers = c.execute(
                f"DELETE FROM questionnaires WHERE patient_id = {p}", (patient.id,)
            ).rowcount
            rooms = 0
            for room_id, config_json in c.execute("SELECT id, config FROM rooms").fetchall():
                config = json.loads(config_json)
                seated = config.get("patients")
                if isinstance(seated, list) and code in seated:
                    config["patients"] = [None if x == code else x for x in seated]
                    c.execute(
                        f"UPDATE rooms SET config = {p} WHERE id = {p}",
                        (json.dumps(config, sort_keys=True), room_id),
                    )
                    rooms += 1
            c.execute(f"DELETE FROM patient_shares WHERE patient_id = {p}", (patient.id,))
            c.execute(f"DELETE FROM patients WHERE id = {p}", (patient.id,))
        return Erased(code, deleted, removed_slots, rows, max(0, answers), rooms)

    @staticmethod
    def _log_rows(c: Tx, trial_id: int, slot: int | None) -> int:
        """Remove ``slot``'s rows from the trial's log blocks (None: count them all, the caller
        deletes the blocks); how many of its rows there were, blocks and legacy rows."""
        p = c.placeholder
        n = 0
        blocks = c.execute(
            f"SELECT id, data FROM trial_log_blocks WHERE trial_id = {p}", (trial_id,)
        ).fetchall()
        for block_id, data in blocks:
            rows = log_block.as_array(bytes(data))
            if slot is None:
                n += rows.shape[0]
                continue
            keep = rows[rows[:, log_block.FIELDS.index("slot")] != slot]
            gone = rows.shape[0] - keep.shape[0]
            if not gone:
                continue
            n += gone
            if keep.shape[0] == 0:
                c.execute(f"DELETE FROM trial_log_blocks WHERE id = {p}", (block_id,))
            else:
                c.execute(
                    f"UPDATE trial_log_blocks SET n_rows = {p}, data = {p} WHERE id = {p}",
                    (int(keep.shape[0]), keep.astype("<f8").tobytes(), block_id),
                )
        where = f"trial_id = {p}" + ("" if slot is None else f" AND slot = {p}")
        args = (trial_id,) if slot is None else (trial_id, slot)
        n += int(c.execute(f"SELECT COUNT(*) FROM trial_log WHERE {where}", args).fetchone()[0])
        return n

    def purge_logs(self, ended_before_s: float) -> tuple[int, int]:
        """Remove the 100 Hz logs and frames of the trials that ended before ``ended_before_s``
        (Unix time), keeping their metrics: (trials purged, log rows removed)."""
        with self._tx(write=True) as c:
            p = c.placeholder
            ids = [
                int(r[0])
                for r in c.execute(
                    f"SELECT id FROM trials WHERE ended_s IS NOT NULL AND ended_s < {p}",
                    (ended_before_s,),
                ).fetchall()
            ]
            trials = rows = 0
            for trial_id in ids:
                n = self._log_rows(c, trial_id, None)
                frames = c.execute(
                    f"SELECT COUNT(*) FROM trial_frames WHERE trial_id = {p}", (trial_id,)
                ).fetchone()[0]
                if n == 0 and int(frames) == 0:
                    continue
                for table in ("trial_log", "trial_log_blocks", "trial_frames"):
                    c.execute(f"DELETE FROM {table} WHERE trial_id = {p}", (trial_id,))
                trials += 1
                rows += n
        return trials, rows
