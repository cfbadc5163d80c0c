"""The JSON HTTP API: login, the live rooms (listed, and pushed over ``/ws/dashboard``), the
server's status; the routes of all endpoints.

The endpoints on the records (trials, patients, results, questionnaires) are
``server.api_records``; the errors, bodies and credentials every endpoint shares are
``server.api_base``, whose docstring says what each endpoint requires.
"""

from __future__ import annotations

import functools
import io
import math
import time
from typing import Any

import orjson
from aiohttp import web

from server import access, accounts, api_records, audit, auth, openapi
from server.api_base import (
    ACTOR,
    DETAIL,
    MAX_BODY_BYTES,
    SESSION_COOKIE,
    SESSION_TTL_S,
    fail,
    json_response,
    live_room,
    read_body,
    room_token,
    same_origin,
    set_session_cookie,
    therapist,
)
from server.config import ConfigError, RoomConfig
from server.keys import HUB, THROTTLE
from server.room import RoomError

__all__ = ["MAX_BODY_BYTES", "add_routes"]


# -- login ---------------------------------------------------------------------------------------


async def login(request: web.Request) -> web.Response:
    data = await read_body(request)
    username, password = data.get("username"), data.get("password")
    if not isinstance(username, str) or not isinstance(password, str):
        fail(web.HTTPBadRequest, "username and password are required strings")
    hub = request.app[HUB]
    throttle = request.app[THROTTLE]
    address = request.remote or ""
    request[ACTOR] = username[:64]
    # Locked counters answer before any password is hashed (server.login_throttle).
    wait = throttle.retry_after(time.monotonic(), username, address)
    if wait > 0.0:
        seconds = math.ceil(wait)
        request[DETAIL] = f"locked out: {seconds} s to wait"
        message = f"too many failed logins: try again in {seconds} s"
        raise web.HTTPTooManyRequests(
            text=orjson.dumps({"error": message, "retry_after_s": seconds}).decode(),
            content_type="application/json",
            headers={"Retry-After": str(seconds)},
        )
    who = await hub.therapist_named(username)
    # Verify against a dummy hash for unknown users too, so timing does not reveal accounts.
    stored = who.password_hash if who else _dummy_hash()
    ok = await hub.verify_password(password, stored)
    if who is None or not ok:
        started = throttle.failed(time.monotonic(), username, address)
        request[DETAIL] = "; ".join(
            ["no such account" if who is None else "wrong password"]
            + [f"lockout of {lk.scope} for {lk.seconds:g} s" for lk in started]
        )
        fail(web.HTTPUnauthorized, "wrong username or password")
    throttle.succeeded(time.monotonic(), username, address)
    token = auth.new_token()
    await hub.add_session(token, who.id, time.time() + SESSION_TTL_S)
    resp = json_response({"username": who.username, "role": who.role})
    set_session_cookie(resp, request, token)
    return resp


@functools.cache
def _dummy_hash() -> str:
    return auth.hash_password("not-a-real-password-just-timing")


async def logout(request: web.Request) -> web.Response:
    token = request.cookies.get(SESSION_COOKIE)
    if token:
        who = await request.app[HUB].session(token)
        if who is not None:
            request[ACTOR] = who.username  # the audit's entry says who logged out
        await request.app[HUB].delete_session(token)
        request.app[HUB].dashboards.end_session(token)  # its room-list streams end with it
    resp = json_response({"ok": True})
    resp.del_cookie(SESSION_COOKIE, path="/")
    return resp


async def me(request: web.Request) -> web.Response:
    """Who is logged in: ``{"username": null}`` without a valid session. It reveals nothing, and
    answering 200 lets a page ask on load without the browser logging a failed request."""
    token = request.cookies.get(SESSION_COOKIE)
    who = None
    if token:
        who = await request.app[HUB].session(token)
    return json_response(
        {"username": who.username if who else None, "role": who.role if who else None}
    )


# -- rooms ---------------------------------------------------------------------------------------


def _links(request: web.Request, room_id: str, tokens: Any) -> dict[str, Any]:
    host, ws = request.host, "wss" if request.secure else "ws"
    return {
        "terminal_ws": f"{ws}://{host}/ws/terminal",
        "agents": [f"haptinet agent --server {ws}://{host} --token {t}" for t in tokens.terminals],
        "status": f"{request.scheme}://{host}/api/rooms/{room_id}?token={tokens.viewer}",
    }


