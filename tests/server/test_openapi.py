"""``GET /api/openapi.json`` is the API as the router has it: every HTTP route of the API is an
operation of the document and every operation a route, with its access stated."""

from __future__ import annotations

from pathlib import Path

import aiohttp
import pytest

from server.app import make_app
from server.keys import STORE
from server.openapi import OPERATIONS, document
from tests.server.harness import running_server


def test_the_document_and_the_router_list_the_same_operations(tmp_path: Path) -> None:
    app = make_app(tmp_path)
    try:
        routes = {
            (r.method, r.resource.canonical)
            for r in app.router.routes()
            if r.resource is not None
            and r.method != "HEAD"
            and (r.resource.canonical.startswith("/api/") or r.resource.canonical == "/metrics")
        }
    finally:
        app[STORE].close()
    ops = {(op.method, op.path) for op in OPERATIONS}
    assert routes == ops, (sorted(routes - ops), sorted(ops - routes))
    doc = document()
    assert sum(len(v) for v in doc["paths"].values()) == len(OPERATIONS)
    for path, methods in doc["paths"].items():
        for item in methods.values():
            names = {p["name"] for p in item["parameters"]}
            assert all(f"{{{n}}}" in path for n in names)
            assert item["x-haptinet-access"] == "public" or "401" in item["responses"]


@pytest.mark.asyncio
async def test_the_document_is_served_to_anyone(tmp_path: Path) -> None:
    async with running_server(tmp_path) as srv, aiohttp.ClientSession(srv.base) as s:
        r = await s.get("/api/openapi.json")
        assert r.status == 200 and await r.json() == document()
