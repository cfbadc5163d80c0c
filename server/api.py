"""The JSON HTTP API: login, rooms, trials, metrics, patients, CSV export.

Every endpoint needs a credential: a therapist's session cookie, or — for the read-only room
status only — that room's viewer or patient token (``Authorization: Bearer …`` or ``?token=``).
State-changing requests must be ``application/json`` (a cross-site form cannot send that without a
CORS preflight, which this server never grants), and the session cookie is ``SameSite=Strict``.
Errors are ``{"error": "…"}`` with a status that says what kind.
"""

from __future__ import annotations

import functools
import io
import statistics
import time
from typing import Any, NoReturn

import orjson
from aiohttp import web

from server import auth
from server.config import ConfigError, RoomConfig
from server.keys import HUB
from server.records import RecordsError, Therapist, TokenRecord
from server.room import Room, RoomError

SESSION_COOKIE = "haptinet_session"
SESSION_TTL_S = 12 * 3600.0
MAX_BODY_BYTES = 64 * 1024


def _fail(status: type[web.HTTPException], message: str) -> NoReturn:
    raise status(text=orjson.dumps({"error": message}).decode(), content_type="application/json")


def _json(data: Any, status: int = 200) -> web.Response:
    return web.Response(
        body=orjson.dumps(data, option=orjson.OPT_SERIALIZE_NUMPY),
        status=status,
        content_type="application/json",
    )


async def _body(request: web.Request) -> dict[str, Any]:
    if request.content_type != "application/json":
        _fail(web.HTTPUnsupportedMediaType, "send the request body as application/json")
    raw = await request.read()
    if len(raw) > MAX_BODY_BYTES:
        _fail(web.HTTPRequestEntityTooLarge, f"body over {MAX_BODY_BYTES} bytes")
    try:
        data = orjson.loads(raw or b"{}")
    except orjson.JSONDecodeError as exc:
        _fail(web.HTTPBadRequest, f"not valid JSON: {exc}")
    if not isinstance(data, dict):
        _fail(web.HTTPBadRequest, "the body must be a JSON object")
    return data


async def therapist(request: web.Request) -> Therapist:
    """The logged-in therapist, or 401."""
    token = request.cookies.get(SESSION_COOKIE)
    if not token:
        _fail(web.HTTPUnauthorized, "log in first")
    hub = request.app[HUB]
    who = await hub.db(hub.store.session, auth.token_hash(token), time.time())
    if who is None:
        _fail(web.HTTPUnauthorized, "your session has expired: log in again")
    return who


def _room_token(request: web.Request) -> TokenRecord | None:
    header = request.headers.get("Authorization", "")
    token = header[7:] if header.startswith("Bearer ") else request.query.get("token", "")
    return request.app[HUB].lookup_token(token) if token else None


async def _live_room(request: web.Request) -> Room:
    room = request.app[HUB].rooms.get(request.match_info["room_id"])
    if room is None:
        _fail(web.HTTPNotFound, "no such live room (it may have been closed)")
    return room


# -- login ---------------------------------------------------------------------------------------


async def login(request: web.Request) -> web.Response:
    data = await _body(request)
    username, password = data.get("username"), data.get("password")
    if not isinstance(username, str) or not isinstance(password, str):
        _fail(web.HTTPBadRequest, "username and password are required strings")
    hub = request.app[HUB]
    who = await hub.db(hub.store.therapist, username)
    # Verify against a dummy hash for unknown users too, so timing does not reveal accounts.
    stored = who.password_hash if who else _dummy_hash()
    ok = await hub.db(auth.verify_password, password, stored)
    if who is None or not ok:
        _fail(web.HTTPUnauthorized, "wrong username or password")
    token = auth.new_token()
    await hub.db(hub.store.add_session, auth.token_hash(token), who.id, time.time() + SESSION_TTL_S)
    resp = _json({"username": who.username})
    resp.set_cookie(
        SESSION_COOKIE,
        token,
        max_age=int(SESSION_TTL_S),
        httponly=True,
        samesite="Strict",
        path="/",
    )
    return resp


@functools.cache
def _dummy_hash() -> str:
    return auth.hash_password("not-a-real-password-just-timing")


async def logout(request: web.Request) -> web.Response:
    token = request.cookies.get(SESSION_COOKIE)
    if token:
        hub = request.app[HUB]
        await hub.db(hub.store.delete_session, auth.token_hash(token))
    resp = _json({"ok": True})
    resp.del_cookie(SESSION_COOKIE, path="/")
    return resp


