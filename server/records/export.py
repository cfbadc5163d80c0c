"""CSV export: a trial's 100 Hz log, and every trial a patient sat in with its metrics.

Floats are written by repr(), so float(cell) gives the stored value back bit for bit; the bytes
are the same whichever backend holds the records.
"""

from __future__ import annotations

import csv
import io
import json
from collections.abc import Mapping, Sequence
from typing import Any

from server.records.backend import Tx
from server.records.core import StoreCore
from server.records.devices import DEVICE_CSV_COLUMNS, device_cells
from server.records.model import MOVEMENT_METRICS, QUESTIONNAIRE_ITEMS, RecordsError, TrialDevice
from server.records.trials import log_rows

TRIAL_CSV_COLUMNS: tuple[str, ...] = (
    "trial_id",
    "slot",
    "patient",
    "seq",
    "t_s",
    "game_t_s",
    "rx_s",
    "x_m",
    "v_m_s",
    "box_x_m",
    "box_v_m_s",
    "force_n",
    "flags",
    *DEVICE_CSV_COLUMNS,
)
PATIENT_CSV_TRIAL_COLUMNS: tuple[str, ...] = (
    "trial_id",
    "room_id",
    "number",
    "started_s",
    "condition",
    "resistance_n",
    "predictor",
    "latency_profile",
    "users",
    "seconds",
    "status",
    "slot",
    "phase",
    # Schema v9: the haptic channel ("gain" | "passivity") and the deadband (1 on, 0 off).
    "channel",
    "deadband",
    *DEVICE_CSV_COLUMNS,
)
#: Where a patient_csv query row has the slot (its cells are PATIENT_CSV_TRIAL_COLUMNS' first).
_SLOT = PATIENT_CSV_TRIAL_COLUMNS.index("slot")
# Always present, in this order, so analysis scripts can rely on them; other metrics follow sorted.
PATIENT_CSV_KNOWN_METRICS: tuple[str, ...] = (
    "room_score",
    "room_caught",
    "room_dropped",
    "room_tracking_mae_cm",
    "room_resultant_force_n",
    "user_applied_force_n",
    "user_normalised_effort",
    # The slot's movement quality (schema v4): empty for trials recorded before it.
    *(f"user_{name}" for name in MOVEMENT_METRICS),
)
#: The physiological results of the slot (schema v10), last in each patient CSV row, blank when
#: the slot has no recording: the file's SHA-256, the streams the agent could not find and the
#: samples it lost (``name=n``, ``;``-separated), whether the signals were synthetic (1/0), the
#: engagement index's mean over 3–13 s at F3, F4 and their average, and the 1–3 Hz sEMG
#: coherence with each partner (mean over the muscles): over all of them (``coherence_1_3``)
#: and per pair (``coherence_1_3_pairs``: ``a-b=value;…``). The analysis columns are what the
#: caller computed from the files (server.physio_files, ``PHYSIO_RESULT_COLUMNS``).
PHYSIO_RESULT_COLUMNS: tuple[str, ...] = (
    "physio_synthetic",
    "ei_3_13_F3",
    "ei_3_13_F4",
    "ei_3_13_F3_F4",
    "coherence_1_3",
    "coherence_1_3_pairs",
)
PHYSIO_CSV_COLUMNS: tuple[str, ...] = (
    "physio_sha256",
    "physio_missing",
    "physio_dropped",
    *PHYSIO_RESULT_COLUMNS,
)


def fmt(value: object) -> str:
    """A CSV cell: floats by repr() so float(cell) gives the stored value back bit for bit."""
    if value is None:
        return ""
    if isinstance(value, float):
        return repr(value)
    return str(value)


