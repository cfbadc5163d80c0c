"""The server's log as a clinic's log collector wants it: one JSON object per line, each naming
the HTTP request it belongs to (``serve --log-format json``; docs/deploy.md).

Every request gets an id: the ``X-Request-Id`` its proxy sent (when it is a plain token), else a
fresh one; the answer carries it back in ``X-Request-Id``, and every log line written while the
request is handled — a WebSocket's for as long as it is open — names it, so a therapist's report
("the STOP at 10:42 answered an error") finds its lines in the proxy's log and in this one.
"""

from __future__ import annotations

import json
import logging
import re
import secrets
from collections.abc import Awaitable, Callable
from contextvars import ContextVar
from datetime import UTC, datetime
from typing import Final

from aiohttp import web

HEADER: Final = "X-Request-Id"
#: The request being handled in this task ("" outside a request).
REQUEST_ID: ContextVar[str] = ContextVar("haptinet_request_id", default="")
#: An id a proxy sent is kept only if it is this (no spaces, quotes or control characters to
#: forge log lines with).
_TOKEN: Final = re.compile(r"[A-Za-z0-9._:-]{1,64}")


@web.middleware
async def request_id_middleware(
    request: web.Request, handler: Callable[[web.Request], Awaitable[web.StreamResponse]]
) -> web.StreamResponse:
    sent = request.headers.get(HEADER, "")
    rid = sent if _TOKEN.fullmatch(sent) else secrets.token_hex(8)
    REQUEST_ID.set(rid)
    try:
        response = await handler(request)
    except web.HTTPException as exc:
        exc.headers[HEADER] = rid
        raise
    if not response.prepared:  # a WebSocket's or a stream's headers went out already
        response.headers[HEADER] = rid
    return response


class JsonFormatter(logging.Formatter):
    """A log record as one line of JSON: time (UTC, ISO 8601), level, logger, message, the
    request id when there is one, and the exception's traceback when there is one."""

    def format(self, record: logging.LogRecord) -> str:
        line: dict[str, object] = {
            "t": datetime.fromtimestamp(record.created, UTC).isoformat(timespec="milliseconds"),
            "level": record.levelname,
            "logger": record.name,
            "message": record.getMessage(),
        }
        rid = REQUEST_ID.get()
        if rid:
            line["request_id"] = rid
        if record.exc_info:
            line["exc"] = self.formatException(record.exc_info)
        return json.dumps(line, ensure_ascii=False)


def configure(level: int, fmt: str) -> None:
    """The root logger for ``haptinet serve``: ``fmt`` "text" (a line for a person) or "json"."""
    handler = logging.StreamHandler()
    if fmt == "json":
        handler.setFormatter(JsonFormatter())
    else:
        handler.setFormatter(logging.Formatter("%(asctime)s %(levelname)s %(name)s: %(message)s"))
    root = logging.getLogger()
    root.handlers[:] = [handler]
    root.setLevel(level)