async def me(request: web.Request) -> web.Response:
    """Who is logged in: ``{"username": null}`` without a valid session. It reveals nothing, and
    answering 200 lets a page ask on load without the browser logging a failed request."""
    token = request.cookies.get(SESSION_COOKIE)
    who = None
    if token:
        hub = request.app[HUB]
        who = await hub.db(hub.store.session, auth.token_hash(token), time.time())
    return _json({"username": who.username if who else None})


# -- rooms ---------------------------------------------------------------------------------------


def _links(request: web.Request, room_id: str, tokens: Any) -> dict[str, Any]:
    host = request.host
    return {
        "terminal_ws": f"ws://{host}/ws/terminal",
        "agents": [f"haptinet agent --server ws://{host} --token {t}" for t in tokens.terminals],
        "status": f"http://{host}/api/rooms/{room_id}?token={tokens.viewer}",
    }


async def create_room(request: web.Request) -> web.Response:
    who = await therapist(request)
    data = await _body(request)
    try:
        config = RoomConfig.from_json(data)
    except (ConfigError, TypeError) as exc:
        _fail(web.HTTPBadRequest, f"bad room config: {exc}")
    hub = request.app[HUB]
    for code in config.patients:
        if code and await hub.db(hub.store.patient, code) is None:
            _fail(web.HTTPBadRequest, f"unknown patient code {code!r}: add the patient first")
    room, tokens = hub.create_room(config, who.id)
    if hub.cluster is not None:
        summary = hub.room_summaries()[room.id]
        await hub.cluster.room_created(room.id, summary, hub.room_token_records(room.id))
    return _json(
        {
            "room": room.status(hub.clock.now()),
            "tokens": {
                "terminals": tokens.terminals,
                "patients": tokens.patients,
                "viewer": tokens.viewer,
            },
            "links": _links(request, room.id, tokens),
        },
        status=201,
    )


async def list_rooms(request: web.Request) -> web.Response:
    await therapist(request)
    hub = request.app[HUB]
    now = hub.clock.now()
    live = [r.status(now) for r in hub.rooms.values()]
    if hub.cluster is not None:
        # Every node's live rooms, from the directory: a dashboard on any node sees them all.
        here = {r["id"] for r in live}
        node = hub.cluster.node_id
        for r in live:
            r["node_id"] = node
        live += [{**r, "remote": True} for r in await hub.cluster.rooms() if r["id"] not in here]
    recorded = await hub.db(hub.store.list_rooms, True)
    live_ids = {r["id"] for r in live}
    past = [
        {
            "id": r.id,
            "name": r.name,
            "state": "closed",
            "created_s": r.created_s,
            "closed_s": r.closed_s,
        }
        for r in recorded
        if r.id not in live_ids
    ]
    return _json({"live": live, "closed": past})


async def room_status(request: web.Request) -> web.Response:
    rec = _room_token(request)
    room_id = request.match_info["room_id"]
    if rec is None or rec.room_id != room_id:
        await therapist(request)  # no room token for this room: a therapist may still look
    room = await _live_room(request)
    return _json(room.status(request.app[HUB].clock.now()))


async def room_action(request: web.Request) -> web.Response:
    await therapist(request)
    await _body(request)
    room = await _live_room(request)
    hub = request.app[HUB]
    action = request.match_info["action"]
    now = hub.clock.now()
    try:
        if action == "start":
            room.resume_autostart()
            number = hub.guard(room, room.start_trial, now)
            return _json({"trial": number, "state": room.state.value})
        if action == "next":
            number = hub.guard(room, room.start_trial, now)
            return _json({"trial": number, "state": room.state.value})
        if action == "pause":
            hub.guard(room, room.pause, now)
            return _json({"state": room.state.value})
        if action == "stop":
            hub.guard(room, room.stop, now, "STOP pressed by the therapist")
            return _json({"state": room.state.value, "stop_sent_s": now})
        if action == "close":
            hub.close_room(room, "closed by the therapist")
            return _json({"state": "closed"})
    except RoomError as exc:
        _fail(web.HTTPConflict, str(exc))
    _fail(
        web.HTTPNotFound, f"unknown room action {action!r}; use start, next, pause, stop or close"
    )


async def room_trials(request: web.Request) -> web.Response:
    await therapist(request)
    hub = request.app[HUB]
    trials = await hub.db(hub.store.list_trials, request.match_info["room_id"], None)
    return _json({"trials": [_trial_json(t) for t in trials]})


