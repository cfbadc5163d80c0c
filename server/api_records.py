"""The JSON HTTP API on the records: trials, their CSV, patients and their history, a room's
results per phase, and the patients' questionnaires (``server.api`` registers the routes).
"""

from __future__ import annotations

import asyncio
import functools
import statistics
from typing import Any

from aiohttp import web

from server import access, physio_files
from server.api_base import (
    DETAIL,
    administrator,
    fail,
    json_response,
    read_body,
    room_token,
    therapist,
)
from server.keys import DATA_DIR, HUB
from server.patient_export import patient_export
from server.records import MOVEMENT_METRICS, RecordsError, TrialRecord
from server.records.model import RecordsConflict
from server.trial_run import QuestionnaireRefused


async def room_trials(request: web.Request) -> web.Response:
    who = await therapist(request)
    room_id = request.match_info["room_id"]
    await access.require_room(request, who, room_id)
    trials = await request.app[HUB].list_trials(room_id, None)
    return json_response({"trials": [_trial_json(t) for t in trials]})


def _trial_json(t: Any) -> dict[str, Any]:
    d = dict(t.__dict__)
    d["patients"] = list(t.patients)
    return d


async def _trial_id(request: web.Request) -> int:
    try:
        return int(request.match_info["trial_id"])
    except ValueError:
        fail(web.HTTPBadRequest, "a trial id is an integer")


async def _readable_trial(request: web.Request) -> TrialRecord:
    """The trial of the path, or 404 if there is none or the therapist may not read it."""
    who = await therapist(request)
    tid = await _trial_id(request)
    rec = await request.app[HUB].trial(tid)
    if rec is None or not await access.may_read_trial(request, who, rec):
        fail(web.HTTPNotFound, f"no trial {tid}")
    return rec


async def trial(request: web.Request) -> web.Response:
    hub = request.app[HUB]
    rec = await _readable_trial(request)
    tid = rec.id
    m = await hub.trial_metrics(tid)
    return json_response({"trial": _trial_json(rec), "metrics": m})


async def trial_csv(request: web.Request) -> web.Response:
    tid = (await _readable_trial(request)).id
    text = await request.app[HUB].trial_csv(tid)
    return _csv(text, f"haptinet-trial-{tid}.csv")


def _csv(text: str, filename: str) -> web.Response:
    return web.Response(
        text=text,
        content_type="text/csv",
        headers={"Content-Disposition": f'attachment; filename="{filename}"'},
    )


# -- patients ------------------------------------------------------------------------------------


async def list_patients(request: web.Request) -> web.Response:
    who = await therapist(request)
    readable = await access.readable_patients(request, who)
    patients = await request.app[HUB].list_patients()
    return json_response(
        {
            "patients": [
                {"code": p.code, "notes": p.notes, "created_s": p.created_s}
                for p in patients
                if readable is None or p.code in readable
            ]
        }
    )


async def add_patient(request: web.Request) -> web.Response:
    who = await therapist(request)
    data = await read_body(request)
    code, notes = data.get("code"), data.get("notes", "")
    if not isinstance(code, str) or not isinstance(notes, str):
        fail(web.HTTPBadRequest, "code (and optional notes) must be strings")
    try:
        p = await request.app[HUB].add_patient(code, who.id, notes)
    except RecordsError as exc:
        fail(web.HTTPBadRequest, str(exc))
    return json_response({"code": p.code, "notes": p.notes}, status=201)


#: The per-session means of a patient's history (:func:`session_trend`).
TREND_METRICS: tuple[str, ...] = ("score", "tracking_mae_cm", "applied_force_n", *MOVEMENT_METRICS)