async def create_room(request: web.Request) -> web.Response:
    who = await therapist(request)
    data = await read_body(request)
    try:
        config = RoomConfig.from_json(data)
    except (ConfigError, TypeError) as exc:
        fail(web.HTTPBadRequest, f"bad room config: {exc}")
    hub = request.app[HUB]
    for code in config.patients:
        readers = await hub.writer.call(hub.writer.store.patient_readers, code) if code else ()
        if code and not access.may_read(who, readers):  # another's patient: as if unknown
            fail(web.HTTPBadRequest, f"unknown patient code {code!r}: add the patient first")
    room, tokens = await hub.open_room(config, who.id)
    return json_response(
        {
            "room": hub.room_status(room),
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
    who = await therapist(request)
    hub = request.app[HUB]
    readable = await access.readable_rooms(request, who)
    live = [r for r in await hub.listed_rooms() if readable is None or r["id"] in readable]
    recorded = [r for r in await hub.recorded_rooms() if readable is None or r.id in readable]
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
    return json_response({"live": live, "closed": past})


async def room_events(request: web.Request) -> web.StreamResponse:
    """``/ws/dashboard``: the live room list pushed (server.dash_stream) instead of polled, to
    whoever may read ``GET /api/rooms``."""
    who = await therapist(request)  # 401 before the upgrade, exactly as GET /api/rooms answers
    same_origin(request)
    hub = request.app[HUB]
    token = request.cookies[SESSION_COOKIE]  # therapist() found it

    async def still_valid() -> bool:
        return await hub.session(token) is not None

    # Pushed only the rooms this account may read (server.access: the listings' readers).
    reader = None if who.is_admin else who.id
    return await hub.dashboards.serve(request, token, still_valid, reader)


async def room_status(request: web.Request) -> web.Response:
    rec = room_token(request)
    room_id = request.match_info["room_id"]
    if rec is None or rec.room_id != room_id:
        # No room token for this room: a therapist who may read the room may still look.
        await access.require_room(request, await therapist(request), room_id)
    room = await live_room(request)
    return json_response(request.app[HUB].room_status(room))


async def room_action(request: web.Request) -> web.Response:
    who = await therapist(request)
    await access.require_room(request, who, request.match_info["room_id"])
    data = await read_body(request)
    room = await live_room(request)
    hub = request.app[HUB]
    action = request.match_info["action"]
    # Start and Next wait for the patients' questionnaires unless the therapist says not to.
    skip = data.get("skip_questionnaires") is True
    try:
        if action == "start":
            number = hub.start_trials(room, skip)
            return json_response({"trial": number, "state": room.state.value})
        if action == "next":
            number = hub.next_trial(room, skip)
            return json_response({"trial": number, "state": room.state.value})
        if action == "pause":
            hub.pause(room)
            return json_response({"state": room.state.value})
        if action == "stop":
            sent_s = hub.stop(room, "STOP pressed by the therapist")
            return json_response({"state": room.state.value, "stop_sent_s": sent_s})
        if action == "close":
            hub.close_room(room, "closed by the therapist")
            return json_response({"state": "closed"})
    except RoomError as exc:
        fail(web.HTTPConflict, str(exc))
    fail(web.HTTPNotFound, f"unknown room action {action!r}; use start, next, pause, stop or close")


async def status(request: web.Request) -> web.Response:
    """Server summary. A therapist sees every room; a room token sees its own room only."""
    hub = request.app[HUB]
    rec = room_token(request)
    now = hub.now()
    role = "therapist"
    if rec is not None:
        rooms = hub.room_statuses(now, rec.room_id)
        role = rec.role
    else:
        readable = await access.readable_rooms(request, await therapist(request))
        rooms = [r for r in hub.room_statuses(now) if readable is None or r["id"] in readable]
    return json_response(
        {
            "role": role,
            "slot": rec.slot if rec is not None else None,
            "server_time_s": now,
            "connections": hub.connection_count(),
            "rooms": rooms,
            "room_crashes": hub.crash_count(),
            "tick": hub.tick_stats(),
            # The cluster's live nodes (their public URLs), so a page can reach the others if
            # this one dies; empty when the server runs alone.
            "nodes": await hub.cluster.node_urls() if hub.cluster is not None else [],
        }
    )


# -- links, QR codes, results, questionnaires ------------------------------------------------------


def _room_links(request: web.Request, room_id: str) -> dict[str, Any]:
    tokens = request.app[HUB].join_tokens(room_id)
    if tokens is None:
        fail(web.HTTPNotFound, "no such live room (it may have been closed)")
    # Behind a TLS proxy (server.proxy) the links are the https / wss ones the clients use.
    host, web_s, ws = request.host, request.scheme, "wss" if request.secure else "ws"
    return {
        "terminals": [
            {
                "slot": i,
                "token": t,
                "command": f"haptinet agent --server {ws}://{host} --token {t}",
            }
            for i, t in enumerate(tokens.terminals)
        ],
        "patients": [
            {"slot": i, "token": t, "url": f"{web_s}://{host}/patient?token={t}"}
            for i, t in enumerate(tokens.patients)
        ],
        "viewer": {"token": tokens.viewer, "url": f"{web_s}://{host}/?token={tokens.viewer}"},
        "lab_url": f"{web_s}://{host}/lab?token={tokens.viewer}",
    }


async def share_room(request: web.Request) -> web.Response:
    """``POST /api/rooms/{room_id}/share`` with ``{"username": …}``: the room's therapist (or an
    administrator) lets another therapist see and run the room and read its records."""
    who = await therapist(request)
    room_id = request.match_info["room_id"]
    await access.require_room(request, who, room_id)
    hub = request.app[HUB]
    rec = await hub.room_record(room_id)
    if rec is None:
        fail(web.HTTPNotFound, f"no room {room_id!r}")
    username, readers = await access.share(
        request, who, rec.therapist_id, "room", functools.partial(hub.share_room, room_id)
    )
    return json_response({"room_id": room_id, "shared_with": username, "readers": readers})


async def _readable_room_id(request: web.Request) -> str:
    room_id = request.match_info["room_id"]
    await access.require_room(request, await therapist(request), room_id)
    return room_id


async def room_links(request: web.Request) -> web.Response:
    return json_response(_room_links(request, await _readable_room_id(request)))


async def room_qr(request: web.Request) -> web.Response:
    """A QR code (SVG) of a patient slot's link: the tablet's camera opens the patient view."""
    room_id = await _readable_room_id(request)
    import segno

    links = _room_links(request, room_id)
    try:
        slot = int(request.match_info["slot"])
        url = links["patients"][slot]["url"]
    except (ValueError, IndexError):
        fail(web.HTTPNotFound, "no such patient slot in this room")
    buf = io.BytesIO()
    segno.make(url, error="m").save(buf, kind="svg", scale=6, border=2, dark="#000", light="#fff")
    return web.Response(body=buf.getvalue(), content_type="image/svg+xml")


def add_routes(app: web.Application) -> None:
    r = app.router
    r.add_post("/api/login", login)
    r.add_post("/api/logout", logout)
    r.add_get("/api/me", me)
    r.add_get("/api/status", status)
    r.add_get("/api/rooms", list_rooms)
    r.add_get("/ws/dashboard", room_events)
    r.add_post("/api/rooms", create_room)
    r.add_get("/api/rooms/{room_id}", room_status)
    r.add_get("/api/rooms/{room_id}/links", room_links)
    r.add_get("/api/rooms/{room_id}/results", api_records.room_results)
    r.add_get("/api/rooms/{room_id}/qr/{slot}.svg", room_qr)
    r.add_post("/api/rooms/{room_id}/share", share_room)  # before the actions' pattern
    r.add_post("/api/rooms/{room_id}/{action}", room_action)
    r.add_get("/api/rooms/{room_id}/trials", api_records.room_trials)
    r.add_get("/api/trials/{trial_id}", api_records.trial)
    r.add_get("/api/trials/{trial_id}/csv", api_records.trial_csv)
    r.add_get("/api/patients", api_records.list_patients)
    r.add_post("/api/patients", api_records.add_patient)
    r.add_post("/api/patients/{code}", api_records.edit_patient)
    r.add_post("/api/patients/{code}/erase", api_records.erase_patient)
    r.add_post("/api/patients/{code}/share", api_records.share_patient)
    r.add_get("/api/patients/{code}/export", api_records.export_patient)
    r.add_get("/api/patients/{code}/trials", api_records.patient_trials)
    r.add_post("/api/questionnaire", api_records.questionnaire)
    r.add_get("/api/patients/{code}/csv", api_records.patient_csv)
    r.add_get("/api/audit", audit.audit_log)
    r.add_get("/api/therapists", accounts.list_accounts)
    r.add_post("/api/therapists", accounts.add_account)
    r.add_post("/api/therapists/{username}/password", accounts.reset_password)
    r.add_post("/api/password", accounts.change_password)
    r.add_get("/api/openapi.json", openapi.openapi_json)
