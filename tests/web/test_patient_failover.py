"""Acceptance (issue 16, part 2), the patient page in a real browser: its room survives its
server. A lone server SIGKILLed mid-trial and started again on the same data directory: the page
reconnects by itself with its token. A cluster node SIGKILLed mid-trial: the page (loaded from
that node) finds the node that adopted the room and moves there. Either way it shows the next
trial as it runs and the questionnaire after it, whose answers reach the records (so the page's
own requests, not only its socket, reach the room's server)."""

from __future__ import annotations

import os
import signal
import subprocess
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest

from tests.server.cluster import redis_and_postgres, require_modules

require_modules("redis", "psycopg")

from harness.launch import ServerProcess, start_agent  # noqa: E402 (after the dependency check)
from tests.server.cluster.services import (  # noqa: E402
    PostgresService,
    RedisService,
)
from tests.web.conftest import Api  # noqa: E402
from tests.web.test_dashboard import login  # noqa: E402
from tests.web.test_patient import _answer_by_keyboard  # noqa: E402
from tests.web.test_room_feed import wait_live  # noqa: E402

#: One solo phase of one trial: the trial the server dies in is run again, and its end ends the
#: phase, so the questionnaire follows it.
ROOM = {
    "users": 1,
    "condition": "solo",
    "seconds": 4.0,
    "countdown_s": 0.5,
    "plan": [{"phase": "training", "condition": "solo", "trials": 1}],
}
#: The issue's bound for a failover (the agents'); the page is held to it too.
FAILOVER_S = 10.0
#: A lone server is away this long: several of the page's reconnect attempts (0.5 s doubling).
OUTAGE_S = 1.5
#: What Chromium logs when a WebSocket cannot connect to a dead server: expected here.
DEAD_SERVER_ERRORS = ["WebSocket connection to", "ERR_CONNECTION_REFUSED"]


@pytest.fixture(scope="module")
def services() -> Iterator[tuple[RedisService, PostgresService]]:
    with redis_and_postgres() as services:
        yield services


def _wait(predicate: Any, timeout_s: float, what: str) -> None:
    deadline = time.monotonic() + timeout_s
    while not predicate():
        assert time.monotonic() < deadline, f"timed out waiting for {what}"
        time.sleep(0.1)


def _connected(api: Api, room_id: str) -> bool:
    code, st = api.call("GET", f"/api/rooms/{room_id}")
    return code == 200 and all(t["connected"] for t in st["terminals"])


def _start(api: Api, room_id: str) -> int:
    code, body = api.call("POST", f"/api/rooms/{room_id}/start", {})
    assert code == 200, body
    number: int = body["trial"]
    return number


def _running_trial(page: Any, number: int, timeout_ms: int) -> None:
    page.wait_for_function(
        "(n) => window.haptinet.page.lastRun && window.haptinet.page.lastRun.trial === n",
        arg=number,
        timeout=timeout_ms,
    )


def _answers_reach_the_records(page: Any, api: Api, room_id: str) -> None:
    """The phase ended: the page asks (a solo phase: two questions) and its answers are
    stored."""
    page.locator("#quest").wait_for(state="visible", timeout=20_000)
    assert page.locator("#quest fieldset").count() == 2
    _answer_by_keyboard(page, [4, 2])
    page.locator("#quest-thanks").wait_for(state="visible", timeout=5000)
    code, results = api.call("GET", f"/api/rooms/{room_id}/results")
    assert code == 200, results
    stored = [q for ph in results["phases"] for q in ph.get("questionnaires", [])]
    assert [(q["slot"], q["engagement"], q["haptic_realism"]) for q in stored] == [(0, 4, 2)]


def _agent(tmp: Path, servers: list[str], token: str) -> subprocess.Popen[bytes]:
    with open(tmp / "agent.err", "wb") as err:
        return start_agent(
            servers[0],
            token,
            "sim:seed=3,member=0",
            exit_after_trials=2,
            stderr=err,
            more_servers=servers[1:],
        )


def _trials(api: Api, room_id: str) -> list[tuple[int, str]]:
    code, body = api.call("GET", f"/api/rooms/{room_id}/trials")
    assert code == 200, body
    return [(t["number"], t["status"]) for t in body["trials"]]


