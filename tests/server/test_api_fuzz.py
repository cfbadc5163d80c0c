"""Property-based fuzzing of the HTTP API, driven by its own OpenAPI document (server.openapi).

For every operation, hypothesis draws path parameters (any text), a body from the operation's
schema (its properties with values of their type, or of any JSON type, plus unknown keys) or any
JSON at all, and sends it as a therapist and as an administrator. Whatever comes in, the server
answers without a server error (no 5xx), every refusal is ``{"error": "<sentence>"}``, and it
still serves afterwards. Bounded: a fixed number of examples per operation, derandomized, so a
CI run is the same run every time.
"""

from __future__ import annotations

import http.cookiejar
import json
import time
import urllib.error
import urllib.parse
import urllib.request
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from harness.launch import BENCH_PASSWORD, BENCH_USER, ServerProcess
from server import auth
from server.app import open_records
from server.openapi import OPERATIONS, Operation

ADMIN, ADMIN_PW = "fuzz-admin", "the fuzzing administrator"
#: Operations fuzzed; the public login is fuzzed too (its throttle answers 429, never 5xx).
FUZZED = [op for op in OPERATIONS if op.access not in ("metrics",)]

JSON_VALUES = st.recursive(
    st.none() | st.booleans() | st.integers() | st.floats(allow_nan=False) | st.text(max_size=20),
    lambda inner: (
        st.lists(inner, max_size=4) | st.dictionaries(st.text(max_size=8), inner, max_size=4)
    ),
    max_leaves=12,
)
#: Path parameters: any text, and some that name what exists.
PARAMS = st.lists(
    st.text(min_size=0, max_size=30) | st.sampled_from(["P01", "1", "0"]), min_size=1, max_size=3
)


def _value(schema: dict[str, Any]) -> st.SearchStrategy[Any]:
    if "enum" in schema:
        return st.sampled_from(schema["enum"]) | JSON_VALUES
    kind = schema.get("type")
    typed: st.SearchStrategy[Any] = {
        "string": st.text(max_size=40),
        "boolean": st.booleans(),
        "integer": st.integers(),
        "number": st.floats(allow_nan=False),
    }.get(kind, JSON_VALUES)
    return typed | JSON_VALUES


def body_for(op: Operation) -> st.SearchStrategy[Any]:
    """A body for ``op``: mostly shaped like its schema, sometimes any JSON value at all."""
    schema = op.body or {"type": "object"}
    props: dict[str, Any] = schema.get("properties", {})
    shaped = st.fixed_dictionaries(
        {k: _value(v) for k, v in props.items() if k in schema.get("required", [])},
        optional={
            **{k: _value(v) for k, v in props.items() if k not in schema.get("required", [])},
            "unexpected": JSON_VALUES,
        },
    )
    return st.one_of(shaped, shaped, JSON_VALUES)


class Client:
    def __init__(self, base: str) -> None:
        self.base = base
        jar = http.cookiejar.CookieJar()
        self.opener = urllib.request.build_opener(urllib.request.HTTPCookieProcessor(jar))

    def send(self, method: str, path: str, body: Any = None) -> tuple[int, str, bytes]:
        data = None if method == "GET" else json.dumps(body).encode()
        req = urllib.request.Request(self.base + path, data=data, method=method)
        if data is not None:
            req.add_header("Content-Type", "application/json")
        try:
            with self.opener.open(req, timeout=10) as r:
                return r.status, r.headers.get("Content-Type", ""), r.read()
        except urllib.error.HTTPError as e:
            return e.code, e.headers.get("Content-Type", ""), e.read()

    def login(self, user: str, password: str) -> None:
        status, _, raw = self.send("POST", "/api/login", {"username": user, "password": password})
        assert status == 200, raw


@pytest.fixture(scope="module")
def clients(tmp_path_factory: pytest.TempPathFactory) -> Iterator[dict[str, Client]]:
    data = Path(tmp_path_factory.mktemp("fuzz")) / "server"
    store = open_records(data, None)
    store.add_therapist(ADMIN, auth.hash_password(ADMIN_PW, n=2**10), time.time(), "admin")
    store.close()
    srv = ServerProcess(data)
    try:
        srv.wait_ready_sync()
        therapist, admin = Client(srv.base), Client(srv.base)
        therapist.login(BENCH_USER, BENCH_PASSWORD)
        admin.login(ADMIN, ADMIN_PW)
        # A room and a patient of the therapist's, so that some drawn ids hit something.
        therapist.send("POST", "/api/patients", {"code": "P01"})
        therapist.send("POST", "/api/rooms", {"users": 1, "condition": "solo"})
        yield {"therapist": therapist, "admin": admin}
        # Still serving, and both sessions still valid, after everything it was sent.
        status, _, raw = therapist.send("GET", "/api/status")
        assert status == 200, raw
    finally:
        srv.stop()


def _path(op: Operation, params: list[str]) -> str:
    path, i = op.path, 0
    while "{" in path:
        start, end = path.index("{"), path.index("}")
        value = urllib.parse.quote(params[i % len(params)] or "x", safe="")
        path = path[:start] + value + path[end + 1 :]
        i += 1
    return path


@pytest.mark.parametrize("op", FUZZED, ids=[f"{op.method} {op.path}" for op in FUZZED])
def test_no_input_makes_a_server_error(op: Operation, clients: dict[str, Client]) -> None:
    @settings(
        max_examples=25,
        derandomize=True,
        deadline=None,
        suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow],
        database=None,
    )
    @given(
        who=st.sampled_from(["therapist", "admin"]),
        params=PARAMS,
        body=body_for(op),
    )
    def check(who: str, params: list[str], body: Any) -> None:
        if op.path == "/api/logout" or op.path == "/api/password":
            who = "throwaway"  # these would end or change the fuzzing sessions themselves
        client = clients.get(who) or Client(clients["therapist"].base)
        path = _path(op, params)
        status, ctype, raw = client.send(op.method, path, body)
        assert status < 500, (op.method, path, body, status, raw[:300])
        if "json" in ctype:
            data = json.loads(raw)
            if status >= 400:
                assert isinstance(data.get("error"), str) and data["error"], (path, data)

    check()
