"""The JSON log and its request ids (server.request_log)."""

from __future__ import annotations

import io
import json
import logging
import sys
from collections.abc import Iterator
from pathlib import Path

import aiohttp
import pytest

from server.request_log import HEADER, JsonFormatter, configure
from tests.server.harness import PASSWORD, USER, running_server


@pytest.fixture
def json_log() -> Iterator[io.StringIO]:
    """The server's loggers written as JSON lines into a buffer, formatted as they are emitted
    (the request id is read then, in the handler's context)."""
    buf = io.StringIO()
    handler = logging.StreamHandler(buf)
    handler.setFormatter(JsonFormatter())
    logger = logging.getLogger("haptinet.server")
    old_level = logger.level
    logger.addHandler(handler)
    logger.setLevel(logging.INFO)
    try:
        yield buf
    finally:
        logger.removeHandler(handler)
        logger.setLevel(old_level)


def _lines(buf: io.StringIO) -> list[dict[str, object]]:
    return [json.loads(line) for line in buf.getvalue().splitlines()]


@pytest.mark.asyncio
async def test_every_answer_names_its_request_and_the_log_lines_of_it_do_too(
    tmp_path: Path, json_log: io.StringIO
) -> None:
    async with running_server(tmp_path) as srv, aiohttp.ClientSession(srv.base) as s:
        # The proxy's id is kept; a forged one (quotes and spaces to fake JSON with) is not.
        r = await s.post(
            "/api/login",
            json={"username": USER, "password": "wrong one"},
            headers={HEADER: "proxy-7f3a"},
        )
        assert r.status == 401 and r.headers[HEADER] == "proxy-7f3a"
        r = await s.get("/api/me", headers={HEADER: 'x", "level": "ERROR'})
        forged = r.headers[HEADER]
        assert r.status == 200 and len(forged) == 16 and int(forged, 16) >= 0
        r1, r2 = await s.get("/api/me"), await s.get("/api/me")
        assert r1.headers[HEADER] != r2.headers[HEADER]  # fresh ones differ
        r = await s.post("/api/login", json={"username": USER, "password": PASSWORD})
        assert r.status == 200
        ok_id = r.headers[HEADER]
    lines = _lines(json_log)
    failed = [x for x in lines if str(x["message"]).startswith("login by ther")]
    assert [x["request_id"] for x in failed] == ["proxy-7f3a", ok_id]
    assert ": 401 wrong password" in str(failed[0]["message"])
    assert all(x["logger"] == "haptinet.server" and x["level"] == "INFO" for x in failed)
    assert all(str(x["t"]).endswith("+00:00") for x in failed)


def test_a_line_outside_a_request_has_no_id_and_an_exception_its_traceback() -> None:
    log = logging.getLogger("test.request_log")
    try:
        raise ValueError("disk full")
    except ValueError:
        record = log.makeRecord(log.name, logging.ERROR, __file__, 1, "write failed: %s", ("x",),
                                sys.exc_info())  # fmt: skip
    line = json.loads(JsonFormatter().format(record))
    assert line["message"] == "write failed: x" and line["level"] == "ERROR"
    assert "request_id" not in line
    assert "ValueError: disk full" in str(line["exc"])


def test_configure_sets_one_handler_of_the_chosen_format() -> None:
    root = logging.getLogger()
    handlers, level = root.handlers[:], root.level
    try:
        configure(logging.WARNING, "json")
        assert len(root.handlers) == 1 and isinstance(root.handlers[0].formatter, JsonFormatter)
        assert root.level == logging.WARNING
        configure(logging.INFO, "text")
        assert not isinstance(root.handlers[0].formatter, JsonFormatter)
    finally:
        root.handlers[:] = handlers
        root.setLevel(level)
