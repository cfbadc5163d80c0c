"""What every endpoint of the JSON HTTP API shares: its errors, JSON bodies and credentials.

Every endpoint needs a credential: a therapist's session cookie, or — for the read-only room
status only — that room's viewer or patient token (``Authorization: Bearer …`` or ``?token=``).
The dashboard's push stream (``/ws/dashboard``) needs what ``GET /api/rooms`` needs, the session
cookie, and an ``Origin`` of this server when a browser sends one.
State-changing requests must be ``application/json`` (a cross-site form cannot send that without a
CORS preflight, which this server never grants), and the session cookie is ``SameSite=Strict``.
Errors are ``{"error": "…"}`` with a status that says what kind.
"""

from __future__ import annotations

from typing import Any, Final, NoReturn
from urllib.parse import urlsplit

import orjson
from aiohttp import web

from server.keys import HUB
from server.records import Therapist, TokenRecord
from server.room import Room

SESSION_COOKIE = "haptinet_session"
#: Request keys the audit log reads (server.audit): who acted — set here when a session or a
#: room token is resolved, by the login for the name it tried — and a word on the outcome.
ACTOR: Final = web.RequestKey("audit_actor", str)
DETAIL: Final = web.RequestKey("audit_detail", str)
SESSION_TTL_S = 12 * 3600.0
MAX_BODY_BYTES = 64 * 1024


def fail(status: type[web.HTTPException], message: str) -> NoReturn:
    raise status(text=orjson.dumps({"error": message}).decode(), content_type="application/json")


def json_response(data: Any, status: int = 200) -> web.Response:
    return web.Response(
        body=orjson.dumps(data, option=orjson.OPT_SERIALIZE_NUMPY),
        status=status,
        content_type="application/json",
    )


async def read_body(request: web.Request) -> dict[str, Any]:
    if request.content_type != "application/json":
        fail(web.HTTPUnsupportedMediaType, "send the request body as application/json")
    raw = await request.read()
    if len(raw) > MAX_BODY_BYTES:
        fail(web.HTTPRequestEntityTooLarge, f"body over {MAX_BODY_BYTES} bytes")
    try:
        data = orjson.loads(raw or b"{}")
    except orjson.JSONDecodeError as exc:
        fail(web.HTTPBadRequest, f"not valid JSON: {exc}")
    if not isinstance(data, dict):
        fail(web.HTTPBadRequest, "the body must be a JSON object")
    return data


async def therapist(request: web.Request) -> Therapist:
    """The logged-in therapist, or 401."""
    token = request.cookies.get(SESSION_COOKIE)
    if not token:
        fail(web.HTTPUnauthorized, "log in first")
    who = await request.app[HUB].session(token)
    if who is None:
        fail(web.HTTPUnauthorized, "your session has expired: log in again")
    request[ACTOR] = who.username
    return who


async def administrator(request: web.Request) -> Therapist:
    """The logged-in administrator: 401 without a session, 403 for a therapist's."""
    who = await therapist(request)
    if not who.is_admin:
        fail(web.HTTPForbidden, "only an administrator may do this")
    return who


def set_session_cookie(resp: web.StreamResponse, request: web.Request, token: str) -> None:
    """The session cookie of a login (or of a password change, which renews the session)."""
    resp.set_cookie(
        SESSION_COOKIE,
        token,
        max_age=int(SESSION_TTL_S),
        httponly=True,
        samesite="Strict",
        path="/",
        secure=request.secure,  # behind a TLS proxy (server.proxy): the browser's https
    )


def same_origin(request: web.Request) -> None:
    """403 unless the request carries no ``Origin`` (not a browser) or this server's own. For
    WebSocket handshakes, which are not held to CORS: a page on another site must not open one
    with the therapist's cookie."""
    origin = request.headers.get("Origin")
    if origin is not None and urlsplit(origin).netloc != request.host:
        fail(web.HTTPForbidden, "this stream opens from this server's own pages only")


def room_token(request: web.Request) -> TokenRecord | None:
    header = request.headers.get("Authorization", "")
    token = header[7:] if header.startswith("Bearer ") else request.query.get("token", "")
    rec = request.app[HUB].lookup_token(token) if token else None
    if rec is not None:
        request[ACTOR] = f"{rec.role}:{rec.room_id}/{rec.slot}"
    return rec


async def live_room(request: web.Request) -> Room:
    room = request.app[HUB].live_room(request.match_info["room_id"])
    if room is None:
        fail(web.HTTPNotFound, "no such live room (it may have been closed)")
    return room
