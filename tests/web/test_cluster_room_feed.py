"""Acceptance (issue 16, part 3): two server nodes share a private Redis on loopback; a dashboard
is open on node A. A room created on node B through B's API shows on A's page within 1 s, and
without a poll: the page made no GET /api/rooms between the creation and the room showing (the
browser's own request events are counted). Closing it and B dying are pushed the same way.
Then the reconnection path end to end: Redis restarts under both nodes; A's page says the live
updates paused, A subscribes again by itself, and a room created on B afterwards is pushed again.
"""

from __future__ import annotations

import contextlib
import os
import signal
import socket
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest

from tests.server.cluster import missing, require_modules

require_modules("redis")

from harness.launch import ServerProcess  # noqa: E402 (after the dependency check)
from tests.server.cluster.services import (  # noqa: E402
    RedisService,
    ServiceUnavailable,
    redis_service,
)
from tests.web.conftest import Api  # noqa: E402
from tests.web.test_dashboard import login  # noqa: E402
from tests.web.test_room_feed import PUSH_BOUND_S, room_list_gets, wait_live  # noqa: E402

#: A dead node is declared within its TTL (3 s) and a sweep (1 s): 8 s is a bound, not a wait.
DEAD_NODE_BOUND_MS = 8_000


@contextlib.contextmanager
def two_nodes(
    redis: RedisService, tmp: Path, page: Any
) -> Iterator[tuple[ServerProcess, ServerProcess]]:
    """Nodes A and B; at the end the page leaves first, so it does not try a stopped node."""
    nodes = [
        ServerProcess(tmp / name, extra_args=["--redis-url", redis.url, "--node-id", name])
        for name in ("node-a", "node-b")
    ]
    try:
        for n in nodes:
            n.wait_ready_sync()
        yield nodes[0], nodes[1]
    finally:
        page.goto("about:blank")
        for n in nodes:
            n.stop()


def _alive_in_redis(redis: RedisService, node_id: str) -> bool:
    # A raw EXISTS over a socket: the test process need not speak redis-py here.
    key = f"haptinet:node:{node_id}".encode()
    try:
        with socket.create_connection((redis.host, redis.port), timeout=1.0) as s:
            s.sendall(b"*2\r\n$6\r\nEXISTS\r\n$%d\r\n%s\r\n" % (len(key), key))
            return s.recv(16).startswith(b":1")
    except OSError:
        return False


@pytest.fixture
def redis_srv() -> Iterator[RedisService]:
    with contextlib.ExitStack() as stack:
        try:
            srv = stack.enter_context(redis_service())
        except ServiceUnavailable as e:
            missing(str(e))
        yield srv


def test_a_room_created_on_node_b_is_pushed_to_node_a_s_dashboard(
    redis_srv: RedisService, tmp_path: Path, page: Any
) -> None:
    with two_nodes(redis_srv, tmp_path, page) as (a, b):
        api_b = Api(b.base)
        api_b.login()
        login(page, a)
        wait_live(page)
        gets = room_list_gets(page)

        t0 = time.monotonic()
        room = api_b.room(users=3, condition="haptic", seconds=5, name="on node B")
        rid = room["room"]["id"]
        link = f"#rooms-list a[data-room-id='{rid}']"
        page.wait_for_selector(link, timeout=PUSH_BOUND_S * 1000)
        assert time.monotonic() - t0 <= PUSH_BOUND_S
        assert gets == [], "A's page polled GET /api/rooms instead of being pushed the room"
        entry = page.locator(f"#rooms-list li:has(a[data-room-id='{rid}'])").inner_text()
        assert "on node B" in entry and "3 users · haptic" in entry and "on node-b" in entry

        status, _ = api_b.call("POST", f"/api/rooms/{rid}/close", {})
        assert status == 200
        page.wait_for_selector(link, state="detached", timeout=5_000)

        # B dies without a goodbye: A declares it dead and its page drops B's rooms. (Each node
        # here has its own SQLite records, so A cannot adopt them: tests/web/
        # test_patient_failover.py has a room adopted on shared records, listed as A's.)
        other = api_b.room(users=1, condition="solo", seconds=5, name="B's last")["room"]["id"]
        page.wait_for_selector(f"#rooms-list a[data-room-id='{other}']", timeout=5_000)
        os.kill(b.proc.pid, signal.SIGKILL)
        b.proc.wait(5)
        page.wait_for_selector(
            f"#rooms-list a[data-room-id='{other}']", state="detached", timeout=DEAD_NODE_BOUND_MS
        )
        assert gets == [], "pushed all along: no poll"


def test_after_redis_restarts_node_a_subscribes_again_and_pushes_again(
    tmp_path: Path, page: Any
) -> None:
    # The first Redis is stopped mid-test, so it is this test's own, not a fixture.
    first = contextlib.ExitStack()
    try:
        redis = first.enter_context(redis_service())
    except ServiceUnavailable as e:
        missing(str(e))
    try:
        with two_nodes(redis, tmp_path, page) as (a, b):
            api_b = Api(b.base)
            api_b.login()
            login(page, a)
            wait_live(page)

            first.close()  # Redis stops: the nodes' subscriptions drop
            page.wait_for_selector("#rooms-feed[data-live=no]", state="visible", timeout=8_000)
            assert "Live updates paused" in page.inner_text("#rooms-feed")

            with redis_service(port=redis.port) as again:
                # A subscribes again by itself and tells its page, which reads the list once.
                page.wait_for_selector(
                    "#rooms-feed[data-live=yes]", state="attached", timeout=8_000
                )
                deadline = time.monotonic() + 8.0
                while not _alive_in_redis(again, "node-b"):  # B's heartbeat is back too
                    assert time.monotonic() < deadline, "node B did not beat again"
                    time.sleep(0.05)
                gets = room_list_gets(page)
                t0 = time.monotonic()
                rid = api_b.room(users=1, condition="solo", seconds=5, name="after restart")
                link = f"#rooms-list a[data-room-id='{rid['room']['id']}']"
                page.wait_for_selector(link, timeout=PUSH_BOUND_S * 1000)
                assert time.monotonic() - t0 <= PUSH_BOUND_S
                assert gets == []
    finally:
        first.close()
