"""The physiological recordings of a trial (schema v10, issue 18): one XDF file per (trial,
slot) that the terminal's agent recorded from its LSL amplifier streams (EEG, sEMG) and uploaded
after the trial, with what it could not record.

The file itself lives under the server's data directory (server.physio_files writes it); the
records keep where (``path``, relative to the data directory), its SHA-256 and size, a summary of
its streams, and the agent's own account of the streams it was asked for but did not find
(``missing``) and of the samples it lost (``dropped``). A second upload for the same (trial,
slot) replaces the row: an agent retrying an upload whose answer it never got does no harm.
"""

from __future__ import annotations

import json
import re
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

from server.records import log_block
from server.records import validation as v
from server.records.backend import upsert
from server.records.core import StoreCore
from server.records.model import RecordsError, TrialRecord

_SHA256_RE = re.compile(r"[0-9a-f]{64}")
#: Stream names in ``missing`` / ``dropped`` and a stream's name and type: LSL's own are short.
MAX_STREAM_NAME_CHARS = 128
#: At most this many streams per file, missing names and dropped entries: an amplifier or two.
MAX_STREAMS = 64


@dataclass(frozen=True)
class PhysioRecording:
    """One row of ``physio_recordings``. ``path`` and ``sha256`` are "" (and ``bytes`` 0) when
    the agent recorded no stream at all: the row then says only what was missing."""

    trial_id: int
    slot: int
    path: str
    sha256: str
    bytes: int
    uploaded_s: float
    #: Per stream: name, type, channels (labels), nominal_srate, samples, first_s, last_s
    #: (server clock), synthetic.
    streams: list[dict[str, Any]] = field(default_factory=list)
    missing: list[str] = field(default_factory=list)
    dropped: dict[str, int] = field(default_factory=dict)

    def to_json(self) -> dict[str, Any]:
        return {
            "trial_id": self.trial_id,
            "slot": self.slot,
            "path": self.path,
            "sha256": self.sha256,
            "bytes": self.bytes,
            "uploaded_s": self.uploaded_s,
            "streams": self.streams,
            "missing": self.missing,
            "dropped": self.dropped,
        }


def stream_names(values: object, what: str) -> list[str]:
    """A list of stream names (RecordsError naming ``what`` otherwise)."""
    if not isinstance(values, list) or len(values) > MAX_STREAMS:
        raise RecordsError(f"{what} must be a list of at most {MAX_STREAMS} stream names")
    return [v.as_text(n, f"a name in {what}", MAX_STREAM_NAME_CHARS) for n in values]


def dropped_counts(values: object) -> dict[str, int]:
    """``{stream name: samples lost}`` with counts ≥ 0 (RecordsError otherwise)."""
    if not isinstance(values, Mapping) or len(values) > MAX_STREAMS:
        raise RecordsError(f"dropped must be an object of at most {MAX_STREAMS} stream names")
    out: dict[str, int] = {}
    for name, n in values.items():
        key = v.as_text(name, "a stream name in dropped", MAX_STREAM_NAME_CHARS)
        count = v.as_int(n, f"dropped[{key!r}]")
        if count < 0:
            raise RecordsError(f"dropped[{key!r}] must be ≥ 0, got {count}")
        out[key] = count
    return out


_COLUMNS = "trial_id, slot, path, sha256, bytes, uploaded_s, streams, missing, dropped"


def _recording(row: Sequence[Any]) -> PhysioRecording:
    trial_id, slot, path, sha, size, uploaded, streams, missing, dropped = row
    return PhysioRecording(
        int(trial_id),
        int(slot),
        str(path),
        str(sha),
        int(size),
        float(uploaded),
        json.loads(streams),
        json.loads(missing),
        json.loads(dropped),
    )