def session_trend(trials: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """A patient's trend over sessions: per room (a session), oldest first, the means over its
    complete trials of the patient's own metrics (score: the user's, else the room's; MAE: the
    user's in a solo game, else the room's) — None where no trial has a value (e.g. movement
    metrics of trials recorded before schema v4)."""
    sessions: dict[str, list[dict[str, Any]]] = {}
    for t in trials:  # oldest first, so sessions come in the order they began
        sessions.setdefault(t["room_id"], []).append(t)
    out = []
    for room_id, own in sessions.items():
        done = [t for t in own if t["status"] == "complete"]
        rows = []
        for t in done:
            user, room = t["metrics"]["user"], t["metrics"]["room"]
            row = {k: user.get(k) for k in TREND_METRICS}
            if row["score"] is None:
                row["score"] = room.get("score")
            if row["tracking_mae_cm"] is None:
                row["tracking_mae_cm"] = room.get("tracking_mae_cm")
            rows.append(row)
        out.append(
            {
                "room_id": room_id,
                "started_s": own[0]["started_s"],
                "trials": len(own),
                "complete_trials": len(done),
                **{k: _mean([r[k] for r in rows]) for k in TREND_METRICS},
            }
        )
    return out


async def patient_trials(request: web.Request) -> web.Response:
    """The patient's history: each trial with its room metrics, the patient's own slot's
    metrics and their questionnaire answers for that trial; and the trend over sessions
    (:func:`session_trend`)."""
    hub = request.app[HUB]
    code = await _readable_patient(request)
    trials = await hub.list_trials(None, code)
    answers = await hub.questionnaires(None, code)
    out = []
    for t in trials:
        m = await hub.trial_metrics(t.id)
        slot = t.patients.index(code)
        out.append(
            {
                **_trial_json(t),
                "slot": slot,
                "metrics": {
                    "room": m["room"],
                    "user": next((u for u in m["users"] if u["slot"] == slot), {}),
                },
                "questionnaire": next(
                    (a for a in answers if a["trial_id"] == t.id and a["slot"] == slot), None
                ),
            }
        )
    return json_response({"trials": out, "sessions": session_trend(out)})


async def _readable_patient(request: web.Request) -> str:
    """The patient code of the path, or 404 if there is none or the therapist may not read it."""
    who = await therapist(request)
    code = request.match_info["code"]
    await access.require_patient(request, who, code)
    return code


async def patient_csv(request: web.Request) -> web.Response:
    from server.api_physio import patient_physio_cells  # it reads trials as this module does

    code = await _readable_patient(request)
    try:
        physio = await patient_physio_cells(request, code)
    except RecordsError as exc:
        fail(web.HTTPNotFound, str(exc))
    text = await request.app[HUB].patient_csv(code, physio)
    return _csv(text, f"haptinet-patient-{code}.csv")


async def share_patient(request: web.Request) -> web.Response:
    """``POST /api/patients/{code}/share`` with ``{"username": …}``: the patient's therapist (or
    an administrator) lets another therapist read the patient's records."""
    who = await therapist(request)
    code = await _readable_patient(request)
    hub = request.app[HUB]
    patient = await hub.patient(code)
    if patient is None:
        fail(web.HTTPNotFound, f"no patient {code!r}")
    username, readers = await access.share(
        request, who, patient.therapist_id, "patient", functools.partial(hub.share_patient, code)
    )
    return json_response({"code": code, "shared_with": username, "readers": readers})


async def export_patient(request: web.Request) -> web.Response:
    """``GET /api/patients/{code}/export``: everything recorded about the patient, as a JSON
    download (server.patient_export)."""
    code = await _readable_patient(request)
    writer = request.app[HUB].writer
    try:
        doc = await writer.call(patient_export, writer.store, code)
    except RecordsError as exc:
        fail(web.HTTPNotFound, str(exc))
    resp = json_response(doc)
    resp.headers["Content-Disposition"] = f'attachment; filename="haptinet-patient-{code}.json"'
    return resp


async def erase_patient(request: web.Request) -> web.Response:
    """``POST /api/patients/{code}/erase`` with ``{"confirm": "<the code again>"}``: an
    administrator erases every record of the patient (server.records.erasure)."""
    await administrator(request)
    code = request.match_info["code"]
    data = await read_body(request)
    if data.get("confirm") != code:
        fail(
            web.HTTPBadRequest,
            f'to erase, confirm with {{"confirm": "{code}"}}: it cannot be undone',
        )
    writer = request.app[HUB].writer
    try:
        # Their own slots' physiological files go with their rows (the partners' stay).
        files = await writer.call(writer.store.patient_physio_paths, code)
        erased = await writer.call(writer.store.erase_patient, code)
    except RecordsError as exc:
        fail(web.HTTPNotFound, str(exc))
    removed = await asyncio.to_thread(physio_files.remove, request.app[DATA_DIR], files)
    request[DETAIL] = erased.said() + (f", {removed} physiological recordings" if removed else "")
    return json_response(erased.__dict__)


def _mean(values: list[Any]) -> float | None:
    nums = [v for v in values if isinstance(v, int | float)]
    return statistics.fmean(nums) if nums else None


def _results(
    trials: list[Any],
    metrics: dict[int, dict[str, Any]],
    answers: list[dict[str, Any]],
    plan: list[dict[str, Any]],
) -> dict[str, Any]:
    """Per phase: its trials with metrics, a summary (complete trials only) and its answers."""
    names = [ph["phase"] for ph in plan] or sorted({t.phase for t in trials})
    phases = []
    for ph in names:
        own = [t for t in trials if t.phase == ph]
        done = [t for t in own if t.status == "complete"]
        users_n = max((t.users for t in done), default=0)
        per_user = []
        for slot in range(users_n):
            rows = [u for t in done for u in metrics[t.id]["users"] if u["slot"] == slot]
            per_user.append(
                {
                    "slot": slot,
                    "score": _mean([u.get("score") for u in rows]),
                    "applied_force_n": _mean([u.get("applied_force_n") for u in rows]),
                    "tracking_mae_cm": _mean([u.get("tracking_mae_cm") for u in rows]),
                    **{k: _mean([u.get(k) for u in rows]) for k in MOVEMENT_METRICS},
                }
            )
        room_rows = [metrics[t.id]["room"] for t in done]
        phases.append(
            {
                "phase": ph,
                "condition": next(
                    (p["condition"] for p in plan if p["phase"] == ph),
                    own[0].condition if own else None,
                ),
                "trials": [{**_trial_json(t), "metrics": metrics[t.id]} for t in own],
                "summary": {
                    "complete_trials": len(done),
                    "score": _mean([r.get("score") for r in room_rows]),
                    "tracking_mae_cm": _mean([r.get("tracking_mae_cm") for r in room_rows]),
                    "resultant_force_n": _mean([r.get("resultant_force_n") for r in room_rows]),
                    "users": per_user,
                },
                "questionnaires": [a for a in answers if a["phase"] == ph],
            }
        )
    by_name = {p["phase"]: p["summary"]["score"] for p in phases}

    def delta(a: str, b: str) -> float | None:
        x, y = by_name.get(a), by_name.get(b)
        return y - x if x is not None and y is not None else None

    return {
        "phases": phases,
        "improvement": {
            "baseline_to_training_score": delta("baseline", "training"),
            "baseline_to_post_score": delta("baseline", "post-test"),
        },
    }


async def room_results(request: web.Request) -> web.Response:
    who = await therapist(request)
    hub = request.app[HUB]
    room_id = request.match_info["room_id"]
    await access.require_room(request, who, room_id)
    rec = await hub.room_record(room_id)
    if rec is None:
        fail(web.HTTPNotFound, f"no room {room_id!r}")
    trials = await hub.list_trials(room_id, None)
    metrics = {t.id: await hub.trial_metrics(t.id) for t in trials}
    answers = await hub.questionnaires(room_id, None)
    plan = rec.config.get("plan") or [
        {
            "phase": "training",
            "condition": rec.config.get("condition"),
            "trials": rec.config.get("trials"),
        }
    ]
    return json_response(_results(trials, metrics, answers, plan))


async def edit_patient(request: web.Request) -> web.Response:
    await _readable_patient(request)
    data = await read_body(request)
    notes = data.get("notes")
    if not isinstance(notes, str) or set(data) - {"notes"}:
        fail(web.HTTPBadRequest, 'send {"notes": "…"}')
    try:
        p = await request.app[HUB].update_patient(request.match_info["code"], notes)
    except RecordsError as exc:
        fail(web.HTTPNotFound, str(exc))
    return json_response({"code": p.code, "notes": p.notes})


async def questionnaire(request: web.Request) -> web.Response:
    """A patient's answers after a phase, sent by the patient page with its own token."""
    rec = room_token(request)
    if rec is None or rec.role != "patient":
        fail(web.HTTPUnauthorized, "only a patient link can answer the questionnaire")
    data = await read_body(request)
    phase = data.pop("phase", None)
    if not isinstance(phase, str):
        fail(web.HTTPBadRequest, "phase (the phase just played) is required")
    hub = request.app[HUB]
    # The live room knows which phases it ended and who answered; the records check again
    # inside their write (a room on another node, or two answers racing each other).
    room = hub.live_room(rec.room_id)
    if room is not None:
        try:
            room.check_answer(phase, rec.slot)
        except QuestionnaireRefused as exc:
            fail(web.HTTPConflict if exc.kind == "duplicate" else web.HTTPBadRequest, str(exc))
    try:
        stored = await hub.add_questionnaire(rec.room_id, phase, rec.slot, data)
    except RecordsConflict as exc:
        fail(web.HTTPConflict, str(exc))
    except RecordsError as exc:
        fail(web.HTTPBadRequest, str(exc))
    if room is not None:
        room.answered(phase, rec.slot)
    return json_response(stored, status=201)
