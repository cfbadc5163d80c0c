"""Everything recorded about one patient, as one JSON document (a data subject's access request).

What ``GET /api/patients/{code}/export`` and ``haptinet records export-patient`` hand out: the
patient (code, notes, created), every trial they sat in — its settings, the room's metrics and
their own slot's, the hardware of their slot, and their slot's 100 Hz log (field names once,
then rows) — and their questionnaire answers. Partners' rows are not included: they are other
patients' data. The CSV (``GET /api/patients/{code}/csv``) is the same trials' metrics as a table.
"""

from __future__ import annotations

import time
from typing import Any

from server.records import LogRow, RecordsError, Store


def patient_export(store: Store, code: str) -> dict[str, Any]:
    """The document; RecordsError for an unknown code."""
    patient = store.patient(code)
    if patient is None:
        raise RecordsError(f"unknown patient code {code!r}")
    trials = []
    for t in store.list_trials(patient=code):
        slot = t.patients.index(code)
        metrics = store.trial_metrics(t.id)
        device = store.trial_devices(t.id).get(slot)
        trial = {k: v for k, v in t.__dict__.items() if k != "patients"}
        trials.append(
            {
                **trial,
                "slot": slot,
                "metrics": {
                    "room": metrics["room"],
                    "user": next((u for u in metrics["users"] if u["slot"] == slot), {}),
                },
                "hardware": device._asdict() if device is not None else None,
                "log": {
                    "fields": list(LogRow._fields),
                    "rows": [list(r) for r in store.trial_log(t.id) if r.slot == slot],
                },
            }
        )
    return {
        "patient": {"code": patient.code, "notes": patient.notes, "created_s": patient.created_s},
        "trials": trials,
        "questionnaires": store.questionnaires(patient=code),
        "exported_s": time.time(),
    }