class ExportRecords(StoreCore):
    def trial_csv(self, trial_id: int) -> str:
        """The trial's 100 Hz log as CSV (columns TRIAL_CSV_COLUMNS), in insertion order."""
        with self._tx() as c:
            record = self._require_trial(c, trial_id)
            rows = log_rows(c, trial_id)
            devices = _devices(c, "trial_id = " + c.placeholder, (trial_id,))
        out = io.StringIO()
        writer = csv.writer(out)
        writer.writerow(TRIAL_CSV_COLUMNS)
        for row in rows:
            slot = row[0]
            code = record.patients[slot] if 0 <= slot < len(record.patients) else None
            hw = device_cells(devices.get((trial_id, slot)))
            writer.writerow([fmt(trial_id), fmt(slot), fmt(code), *map(fmt, row[1:]), *hw])
        return out.getvalue()

    def patient_csv(
        self,
        code: str,
        physio: Mapping[tuple[int, int], Mapping[str, object]] | None = None,
    ) -> str:
        """One row per (trial, slot) the patient sat in, oldest first, with the trial's settings,
        its room metrics as ``room_<name>`` and the slot's metrics as ``user_<name>``, its
        questionnaire answers, and last its physiological recording (PHYSIO_CSV_COLUMNS; the
        analysis cells from ``physio``, by (trial id, slot), blank where it has none)."""
        with self._tx() as c:
            p = c.placeholder
            patient = self._patient(c, code)
            if patient is None:
                raise RecordsError(f"unknown patient code {code!r}")
            trials = c.execute(
                "SELECT t.id, t.room_id, t.number, t.started_s, t.condition, t.resistance_n,"
                " t.predictor, t.latency_profile, t.users, t.seconds, t.status, tp.slot, t.phase,"
                " t.channel, t.deadband"
                " FROM trial_patients tp JOIN trials t ON t.id = tp.trial_id"
                f" WHERE tp.patient_id = {p} ORDER BY t.started_s, t.id, tp.slot",
                (patient.id,),
            ).fetchall()
            metric_rows = c.execute(
                "SELECT trial_id, slot, name, value FROM metrics WHERE trial_id IN"
                f" (SELECT trial_id FROM trial_patients WHERE patient_id = {p})",
                (patient.id,),
            ).fetchall()
            devices = _devices(
                c,
                f"trial_id IN (SELECT trial_id FROM trial_patients WHERE patient_id = {p})",
                (patient.id,),
            )
            recordings = {
                (int(r[0]), int(r[1])): r[2:]
                for r in c.execute(
                    "SELECT trial_id, slot, sha256, missing, dropped FROM physio_recordings"
                    " WHERE trial_id IN"
                    f" (SELECT trial_id FROM trial_patients WHERE patient_id = {p})",
                    (patient.id,),
                ).fetchall()
            }
            answers = c.execute(
                "SELECT trial_id, slot, " + ", ".join(QUESTIONNAIRE_ITEMS) + " FROM questionnaires"
                f" WHERE patient_id = {p} ORDER BY created_s, id",
                (patient.id,),
            ).fetchall()
        metrics: dict[tuple[int, int], dict[str, float | None]] = {}
        for trial_id, slot, name, value in metric_rows:
            metrics.setdefault((trial_id, slot), {})[name] = value
        lines: list[tuple[tuple[Any, ...], dict[str, float | None]]] = []
        names: set[str] = set()
        asked: dict[tuple[int, int], dict[str, float | None]] = {}
        for trial_id, slot, *values in answers:
            asked[(trial_id, slot)] = dict(zip(QUESTIONNAIRE_ITEMS, values, strict=True))
        for row in trials:
            trial_id, slot = row[0], row[_SLOT]
            cells = {f"room_{k}": v for k, v in metrics.get((trial_id, -1), {}).items()}
            cells.update({f"user_{k}": v for k, v in metrics.get((trial_id, slot), {}).items()})
            names.update(cells)
            cells.update({f"q_{k}": v for k, v in asked.get((trial_id, slot), {}).items()})
            lines.append((row, cells))
        metric_columns = (
            list(PATIENT_CSV_KNOWN_METRICS)
            + sorted(names - set(PATIENT_CSV_KNOWN_METRICS))
            + [f"q_{k}" for k in QUESTIONNAIRE_ITEMS]
        )
        out = io.StringIO()
        writer = csv.writer(out)
        writer.writerow([*PATIENT_CSV_TRIAL_COLUMNS, *metric_columns, *PHYSIO_CSV_COLUMNS])
        for row, cells in lines:
            key = (row[0], row[_SLOT])  # (trial id, slot)
            hw = device_cells(devices.get(key))
            writer.writerow(
                [
                    *map(fmt, row),
                    *hw,
                    *(fmt(cells.get(name)) for name in metric_columns),
                    *_physio_cells(recordings.get(key), (physio or {}).get(key, {})),
                ]
            )
        return out.getvalue()


def _physio_cells(recorded: Sequence[Any] | None, results: Mapping[str, object]) -> list[str]:
    """The PHYSIO_CSV_COLUMNS cells of one slot: blank without a recording."""
    if recorded is None:
        return [""] * len(PHYSIO_CSV_COLUMNS)
    sha, missing_json, dropped_json = recorded
    missing = json.loads(missing_json)
    dropped = json.loads(dropped_json)
    return [
        str(sha),
        ";".join(missing),
        ";".join(f"{k}={n}" for k, n in sorted(dropped.items())),
        *(fmt(results.get(name)) for name in PHYSIO_RESULT_COLUMNS),
    ]


def _devices(c: Tx, where: str, params: tuple[object, ...]) -> dict[tuple[int, int], TrialDevice]:
    """The trial_devices rows matching ``where``, by (trial id, slot)."""
    rows = c.execute(
        "SELECT trial_id, slot, device_id, serial_number, firmware, calibrated FROM trial_devices"
        f" WHERE {where}",
        params,
    ).fetchall()
    return {(int(r[0]), int(r[1])): TrialDevice(int(r[1]), *map(str, r[2:])) for r in rows}