def _trial_json(t: Any) -> dict[str, Any]:
    d = dict(t.__dict__)
    d["patients"] = list(t.patients)
    return d


async def _trial_id(request: web.Request) -> int:
    try:
        return int(request.match_info["trial_id"])
    except ValueError:
        _fail(web.HTTPBadRequest, "a trial id is an integer")


async def trial(request: web.Request) -> web.Response:
    await therapist(request)
    hub = request.app[HUB]
    tid = await _trial_id(request)
    rec = await hub.db(hub.store.trial, tid)
    if rec is None:
        _fail(web.HTTPNotFound, f"no trial {tid}")
    m = await hub.db(hub.store.trial_metrics, tid)
    return _json({"trial": _trial_json(rec), "metrics": m})


async def trial_csv(request: web.Request) -> web.Response:
    await therapist(request)
    hub = request.app[HUB]
    tid = await _trial_id(request)
    if await hub.db(hub.store.trial, tid) is None:
        _fail(web.HTTPNotFound, f"no trial {tid}")
    text = await hub.db(hub.store.trial_csv, tid)
    return _csv(text, f"haptinet-trial-{tid}.csv")


def _csv(text: str, filename: str) -> web.Response:
    return web.Response(
        text=text,
        content_type="text/csv",
        headers={"Content-Disposition": f'attachment; filename="{filename}"'},
    )


# -- patients ------------------------------------------------------------------------------------


async def list_patients(request: web.Request) -> web.Response:
    await therapist(request)
    hub = request.app[HUB]
    patients = await hub.db(hub.store.list_patients)
    return _json(
        {
            "patients": [
                {"code": p.code, "notes": p.notes, "created_s": p.created_s} for p in patients
            ]
        }
    )


async def add_patient(request: web.Request) -> web.Response:
    who = await therapist(request)
    data = await _body(request)
    code, notes = data.get("code"), data.get("notes", "")
    if not isinstance(code, str) or not isinstance(notes, str):
        _fail(web.HTTPBadRequest, "code (and optional notes) must be strings")
    hub = request.app[HUB]
    try:
        p = await hub.db(hub.store.add_patient, code, who.id, notes, time.time())
    except RecordsError as exc:
        _fail(web.HTTPBadRequest, str(exc))
    return _json({"code": p.code, "notes": p.notes}, status=201)


async def patient_trials(request: web.Request) -> web.Response:
    """The patient's history: each trial with its room metrics, the patient's own slot's
    metrics and their questionnaire answers for that trial."""
    await therapist(request)
    hub = request.app[HUB]
    code = request.match_info["code"]
    if await hub.db(hub.store.patient, code) is None:
        _fail(web.HTTPNotFound, f"no patient {code!r}")
    trials = await hub.db(hub.store.list_trials, None, code)
    answers = await hub.db(hub.store.questionnaires, None, code)
    out = []
    for t in trials:
        m = await hub.db(hub.store.trial_metrics, t.id)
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
    return _json({"trials": out})


async def patient_csv(request: web.Request) -> web.Response:
    await therapist(request)
    hub = request.app[HUB]
    code = request.match_info["code"]
    if await hub.db(hub.store.patient, code) is None:
        _fail(web.HTTPNotFound, f"no patient {code!r}")
    return _csv(await hub.db(hub.store.patient_csv, code), f"haptinet-patient-{code}.csv")


async def status(request: web.Request) -> web.Response:
    """Server summary. A therapist sees every room; a room token sees its own room only."""
    hub = request.app[HUB]
    rec = _room_token(request)
    now = hub.clock.now()
    role = "therapist"
    if rec is not None:
        rooms = [r.status(now) for r in hub.rooms.values() if r.id == rec.room_id]
        role = rec.role
    else:
        await therapist(request)
        rooms = [r.status(now) for r in hub.rooms.values()]
    return _json(
        {
            "role": role,
            "slot": rec.slot if rec is not None else None,
            "server_time_s": now,
            "connections": len(hub.conns),
            "rooms": rooms,
            "room_crashes": hub.crashes,
            "tick": hub.tick_stats(),
        }
    )


# -- links, QR codes, results, questionnaires ------------------------------------------------------


