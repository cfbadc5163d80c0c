"""The 3D lab view in Chromium: meshcat draws the room, updates arrive, a bad link says so."""

from __future__ import annotations

import json
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import pytest

DOCS_SHOT = Path(__file__).resolve().parents[2] / "docs" / "lab.png"


def _wait_state(api: Any, rid: str, states: tuple[str, ...], timeout_s: float = 30.0) -> None:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        status, body = api.call("GET", f"/api/rooms/{rid}")
        assert status == 200, body
        if body["state"] in states:
            return
        time.sleep(0.2)
    raise AssertionError(f"room {rid} never reached {states}")


def test_lab_view_draws_a_running_trial(
    page: Any, server: Any, api: Any, agents: Callable[..., list[Any]], shot: Any
) -> None:
    # A trial far longer than the test's waits: on a loaded machine the browser may take many
    # seconds to load the viewer, and a trial that ended meanwhile stops sending transforms.
    room = api.room(users=3, condition="haptic", predictor="cvmp", seconds=300, countdown_s=0)
    rid = room["room"]["id"]
    agents(room["tokens"]["terminals"])
    _wait_state(api, rid, ("ready",))
    status, body = api.call("POST", f"/api/rooms/{rid}/start", {})
    assert status == 200, body
    _wait_state(api, rid, ("running",))

    page.goto(f"{server.base}/lab?token={room['tokens']['viewer']}")
    page.wait_for_function("window.labStats && window.labStats.connected", timeout=15000)
    webgl = page.evaluate("window.labStats.webgl")
    page.wait_for_function("window.labStats.binary > 60", timeout=15000)
    first = page.evaluate("window.labStats.binary")
    # Transforms keep coming during the trial (waited for, not counted in a fixed window).
    page.wait_for_function("(n) => window.labStats.binary > n + 20", arg=first, timeout=15000)
    page.wait_for_function("window.labStats.lab && window.labStats.lab.trial === 1", timeout=10000)
    assert "Trial 1" in page.inner_text("#trial")
    assert "Terminal 3" in page.inner_text("#legend")
    if webgl:
        # The viewer's own scene graph moves: a handle's position changes over time. Waited for
        # (a busy browser may draw nothing new in a given 0.8 s), not sampled at a fixed delay.
        handle = "window.labPosition('/haptinet/terminal/0/handle')"
        a = page.evaluate(handle)
        assert a is not None
        page.wait_for_function(
            f"(a) => {{ const b = {handle}; return b !== null && JSON.stringify(b) !== a; }}",
            arg=json.dumps(a, separators=(",", ":")),
            timeout=20000,
        )
        assert page.evaluate("window.labPosition('/haptinet/target')")[3] is True
    else:  # pragma: no cover - depends on the browser build
        pytest.fail("no WebGL in this Chromium: the page degrades, but the 3D view is untested")
    shot(page, "lab", docs="lab.png", full_page=False)


def test_lab_view_with_a_bad_token_says_so(page: Any, server: Any) -> None:
    page.allowed_errors.append("WebSocket")  # Chromium may log the server-closed socket
    page.goto(f"{server.base}/lab?token={'x' * 43}")
    page.wait_for_selector("#message:not([hidden])", timeout=10000)
    assert "not valid" in page.inner_text("#message-text")
    assert page.evaluate("window.labStats.error.code") == "auth"
    assert page.evaluate("window.labStats.binary") == 0


def test_lab_view_without_a_token(page: Any, server: Any) -> None:
    page.goto(f"{server.base}/lab")
    page.wait_for_selector("#message:not([hidden])", timeout=10000)
    assert "token" in page.inner_text("#message-text")