def test_the_patient_page_reconnects_by_itself_to_its_restarted_server(
    page: Any, tmp_path: Path
) -> None:
    data = tmp_path / "data"
    srv = ServerProcess(data)
    agent: subprocess.Popen[bytes] | None = None
    try:
        srv.wait_ready_sync()
        api = Api(srv.base)
        api.login()
        made = api.room(**ROOM)
        rid, tokens = made["room"]["id"], made["tokens"]
        agent = _agent(tmp_path, [srv.ws_base], tokens["terminals"][0])
        page.goto(f"{srv.base}/patient?token={tokens['patients'][0]}")
        page.wait_for_function("() => window.haptinet && window.haptinet.socket.welcome")
        _wait(lambda: _connected(api, rid), 60.0, "the agent")
        assert _start(api, rid) == 1
        _running_trial(page, 1, 15_000)

        page.allowed_errors.extend(DEAD_SERVER_ERRORS)
        os.kill(srv.proc.pid, signal.SIGKILL)
        srv.proc.wait(5)
        page.wait_for_function("() => !window.haptinet.socket.connected", timeout=5000)
        time.sleep(OUTAGE_S)
        srv = ServerProcess(data, port=srv.port)
        srv.wait_ready_sync()
        t_up = time.monotonic()
        # By itself, with the token it had: the same page, the same room and slot.
        page.wait_for_function(
            "(rid) => window.haptinet.socket.connected"
            " && window.haptinet.socket.welcome.room === rid",
            arg=rid,
            timeout=20_000,
        )
        # Its backoff after the outage (0.5 s doubling, from the loss) is at most 8 s.
        assert time.monotonic() - t_up < 8.5
        assert page.evaluate("() => window.haptinet.page.slot") == 0

        api = Api(srv.base)
        api.login()
        _wait(lambda: _connected(api, rid), 20.0, "the agent's reconnect")
        assert _start(api, rid) == 2
        _running_trial(page, 2, 15_000)
        _answers_reach_the_records(page, api, rid)
        assert _trials(api, rid)[0] == (1, "aborted")
    finally:
        page.goto("about:blank")
        if agent is not None and agent.poll() is None:
            agent.kill()
        srv.stop()


def test_the_patient_page_follows_its_room_to_the_node_that_adopted_it(
    services: tuple[RedisService, PostgresService], browser: Any, page: Any, tmp_path: Path
) -> None:
    redis, pg = services
    a, b = (
        ServerProcess(
            tmp_path / name,
            records=pg.dsn,
            extra_args=["--redis-url", redis.url, "--node-id", name],
        )
        for name in ("node-a", "node-b")
    )
    agent: subprocess.Popen[bytes] | None = None
    board: Any = None
    try:
        a.wait_ready_sync()
        b.wait_ready_sync()
        api_a = Api(a.base)
        api_a.login()
        made = api_a.room(**ROOM)
        rid, tokens = made["room"]["id"], made["tokens"]
        agent = _agent(tmp_path, [a.ws_base, b.ws_base], tokens["terminals"][0])
        # B's dashboard lists the room as A's ...
        board = browser.new_context().new_page()
        login(board, b)
        wait_live(board)
        entry = f"#rooms-list li:has(a[data-room-id='{rid}'])"
        board.wait_for_selector(f"{entry}:has-text('on node-a')", timeout=5000)
        page.goto(f"{a.base}/patient?token={tokens['patients'][0]}")
        page.wait_for_function("() => window.haptinet && window.haptinet.socket.welcome")
        # It learnt the cluster's nodes from its own: the one to try when A is gone.
        page.wait_for_function("() => window.haptinet.socket.urls.length === 2", timeout=5000)
        _wait(lambda: _connected(api_a, rid), 60.0, "the agent")
        assert _start(api_a, rid) == 1
        _running_trial(page, 1, 15_000)

        page.allowed_errors.extend(DEAD_SERVER_ERRORS)
        os.kill(a.proc.pid, signal.SIGKILL)  # the page's own node: its HTML came from there
        a.proc.wait(5)
        t_kill = time.monotonic()
        # The page finds the room on B and moves there: B serves it from now on.
        page.wait_for_function(
            "([origin, rid]) => location.origin === origin && window.haptinet"
            " && window.haptinet.socket.connected && window.haptinet.socket.welcome.room === rid",
            arg=[b.base, rid],
            timeout=1000 * (FAILOVER_S + 5),
        )
        took = time.monotonic() - t_kill
        assert took <= FAILOVER_S, took
        assert page.evaluate("() => window.haptinet.page.slot") == 0
        # ... and, pushed, as its own now (no "on node-…"): A's death dropped it, B listed it.
        board.wait_for_function(
            "(sel) => { const li = document.querySelector(sel);"
            " return li !== null && !li.textContent.includes('on node-'); }",
            arg=entry,
            timeout=5000,
        )

        api_b = Api(b.base)
        api_b.login()
        _wait(lambda: _connected(api_b, rid), FAILOVER_S, "the agent on B")
        assert _start(api_b, rid) == 2
        _running_trial(page, 2, 15_000)
        _answers_reach_the_records(page, api_b, rid)
        assert _trials(api_b, rid)[0] == (1, "aborted")
        assert agent.wait(20) == 0
    finally:
        if board is not None:
            board.context.close()
        page.goto("about:blank")
        if agent is not None and agent.poll() is None:
            agent.kill()
        a.stop()
        b.stop()