class PhysioRecords(StoreCore):
    def set_physio_recording(self, rec: PhysioRecording) -> None:
        """Record (or replace) the recording of ``rec.slot`` in ``rec.trial_id``."""
        slot = v.as_int(rec.slot, "slot")
        if rec.sha256 and not _SHA256_RE.fullmatch(rec.sha256):
            raise RecordsError("sha256 must be a SHA-256 hex digest")
        if bool(rec.path) != bool(rec.sha256):
            raise RecordsError("a recording has both its path and its sha256, or neither")
        size = v.as_int(rec.bytes, "bytes")
        if size < 0:
            raise RecordsError(f"bytes must be ≥ 0, got {size}")
        missing = stream_names(rec.missing, "missing")
        dropped = dropped_counts(rec.dropped)
        if not isinstance(rec.streams, list) or len(rec.streams) > MAX_STREAMS:
            raise RecordsError(f"streams must be a list of at most {MAX_STREAMS}")
        with self._tx(write=True) as c:
            users = self._trial_users(c, rec.trial_id)
            if not 0 <= slot < users:
                raise RecordsError(f"trial {rec.trial_id} has slots 0–{users - 1}, not {slot}")
            upsert(
                c,
                "physio_recordings",
                "trial_id, slot",
                {
                    "trial_id": rec.trial_id,
                    "slot": slot,
                    "path": v.as_text(rec.path, "path", 512, empty_ok=True),
                    "sha256": rec.sha256,
                    "bytes": size,
                    "uploaded_s": v.as_real(rec.uploaded_s, "uploaded_s"),
                    "streams": json.dumps(rec.streams, sort_keys=True, allow_nan=False),
                    "missing": json.dumps(missing),
                    "dropped": json.dumps(dropped, sort_keys=True),
                },
            )

    def physio_recordings(self, trial_id: int) -> list[PhysioRecording]:
        """The trial's recordings by slot (RecordsError for an unknown trial)."""
        with self._tx() as c:
            self._trial_users(c, trial_id)
            rows = c.execute(
                f"SELECT {_COLUMNS} FROM physio_recordings WHERE trial_id = {c.placeholder}"
                " ORDER BY slot",
                (trial_id,),
            ).fetchall()
        return [_recording(r) for r in rows]

    def patient_physio(self, code: str) -> list[PhysioRecording]:
        """Every recording of every trial the patient sat in (all the trial's slots: a pair's
        coherence needs the partner's too), by trial and slot."""
        with self._tx() as c:
            p = c.placeholder
            patient = self._patient(c, code)
            if patient is None:
                raise RecordsError(f"unknown patient code {code!r}")
            rows = c.execute(
                f"SELECT {_COLUMNS} FROM physio_recordings WHERE trial_id IN"
                f" (SELECT trial_id FROM trial_patients WHERE patient_id = {p})"
                " ORDER BY trial_id, slot",
                (patient.id,),
            ).fetchall()
        return [_recording(r) for r in rows]

    def patient_physio_paths(self, code: str) -> list[str]:
        """The files of the patient's own slots' recordings (what erasing them removes)."""
        with self._tx() as c:
            p = c.placeholder
            patient = self._patient(c, code)
            if patient is None:
                raise RecordsError(f"unknown patient code {code!r}")
            rows = c.execute(
                "SELECT r.path FROM physio_recordings r JOIN trial_patients tp"
                " ON tp.trial_id = r.trial_id AND tp.slot = r.slot"
                f" WHERE tp.patient_id = {p} AND r.path != ''",
                (patient.id,),
            ).fetchall()
        return [str(r[0]) for r in rows]

    def trial_by_number(self, room_id: str, number: int) -> TrialRecord | None:
        """The room's trial of that number (the wire protocol's ``start.trial``); the latest
        if the records hold more than one."""
        with self._tx() as c:
            p = c.placeholder
            found = self._trials(c, f" WHERE room_id = {p} AND number = {p}", [room_id, number])
        return found[-1] if found else None

    def trial_t0_s(self, trial_id: int) -> float | None:
        """The trial's game start ``t0`` on the server clock, as its log says: every log row
        holds its server time ``t_s`` and its game time ``game_t_s = t_s − t0``. None if the
        trial logged no state (RecordsError for an unknown trial)."""
        with self._tx() as c:
            p = c.placeholder
            self._trial_users(c, trial_id)
            row = c.execute(
                f"SELECT t_s, game_t_s FROM trial_log WHERE trial_id = {p} ORDER BY id LIMIT 1",
                (trial_id,),
            ).fetchone()
            if row is None:
                block = c.execute(
                    f"SELECT data FROM trial_log_blocks WHERE trial_id = {p} ORDER BY id LIMIT 1",
                    (trial_id,),
                ).fetchone()
                if block is None:
                    return None
                first = log_block.decode(bytes(block[0])[: log_block.ROW_BYTES])[0]
                row = (first.t_s, first.game_t_s)
        return float(row[0]) - float(row[1])
