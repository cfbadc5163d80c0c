"""The audit log on the HTTP side: one entry per state-changing request and per export.

An aiohttp middleware, so no endpoint can forget it: every request that is not a plain read
(any method but GET, HEAD and OPTIONS) and every export (the CSV downloads, the audit log
itself) is written to the records' ``audit`` table (server.records.audit) after its handler
answered, with its outcome — a refused login is as much an entry as a STOP. Who: the therapist
of the session, the role of a room token (``patient``…), or the user name a login tried; from
where: the client address (behind a trusted proxy, the address it forwarded). The entry is on
the records thread before the answer goes out, so an acknowledged action is an audited one.

``GET /api/audit`` lists the entries for an administrator (``?format=csv`` exports them, which is
itself audited); docs/design.md §7.3.
"""

from __future__ import annotations

import logging
import time
from collections.abc import Awaitable, Callable
from typing import Final

from aiohttp import web

from server.api_base import ACTOR, DETAIL, administrator, fail, json_response
from server.keys import HUB
from server.records import AuditEntry

log = logging.getLogger("haptinet.server")

#: (method, route) → the action's name. A state-changing route missing here is still audited,
#: as "<METHOD> <route>"; tests/server/test_audit.py holds every route of the API to a name.
ACTIONS: Final[dict[tuple[str, str], str]] = {
    ("POST", "/api/login"): "login",
    ("POST", "/api/logout"): "logout",
    ("POST", "/api/rooms"): "room.create",
    ("POST", "/api/patients"): "patient.create",
    ("POST", "/api/patients/{code}"): "patient.edit",
    ("POST", "/api/patients/{code}/erase"): "patient.erase",
    ("POST", "/api/questionnaire"): "questionnaire.answer",
    ("GET", "/api/trials/{trial_id}/csv"): "export.trial_csv",
    ("GET", "/api/patients/{code}/csv"): "export.patient_csv",
    ("GET", "/api/patients/{code}/export"): "export.patient_json",
    ("GET", "/api/audit"): "audit.read",
    ("POST", "/api/rooms/{room_id}/share"): "room.share",
    ("POST", "/api/patients/{code}/share"): "patient.share",
    ("POST", "/api/therapists"): "account.create",
    ("POST", "/api/therapists/{username}/password"): "account.password_reset",
    ("POST", "/api/password"): "account.password",
    ("POST", "/api/terminal/physio"): "physio.upload",
    ("POST", "/api/terminal/physio/status"): "physio.status",
}
#: The room actions (``POST /api/rooms/{room_id}/{action}``), by the name in the path.
ROOM_ACTION_ROUTE: Final = "/api/rooms/{room_id}/{action}"
_READS: Final = frozenset({"GET", "HEAD", "OPTIONS"})


def action_of(request: web.Request) -> str | None:
    """The audited action of ``request``, or None for a plain read."""
    info = request.match_info.route.resource
    route = info.canonical if info is not None else request.path
    named = ACTIONS.get((request.method, route))
    if named is not None:
        return named
    if request.method in _READS:
        return None
    if route == ROOM_ACTION_ROUTE:
        return f"room.{request.match_info.get('action', '')}"
    return f"{request.method} {route}"


#: A client's path and names are its own to choose: an entry keeps this much of each.
MAX_FIELD_CHARS: Final = 200


def _target(request: web.Request) -> str:
    # The path's own names (room id, patient code, trial id): pseudonymous by construction.
    return ",".join(f"{k}={v}" for k, v in request.match_info.items() if k != "action")


@web.middleware
async def audit_middleware(
    request: web.Request, handler: Callable[[web.Request], Awaitable[web.StreamResponse]]
) -> web.StreamResponse:
    action = action_of(request)
    if action is None:
        return await handler(request)
    status = 500
    try:
        response = await handler(request)
        status = response.status
        return response
    except web.HTTPException as exc:
        status = exc.status
        raise
    finally:
        n = MAX_FIELD_CHARS
        entry = AuditEntry(
            t_s=time.time(),
            actor=request.get(ACTOR, "-")[:n],
            action=action[:n],
            target=_target(request)[:n],
            address=(request.remote or "")[:n],
            status=status,
            detail=request.get(DETAIL, "")[:n],
        )
        writer = request.app[HUB].writer
        # The operator's log hears it too (``serve -v``; with --log-format json, under the
        # request's id: server.request_log).
        log.info(
            "%s by %s on %s from %s: %d %s",
            entry.action, entry.actor, entry.target or "-", entry.address, status, entry.detail,
        )  # fmt: skip
        try:
            await writer.call(writer.store.add_audit, entry)
        except Exception:  # the action happened; its entry must at least reach the log
            log.exception("audit entry not written: %s", entry)


async def audit_log(request: web.Request) -> web.Response:
    """``GET /api/audit[?since=S&until=S&limit=N&format=csv]``: administrators only."""
    await administrator(request)
    q = request.query
    try:
        since = float(q["since"]) if "since" in q else None
        until = float(q["until"]) if "until" in q else None
        limit = int(q.get("limit", "1000"))
    except ValueError:
        fail(web.HTTPBadRequest, "since and until are Unix times, limit an integer")
    writer = request.app[HUB].writer
    if q.get("format") == "csv":
        text = await writer.call(writer.store.audit_csv, since, until)
        return web.Response(
            text=text,
            content_type="text/csv",
            headers={"Content-Disposition": 'attachment; filename="haptinet-audit.csv"'},
        )
    entries = await writer.call(writer.store.list_audit, since, until, max(1, min(limit, 10_000)))
    return json_response({"entries": [e.__dict__ for e in entries]})
