"""The HTTP API as an OpenAPI 3.1 document, served at ``GET /api/openapi.json``.

One table, :data:`OPERATIONS`: each endpoint's method, path, who may call it, its request body
and its answers. tests/server/test_openapi.py holds it to the router (every route of the API
is here and nothing else is), and the access tests walk it (tests/server/test_api.py: nothing
but the public operations answers without a credential). The WebSocket endpoints are
docs/protocol.md's (terminals, patient pages, viewers) and docs/web.md's (``/ws/dashboard``).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Final, Literal

from aiohttp import web

from server.api_base import json_response

Access = Literal[
    "public",
    "session",
    "admin",
    "session_or_room_token",
    "patient_token",
    "terminal_token",
    "metrics",
]

_OBJ: Final = {"type": "object"}
_NOTES: Final = {"type": "object", "properties": {"notes": {"type": "string"}},
                 "required": ["notes"], "additionalProperties": False}  # fmt: skip
_SHARE: Final = {"type": "object", "required": ["username"],
                 "properties": {"username": {"type": "string"}}}  # fmt: skip


@dataclass(frozen=True)
class Operation:
    method: str
    path: str
    summary: str
    access: Access
    body: dict[str, Any] | None = None
    #: Status codes besides the success one and the access refusals.
    answers: tuple[int, ...] = ()
    ok: int = 200
    produces: str = "application/json"


OPERATIONS: Final[tuple[Operation, ...]] = (
    Operation("POST", "/api/login", "log in: a session cookie (throttled: 429 + Retry-After)",
              "public", {"type": "object", "required": ["username", "password"],
                         "properties": {"username": {"type": "string"},
                                        "password": {"type": "string"}}}, (400, 401, 429)),
    Operation("POST", "/api/logout", "end the session", "public", _OBJ),
    Operation("GET", "/api/me", "who is logged in ({username: null} without a session)", "public"),
    Operation("GET", "/api/openapi.json", "this document", "public"),
    Operation("GET", "/api/status", "server summary (a room token: its room only)",
              "session_or_room_token"),
    Operation("GET", "/api/rooms", "live and closed rooms", "session"),
    Operation("POST", "/api/rooms", "create a room: its join tokens and links", "session",
              _OBJ, (400,), ok=201),
    Operation("GET", "/api/rooms/{room_id}", "a live room's status", "session_or_room_token",
              answers=(404,)),
    Operation("GET", "/api/rooms/{room_id}/links", "join links and commands", "session",
              answers=(404,)),
    Operation("GET", "/api/rooms/{room_id}/results", "results per phase", "session",
              answers=(404,)),
    Operation("GET", "/api/rooms/{room_id}/qr/{slot}.svg", "a patient link's QR code", "session",
              answers=(404,), produces="image/svg+xml"),
    Operation("POST", "/api/rooms/{room_id}/share",
              "let another therapist see and run the room (its therapist or an administrator)",
              "session", _SHARE, (400, 403, 404)),
    Operation("POST", "/api/rooms/{room_id}/{action}",
              "start | next | pause | stop (motors off now) | close", "session",
              {"type": "object", "properties": {"skip_questionnaires": {"type": "boolean"}}},
              (404, 409)),
    Operation("GET", "/api/rooms/{room_id}/trials", "a room's recorded trials", "session",
              answers=(404,)),
    Operation("GET", "/api/trials/{trial_id}", "a trial and its metrics", "session",
              answers=(400, 404)),
    Operation("GET", "/api/trials/{trial_id}/csv", "a trial's 100 Hz log (audited)", "session",
              answers=(400, 404), produces="text/csv"),
    Operation("GET", "/api/patients", "the pseudonymous patients", "session"),
    Operation("POST", "/api/patients", "add a patient (a code, never a name)", "session",
              {"type": "object", "required": ["code"],
               "properties": {"code": {"type": "string"}, "notes": {"type": "string"}}},
              (400, 409), ok=201),
    Operation("POST", "/api/patients/{code}", "edit a patient's notes", "session", _NOTES,
              (400, 404)),
    Operation("POST", "/api/patients/{code}/erase", "erase every record of a patient",
              "admin", {"type": "object", "required": ["confirm"],
                        "properties": {"confirm": {"type": "string"}}}, (400, 404)),
    Operation("POST", "/api/patients/{code}/share",
              "let another therapist read the patient (their therapist or an administrator)",
              "session", _SHARE, (400, 403, 404)),
    Operation("GET", "/api/patients/{code}/export", "everything about a patient (audited)",
              "session", answers=(404,)),
    Operation("GET", "/api/patients/{code}/trials", "a patient's history", "session",
              answers=(404,)),
    Operation("GET", "/api/patients/{code}/csv", "a patient's trials as CSV (audited)",
              "session", answers=(404,), produces="text/csv"),
    Operation("POST", "/api/questionnaire", "a patient's answers after a phase",
              "patient_token", _OBJ, (400, 409), ok=201),
    Operation("POST", "/api/terminal/physio",
              "a terminal's physiological recording of a trial (multipart: summary, file)",
              "terminal_token", None, (400, 403, 404, 413, 415), ok=201),
    Operation("POST", "/api/terminal/physio/status",
              "a terminal's LSL streams, found and missing, before trials", "terminal_token",
              {"type": "object", "properties": {"streams": {"type": "array"},
                                                "missing": {"type": "array"}}}, (400, 403)),
    Operation("GET", "/api/trials/{trial_id}/physio",
              "a trial's physiological recordings and their report", "session",
              answers=(400, 404)),
    Operation("GET", "/api/audit", "the audit log (?format=csv, since, until, limit)", "admin",
              answers=(400,)),
    Operation("GET", "/api/therapists", "the accounts and their roles", "admin"),
    Operation("POST", "/api/therapists", "create an account", "admin",
              {"type": "object", "required": ["username", "password"],
               "properties": {"username": {"type": "string"}, "password": {"type": "string"},
                              "role": {"enum": ["therapist", "admin"]}}}, (400, 409), ok=201),
    Operation("POST", "/api/therapists/{username}/password",
              "reset an account's password (its sessions end)", "admin",
              {"type": "object", "required": ["password"],
               "properties": {"password": {"type": "string"}}}, (400, 404)),
    Operation("POST", "/api/password", "change one's own password (other sessions end)",
              "session", {"type": "object", "required": ["old_password", "new_password"],
                          "properties": {"old_password": {"type": "string"},
                                         "new_password": {"type": "string"}}}, (400, 403)),
    Operation("GET", "/metrics", "Prometheus metrics (404 when off)", "metrics", answers=(404,),
              produces="text/plain"),
)  # fmt: skip

_SECURITY: Final[dict[Access, list[dict[str, list[str]]]]] = {
    "public": [],
    "session": [{"session": []}],
    "admin": [{"session": []}],
    "session_or_room_token": [{"session": []}, {"roomToken": []}],
    "patient_token": [{"roomToken": []}],
    "terminal_token": [{"roomToken": []}],
    "metrics": [{"metricsToken": []}],
}


def document() -> dict[str, Any]:
    paths: dict[str, dict[str, Any]] = {}
    for op in OPERATIONS:
        params = [
            {"name": part[1:-1], "in": "path", "required": True, "schema": {"type": "string"}}
            for part in op.path.replace(".svg", "").split("/")
            if part.startswith("{") and part.endswith("}")
        ]
        responses: dict[str, Any] = {
            str(op.ok): {"description": "done", "content": {op.produces: {}}},
        }
        if op.access != "public":
            responses["401"] = {"description": "no valid credential"}
        if op.access == "admin":
            responses["403"] = {"description": "not an administrator"}
        for code in op.answers:
            responses[str(code)] = {"description": "refused: see the error's sentence"}
        item: dict[str, Any] = {
            "summary": op.summary,
            "operationId": f"{op.method.lower()} {op.path}",
            "security": _SECURITY[op.access],
            "x-haptinet-access": op.access,
            "parameters": params,
            "responses": responses,
        }
        if op.body is not None:
            item["requestBody"] = {
                "required": True,
                "content": {"application/json": {"schema": op.body}},
            }
        paths.setdefault(op.path, {})[op.method.lower()] = item
    return {
        "openapi": "3.1.0",
        "info": {"title": "HaptiNet server API", "version": "1"},
        "paths": paths,
        "components": {
            "securitySchemes": {
                "session": {"type": "apiKey", "in": "cookie", "name": "haptinet_session"},
                "roomToken": {"type": "http", "scheme": "bearer"},
                "metricsToken": {"type": "http", "scheme": "bearer"},
            }
        },
    }


async def openapi_json(request: web.Request) -> web.Response:
    del request
    return json_response(document())
