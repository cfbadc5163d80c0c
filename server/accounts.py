"""Accounts over the HTTP API: an administrator lists and creates accounts and resets a
forgotten password; every account changes its own (docs/design.md §7.3).

A new password ends every session of the account (a reset: all of them, so whoever knew the old
one is logged out; one's own change: every session but the one that made it). Passwords are
hashed on the records' thread (scrypt is slow on purpose), never on the event loop; the audit
log records who changed whose password, never the password.
"""

from __future__ import annotations

import time

from aiohttp import web

from server import auth
from server.api_base import (
    DETAIL,
    SESSION_COOKIE,
    SESSION_TTL_S,
    administrator,
    fail,
    json_response,
    read_body,
    set_session_cookie,
    therapist,
)
from server.keys import HUB
from server.records import RecordsError, Therapist
from server.records.model import ROLES


def _account(t: Therapist) -> dict[str, object]:
    return {"username": t.username, "role": t.role, "created_s": t.created_s}


async def _hashed(request: web.Request, password: object) -> str:
    if not isinstance(password, str):
        fail(web.HTTPBadRequest, "the password must be a string")
    try:
        return await request.app[HUB].writer.call(auth.hash_password, password)
    except ValueError as exc:  # too short or too long
        fail(web.HTTPBadRequest, str(exc))


async def list_accounts(request: web.Request) -> web.Response:
    """``GET /api/therapists``: every account and its role (administrators only)."""
    await administrator(request)
    w = request.app[HUB].writer
    accounts = await w.call(w.store.list_therapists)
    return json_response({"therapists": [_account(t) for t in accounts]})


async def add_account(request: web.Request) -> web.Response:
    """``POST /api/therapists`` with ``{"username", "password", "role"?}`` (administrators)."""
    await administrator(request)
    data = await read_body(request)
    username, role = data.get("username"), data.get("role", "therapist")
    if not isinstance(username, str) or role not in ROLES:
        fail(web.HTTPBadRequest, f"send a username and a password; role is one of {ROLES}")
    hashed = await _hashed(request, data.get("password"))
    w = request.app[HUB].writer
    try:
        t = await w.call(w.store.add_therapist, username, hashed, time.time(), role)
    except RecordsError as exc:
        fail(web.HTTPConflict if "already exists" in str(exc) else web.HTTPBadRequest, str(exc))
    request[DETAIL] = f"account {username!r} ({role}) created"
    return json_response(_account(t), status=201)


async def reset_password(request: web.Request) -> web.Response:
    """``POST /api/therapists/{username}/password`` with ``{"password"}``: an administrator sets
    a forgotten password; every session of that account ends."""
    await administrator(request)
    username = request.match_info["username"]
    hashed = await _hashed(request, (await read_body(request)).get("password"))
    w = request.app[HUB].writer
    target = await w.call(w.store.therapist, username)
    if target is None:
        fail(web.HTTPNotFound, f"no account {username!r}")
    await w.call(w.store.set_password, username, hashed)
    ended = await w.call(w.store.delete_sessions, target.id)
    request[DETAIL] = f"password of {username!r} reset; {ended} session(s) ended"
    return json_response({"username": username, "sessions_ended": ended})


async def change_password(request: web.Request) -> web.Response:
    """``POST /api/password`` with ``{"old_password", "new_password"}``: one's own password; the
    account's other sessions end, this one goes on."""
    who = await therapist(request)
    data = await read_body(request)
    old = data.get("old_password")
    hub = request.app[HUB]
    if not isinstance(old, str) or not await hub.verify_password(old, who.password_hash):
        fail(web.HTTPForbidden, "the current password is wrong: nothing changed")
    hashed = await _hashed(request, data.get("new_password"))
    w = hub.writer
    await w.call(w.store.set_password, who.username, hashed)
    ended = await w.call(w.store.delete_sessions, who.id)
    # This session was among them: it goes on under a fresh token, as a login would give.
    token = auth.new_token()
    await hub.add_session(token, who.id, time.time() + SESSION_TTL_S)
    hub.dashboards.end_session(request.cookies[SESSION_COOKIE])
    others = max(0, ended - 1)
    request[DETAIL] = f"own password changed; {others} other session(s) ended"
    resp = json_response({"username": who.username, "other_sessions_ended": others})
    set_session_cookie(resp, request, token)
    return resp
