"""The home page's room list follows the server's push stream (/ws/dashboard) on a lone server:
rooms created and closed elsewhere show without a poll of GET /api/rooms; while the stream is
down the page says so and polls; when it is back the page reads the list once and stops polling.

Requests are counted with Playwright's request events, so "without a poll" is what the browser
did, not what a timer suggests."""

from __future__ import annotations

import time
from typing import Any

from tests.web.test_dashboard import assert_contrast, login

#: The bound the issue sets on a pushed room reaching the page.
PUSH_BOUND_S = 1.0


def room_list_gets(page: Any) -> list[float]:
    """Monotonic times of the page's GET /api/rooms from now on (appended as they happen)."""
    seen: list[float] = []

    def on_request(req: Any) -> None:
        if req.method == "GET" and req.url.split("?")[0].endswith("/api/rooms"):
            seen.append(time.monotonic())

    page.on("request", on_request)
    return seen


def wait_live(page: Any) -> None:
    page.wait_for_selector("#rooms-feed[data-live=yes]", state="attached", timeout=10_000)
    page.wait_for_selector("#rooms-list :is(ul, p)", timeout=10_000)  # the list was read


def test_rooms_created_and_closed_elsewhere_show_without_a_poll(
    server: Any, api: Any, page: Any
) -> None:
    login(page, server)
    wait_live(page)
    assert page.locator("#rooms-feed").is_hidden()
    gets = room_list_gets(page)
    t0 = time.monotonic()
    room = api.room(users=2, condition="visual", seconds=5, name="pushed room")
    rid = room["room"]["id"]
    page.wait_for_selector(f"#rooms-list a[data-room-id='{rid}']", timeout=PUSH_BOUND_S * 1000)
    assert time.monotonic() - t0 <= PUSH_BOUND_S
    entry = page.locator(f"#rooms-list li:has(a[data-room-id='{rid}'])").inner_text()
    assert "pushed room" in entry and "lobby" in entry and "2 users · visual" in entry

    status, _ = api.call("POST", f"/api/rooms/{rid}/close", {})
    assert status == 200
    page.wait_for_function(
        "(rid) => !document.querySelector(`#rooms-list a[data-room-id='${rid}']`)"
        " && [...document.querySelectorAll('#rooms-list h3')]"
        ".some(h => h.textContent === 'Closed')",
        arg=rid,
        timeout=5_000,
    )
    assert "pushed room" in page.inner_text("#rooms-list")  # now under Closed
    assert gets == [], "the page polled GET /api/rooms"


def test_while_the_stream_is_down_the_page_says_so_polls_and_recovers(
    server: Any, api: Any, page: Any
) -> None:
    blocked = {"on": True}
    attempts: list[float] = []

    def route(ws: Any) -> None:
        attempts.append(time.monotonic())
        if blocked["on"]:
            ws.close(code=1011, reason="stream down (test)")
        else:
            ws.connect_to_server()

    page.route_web_socket("**/ws/dashboard", route)
    earlier = api.room(users=1, condition="solo", seconds=5, name="before the page")
    gets = room_list_gets(page)
    login(page, server)
    note = page.locator("#rooms-feed")
    page.wait_for_selector("#rooms-feed[data-live=no]", state="visible", timeout=10_000)
    t_down = time.monotonic()
    assert "Live updates paused" in note.inner_text() and "10 s" in note.inner_text()
    assert_contrast(page, "home page, stream down", 10)
    # Down: the list is read by polling, the first read at once, then every 10 s (slowly).
    page.wait_for_selector(f"#rooms-list a[data-room-id='{earlier['room']['id']}']")
    assert 1 <= len(gets) <= 1 + (time.monotonic() - t_down) / 10.0, gets
    before = len(attempts)
    blocked["on"] = False
    # The page tries the stream again by itself (1, 2, 5, 10 s apart) and, once live, reads the
    # list once more and stops polling.
    page.wait_for_selector("#rooms-feed[data-live=yes]", state="attached", timeout=15_000)
    assert len(attempts) > before and note.is_hidden()
    reads = len(gets)
    room = api.room(users=1, condition="solo", seconds=5, name="after the outage")
    rid = room["room"]["id"]
    page.wait_for_selector(f"#rooms-list a[data-room-id='{rid}']", timeout=PUSH_BOUND_S * 1000)
    assert len(gets) == reads, "pushed, not polled, once the stream is back"