def _room_links(request: web.Request, room_id: str) -> dict[str, Any]:
    hub = request.app[HUB]
    tokens = hub.room_tokens.get(room_id)
    if tokens is None:
        _fail(web.HTTPNotFound, "no such live room (it may have been closed)")
    host = request.host
    return {
        "terminals": [
            {
                "slot": i,
                "token": t,
                "command": f"haptinet agent --server ws://{host} --token {t}",
            }
            for i, t in enumerate(tokens.terminals)
        ],
        "patients": [
            {"slot": i, "token": t, "url": f"http://{host}/patient?token={t}"}
            for i, t in enumerate(tokens.patients)
        ],
        "viewer": {"token": tokens.viewer, "url": f"http://{host}/?token={tokens.viewer}"},
        "lab_url": f"http://{host}/lab?token={tokens.viewer}",
    }


async def room_links(request: web.Request) -> web.Response:
    await therapist(request)
    return _json(_room_links(request, request.match_info["room_id"]))


async def room_qr(request: web.Request) -> web.Response:
    """A QR code (SVG) of a patient slot's link: the tablet's camera opens the patient view."""
    await therapist(request)
    import segno

    links = _room_links(request, request.match_info["room_id"])
    try:
        slot = int(request.match_info["slot"])
        url = links["patients"][slot]["url"]
    except (ValueError, IndexError):
        _fail(web.HTTPNotFound, "no such patient slot in this room")
    buf = io.BytesIO()
    segno.make(url, error="m").save(buf, kind="svg", scale=6, border=2, dark="#000", light="#fff")
    return web.Response(body=buf.getvalue(), content_type="image/svg+xml")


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
    await therapist(request)
    hub = request.app[HUB]
    room_id = request.match_info["room_id"]
    rec = await hub.db(hub.store.room, room_id)
    if rec is None:
        _fail(web.HTTPNotFound, f"no room {room_id!r}")
    trials = await hub.db(hub.store.list_trials, room_id, None)
    metrics = {t.id: await hub.db(hub.store.trial_metrics, t.id) for t in trials}
    answers = await hub.db(hub.store.questionnaires, room_id, None)
    plan = rec.config.get("plan") or [
        {
            "phase": "training",
            "condition": rec.config.get("condition"),
            "trials": rec.config.get("trials"),
        }
    ]
    return _json(_results(trials, metrics, answers, plan))


async def edit_patient(request: web.Request) -> web.Response:
    await therapist(request)
    data = await _body(request)
    notes = data.get("notes")
    if not isinstance(notes, str) or set(data) - {"notes"}:
        _fail(web.HTTPBadRequest, 'send {"notes": "…"}')
    hub = request.app[HUB]
    try:
        p = await hub.db(hub.store.update_patient, request.match_info["code"], notes)
    except RecordsError as exc:
        _fail(web.HTTPNotFound, str(exc))
    return _json({"code": p.code, "notes": p.notes})


async def questionnaire(request: web.Request) -> web.Response:
    """A patient's answers after a phase, sent by the patient page with its own token."""
    rec = _room_token(request)
    if rec is None or rec.role != "patient":
        _fail(web.HTTPUnauthorized, "only a patient link can answer the questionnaire")
    data = await _body(request)
    phase = data.pop("phase", None)
    if not isinstance(phase, str):
        _fail(web.HTTPBadRequest, "phase (the phase just played) is required")
    hub = request.app[HUB]
    try:
        stored = await hub.db(
            hub.store.add_questionnaire, rec.room_id, phase, rec.slot, data, time.time()
        )
    except RecordsError as exc:
        _fail(web.HTTPBadRequest, str(exc))
    return _json(stored, status=201)


def add_routes(app: web.Application) -> None:
    r = app.router
    r.add_post("/api/login", login)
    r.add_post("/api/logout", logout)
    r.add_get("/api/me", me)
    r.add_get("/api/status", status)
    r.add_get("/api/rooms", list_rooms)
    r.add_post("/api/rooms", create_room)
    r.add_get("/api/rooms/{room_id}", room_status)
    r.add_get("/api/rooms/{room_id}/links", room_links)
    r.add_get("/api/rooms/{room_id}/results", room_results)
    r.add_get("/api/rooms/{room_id}/qr/{slot}.svg", room_qr)
    r.add_post("/api/rooms/{room_id}/{action}", room_action)
    r.add_get("/api/rooms/{room_id}/trials", room_trials)
    r.add_get("/api/trials/{trial_id}", trial)
    r.add_get("/api/trials/{trial_id}/csv", trial_csv)
    r.add_get("/api/patients", list_patients)
    r.add_post("/api/patients", add_patient)
    r.add_post("/api/patients/{code}", edit_patient)
    r.add_get("/api/patients/{code}/trials", patient_trials)
    r.add_post("/api/questionnaire", questionnaire)
    r.add_get("/api/patients/{code}/csv", patient_csv)
