"""Browser tests in Debian's Chromium through Playwright (never ``playwright install``).

Fixtures: ``server`` (a ``haptinet serve`` process on loopback with a therapist login),
``api`` (a logged-in JSON client for setting up rooms), ``page`` (a fresh Chromium page whose
console errors and page errors fail the test), ``agents`` (simulated device agents), and
``shot`` (save a screenshot under ``artifacts/screenshots/`` — test artefacts, not committed).
A missing browser is a failure that says how to install it (``make test`` does), never a skip.
"""

from __future__ import annotations

import http.cookiejar
import json
import os
import subprocess
import urllib.error
import urllib.request
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import pytest

from harness.launch import BENCH_PASSWORD, BENCH_USER, ServerProcess, start_agent

CHROMIUM = Path(os.environ.get("HAPTINET_CHROMIUM", "/usr/bin/chromium"))
CHROMIUM_FLAGS = [
    "--headless",
    "--no-sandbox",
    "--disable-gpu",
    "--disable-background-networking",
    "--disable-component-update",
    "--disable-sync",
    "--no-first-run",
]
SCREENSHOTS = Path(__file__).resolve().parents[2] / "artifacts" / "screenshots"
USER, PASSWORD = BENCH_USER, BENCH_PASSWORD


# Module scope, not session: sync Playwright keeps an event loop running in this thread while it
# is open, and pytest-asyncio tests collected after it would refuse to start their own.
@pytest.fixture(scope="module")
def browser() -> Iterator[Any]:
    try:
        from playwright.sync_api import sync_playwright
    except ImportError as exc:  # pragma: no cover - dev extra missing
        pytest.fail(f"playwright is not installed (make setup): {exc}")
    if not CHROMIUM.exists():
        pytest.fail(f"no Chromium at {CHROMIUM} (make test installs it: scripts/system-packages)")
    with sync_playwright() as pw:
        b = pw.chromium.launch(executable_path=str(CHROMIUM), args=CHROMIUM_FLAGS)
        yield b
        b.close()


class Api:
    """A small synchronous JSON client with a cookie jar (logged in as the therapist)."""

    def __init__(self, base: str) -> None:
        self.base = base
        self.jar = http.cookiejar.CookieJar()
        self.opener = urllib.request.build_opener(urllib.request.HTTPCookieProcessor(self.jar))

    def call(
        self,
        method: str,
        path: str,
        body: Any = None,
        headers: dict[str, str] | None = None,
        timeout: float = 10.0,
    ) -> tuple[int, Any]:
        data = None if body is None else json.dumps(body).encode()
        req = urllib.request.Request(self.base + path, data=data, method=method)
        if data is not None:
            req.add_header("Content-Type", "application/json")
        for k, v in (headers or {}).items():
            req.add_header(k, v)
        try:
            with self.opener.open(req, timeout=timeout) as r:
                raw = r.read()
                ctype = r.headers.get("Content-Type", "")
                return r.status, json.loads(raw) if "json" in ctype else raw.decode()
        except urllib.error.HTTPError as e:
            raw = e.read()
            try:
                return e.code, json.loads(raw)
            except ValueError:
                return e.code, raw.decode()

    def login(self) -> None:
        status, body = self.call("POST", "/api/login", {"username": USER, "password": PASSWORD})
        assert status == 200, body

    def room(self, **config: Any) -> dict[str, Any]:
        status, body = self.call("POST", "/api/rooms", config)
        assert status == 201, body
        result: dict[str, Any] = body
        return result


@pytest.fixture
def server(tmp_path: Path) -> Iterator[ServerProcess]:
    srv = ServerProcess(tmp_path / "server")
    try:
        srv.wait_ready_sync()
        yield srv
    finally:
        srv.stop()


@pytest.fixture
def api(server: ServerProcess) -> Api:
    a = Api(server.base)
    a.login()
    return a


@pytest.fixture
def agents(server: ServerProcess, tmp_path: Path) -> Iterator[Callable[..., list[Any]]]:
    started: list[subprocess.Popen[bytes]] = []

    def start(tokens: list[str], seed: int = 3) -> list[subprocess.Popen[bytes]]:
        procs = [
            start_agent(server.ws_base, tok, f"sim:seed={seed},member={i}", tmp_path / f"agent{i}")
            for i, tok in enumerate(tokens)
        ]
        started.extend(procs)
        return procs

    yield start
    for p in started:
        if p.poll() is None:
            p.terminate()
    for p in started:
        try:
            p.wait(10)
        except subprocess.TimeoutExpired:
            p.kill()


@pytest.fixture
def page(browser: Any) -> Iterator[Any]:
    context = browser.new_context(viewport={"width": 1280, "height": 860}, accept_downloads=True)
    pg = context.new_page()
    errors: list[str] = []
    pg.on(
        "console",
        lambda m: errors.append(f"console.{m.type}: {m.text}") if m.type == "error" else None,
    )
    pg.on("pageerror", lambda e: errors.append(f"pageerror: {e}"))
    allowed: list[str] = []
    #: A test that provokes a refusal on purpose (a wrong password → 401) lists the console
    #: line Chromium logs for it, e.g. ``page.allowed_errors.append("status of 401")``.
    pg.allowed_errors = allowed  # type: ignore[attr-defined]
    yield pg
    context.close()
    unexpected = [e for e in errors if not any(a in e for a in allowed)]
    assert not unexpected, unexpected


DOCS = Path(__file__).resolve().parents[2] / "docs"


@pytest.fixture
def shot() -> Callable[..., Path]:
    """``shot(page, name, docs=None)``: a screenshot under artifacts/screenshots/. With
    ``docs="dashboard.png"`` and ``HAPTINET_DOC_SCREENSHOTS=1`` (``make screenshots``) it also
    refreshes the README's picture; a normal test run never touches tracked files."""
    SCREENSHOTS.mkdir(parents=True, exist_ok=True)

    def save(pg: Any, name: str, docs: str | None = None, full_page: bool = True) -> Path:
        path = SCREENSHOTS / f"{name}.png"
        pg.screenshot(path=str(path), full_page=full_page)
        if docs and os.environ.get("HAPTINET_DOC_SCREENSHOTS") == "1":
            pg.screenshot(path=str(DOCS / docs), full_page=False)
        return path

    return save
