"""The therapist dashboard in a real browser against a real server (and real device agents).

The whole therapist flow through the page, the refusals (wrong password, patient link, viewer),
keyboard-only use and WCAG text contrast.
"""

from __future__ import annotations

import contextlib
import csv
import io
import time
from pathlib import Path
from typing import Any

import orjson
from websockets.sync.client import connect as ws_connect

from game import protocol as p
from server.app import open_store
from tests.web.conftest import PASSWORD, USER

DOCS = Path(__file__).resolve().parents[2] / "docs"
CSV_HEADER = ["trial_id", "slot", "patient", "seq"]

# Computes the WCAG 2 contrast ratio of every visible element that directly holds text, against
# its effective background (the first non-transparent background up the tree, alpha-blended onto
# white). Elements that are hidden, zero-sized, transparent or clipped away (sr-only) are skipped;
# SVG text is judged by its fill.
CONTRAST_JS = r"""
() => {
  const parse = (c) => {
    const m = c && c.match(/rgba?\(([^)]+)\)/);
    if (!m) return null;
    const p = m[1].split(/[ ,/]+/).filter(Boolean).map(Number);
    return { r: p[0], g: p[1], b: p[2], a: p.length > 3 ? p[3] : 1 };
  };
  const lum = ({ r, g, b }) => {
    const f = (v) => { v /= 255; return v <= 0.03928 ? v / 12.92 : ((v + 0.055) / 1.055) ** 2.4; };
    return 0.2126 * f(r) + 0.7152 * f(g) + 0.0722 * f(b);
  };
  const blend = (top, under) => ({
    r: top.r * top.a + under.r * (1 - top.a), g: top.g * top.a + under.g * (1 - top.a),
    b: top.b * top.a + under.b * (1 - top.a), a: 1,
  });
  const background = (el) => {
    const layers = [];
    for (let n = el; n && n.nodeType === 1; n = n.parentElement) {
      const cs = getComputedStyle(n);
      if (n instanceof SVGElement && n.tagName !== "svg") continue;
      const bg = parse(cs.backgroundColor);
      if (bg && bg.a > 0) { layers.push(bg); if (bg.a >= 1) break; }
    }
    let c = { r: 255, g: 255, b: 255, a: 1 };
    for (const l of layers.reverse()) c = blend(l, c);
    return c;
  };
  const out = [];
  let checked = 0;
  for (const el of document.querySelectorAll("body *")) {
    const own = Array.from(el.childNodes).some((n) => n.nodeType === 3 && n.textContent.trim());
    const skip = ["SCRIPT", "STYLE", "TITLE", "DESC", "OPTION"];
    if (!own || skip.includes(el.tagName.toUpperCase())) continue;
    if (el.closest("[hidden]") || el.closest("title")) continue;
    const cs = getComputedStyle(el);
    if (cs.visibility === "hidden" || cs.display === "none" || Number(cs.opacity) === 0) continue;
    const rect = el.getBoundingClientRect();
    if (rect.width < 2 || rect.height < 2) continue;
    if (cs.clip === "rect(0px, 0px, 0px, 0px)" || el.closest(".sr-only")) continue;
    if (el.closest(".skip-link")) continue;
    let fg = parse(el instanceof SVGElement ? cs.fill : cs.color);
    if (!fg || fg.a === 0) continue;
    const bg = background(el);
    if (fg.a < 1) fg = blend(fg, bg);
    const l1 = lum(fg), l2 = lum(bg);
    const ratio = (Math.max(l1, l2) + 0.05) / (Math.min(l1, l2) + 0.05);
    checked++;
    if (ratio < 4.5) out.push({
      text: el.textContent.trim().slice(0, 40), tag: el.tagName,
      ratio: Math.round(ratio * 100) / 100, fg: cs.color,
      bg: `rgb(${Math.round(bg.r)},${Math.round(bg.g)},${Math.round(bg.b)})`,
    });
  }
  return { checked, failures: out };
}
"""


def assert_contrast(page: Any, where: str, minimum_checked: int = 5) -> None:
    res = page.evaluate(CONTRAST_JS)
    assert res["checked"] >= minimum_checked, (
        f"{where}: only {res['checked']} text elements checked"
    )
    assert not res["failures"], f"{where}: text below 4.5:1: {res['failures']}"


def login(page: Any, server: Any) -> None:
    page.goto(server.base + "/")
    page.fill("#login-user", USER)
    page.fill("#login-pass", PASSWORD)
    page.click("#login-button")
    page.wait_for_selector("#home-view:not([hidden])")


def canvas_data(page: Any) -> str:
    return str(page.eval_on_selector("#live-canvas", "c => c.toDataURL()"))


def test_whole_therapist_flow(server: Any, api: Any, agents: Any, page: Any, shot: Any) -> None:
    page.allowed_errors.append("status of 400")  # the refused patient name and room config
    login(page, server)
    assert page.inner_text("#who") == f"Logged in as {USER}"

    # patients: a real name is refused with the server's own message; a code is added
    page.fill("#patient-code", "Jane Doe")
    page.click("#patient-add")
    err = page.locator("#patient-error")
    err.wait_for(state="visible")
    assert "Jane Doe" in err.inner_text() and "not valid" in err.inner_text()
    page.fill("#patient-code", "P-001")
    page.fill("#patient-notes", "left hemiparesis")
    page.click("#patient-add")
    page.wait_for_selector("#patients-list a:has-text('P-001')")
    assert not err.is_visible()

    # room form: 3 users, haptic, ILMP, 30 ms, 6-s trials, 2 trials, P-001 on terminal 1
    page.fill("#room-name", "flow test")
    page.select_option("#room-users", "3")
    page.select_option("#room-condition", "haptic")
    page.select_option("#room-predictor", "ilmp")
    page.select_option("#room-latency", "30ms")
    page.fill("#room-seconds", "6")
    page.fill("#room-trials", "2")
    page.select_option("#slot-patient-0", "P-001")
    # a validation error comes back verbatim
    page.fill("#room-seconds", "1")
    page.click("#room-create")
    page.locator("#create-error").wait_for(state="visible")
    assert "seconds" in page.inner_text("#create-error")
    page.fill("#room-seconds", "6")
    page.click("#room-create")
    page.wait_for_selector("#room-view:not([hidden])")

    # the links on the page: three terminal tokens → three simulated agents
    page.wait_for_selector(".terminal-token >> nth=2")
    tokens = [t.strip() for t in page.locator(".terminal-token").all_inner_texts()]
    assert len(tokens) == 3 and all(len(t) > 20 for t in tokens)
    commands = page.locator(".terminal-command").all_inner_texts()
    assert all(tok in cmd for tok, cmd in zip(tokens, commands, strict=True))
    rid = page.evaluate("location.hash").split("/")[-1]
    _, status = api.call("GET", f"/api/rooms/{rid}")
    assert status["state"] == "lobby" and status["config"]["latency"] == "30ms"
    agents(tokens)
    page.wait_for_function(
        "document.querySelectorAll('#lobby-table tr[data-connected=yes]').length === 3",
        timeout=30_000,
    )
    assert page.locator("#lobby-table td:has-text('P-001')").count() == 1

    # start a trial: the live canvas moves
    page.click("#btn-start")
    page.wait_for_selector("#room-state:text('running')", timeout=5_000)
    page.wait_for_function(
        "document.getElementById('room-clock').textContent.includes(' of ')", timeout=8_000
    )
    # The live canvas moves: waited for, not sampled a fixed time apart (a busy machine's
    # browser draws at its own pace).
    a = canvas_data(page)
    page.wait_for_function(
        "(a) => document.querySelector('#live-canvas').toDataURL() !== a", arg=a, timeout=15_000
    )
    assert "trial 1" in page.inner_text("#live-status")
    shot(page, "dashboard-live")
    page.evaluate("window.scrollTo(0, 0)")
    shot(page, "dashboard-live-top", docs="dashboard.png", full_page=False)  # STOP in view
    assert_contrast(page, "room page, live trial", 30)

    # trial 1 completes; trial 2 is STOPped: the state shows it within a second
    page.wait_for_function(
        "document.getElementById('room-last').textContent.includes('trial 1 complete')",
        timeout=15_000,
    )
    page.wait_for_selector("#chart-phases rect.bar", timeout=5_000)
    page.click("#btn-start")
    page.wait_for_selector("#room-state:text('running')", timeout=5_000)
    time.sleep(0.5)
    # The page shows the STOP at its next status poll after the click (it re-polls at once
    # after an action, then every 0.5 s): counted in the page's own status requests, not in
    # seconds, which depend on how busy the machine is.
    polls: list[str] = []

    def on_response(response: Any) -> None:
        if response.url.endswith(f"/api/rooms/{rid}") and response.request.method == "GET":
            polls.append(response.url)

    page.on("response", on_response)
    page.click("#stop-button")
    page.wait_for_function(
        "document.getElementById('room-last').textContent.includes('trial 2 stopped')"
        " && document.getElementById('room-state').textContent !== 'running'",
        timeout=30_000,
    )
    page.remove_listener("response", on_response)
    assert 1 <= len(polls) <= 2, polls
    _, status = api.call("GET", f"/api/rooms/{rid}")
    assert status["last_result"]["status"] == "stopped" and status["state"] != "running"
    assert status["autostart"] is False

    # results: tables and both plots with bars
    page.wait_for_function(
        "[...document.querySelectorAll('#trial-table tbody tr')]"
        ".some(r => r.textContent.includes('stopped'))",
        timeout=5_000,
    )
    assert page.locator("#chart-forces rect.bar").count() == 4  # 3 users + resultant
    assert page.locator("#chart-forces line.ref-line").count() == 1  # R
    assert page.locator("#chart-phases rect.bar").count() == 3  # one phase, 3 users
    assert "Forces, trial 1" in page.locator("#chart-forces").inner_html()
    rows_text = page.locator("#trial-table tbody tr").all_inner_texts()
    assert len(rows_text) == 2 and "complete" in rows_text[0] and "stopped" in rows_text[1]
    shot(page, "dashboard-results")

    # CSV download parses with the expected header
    with page.expect_download() as dl:
        page.click("a.csv-link >> nth=0")
    text = Path(dl.value.path()).read_text()
    reader = csv.DictReader(io.StringIO(text))
    assert reader.fieldnames is not None and reader.fieldnames[:4] == CSV_HEADER
    rows = list(reader)
    assert rows and {r["slot"] for r in rows} == {"0", "1", "2"}
    assert {r["patient"] for r in rows if r["slot"] == "0"} == {"P-001"}

    # the patient's history page shows the trial and a chart
    page.goto(server.base + "/#/patient/P-001")
    page.wait_for_selector("#patient-view:not([hidden]) #patient-trials table")
    assert page.locator("#patient-chart svg circle.point").count() >= 1
    assert page.input_value("#patient-notes-edit") == "left hemiparesis"
    assert_contrast(page, "patient page")


def test_wrong_password_shows_message_and_no_session(server: Any, page: Any, shot: Any) -> None:
    page.allowed_errors.append("status of 401")  # the refused login itself
    page.goto(server.base + "/")
    page.fill("#login-user", USER)
    page.fill("#login-pass", "not-the-password")
    page.click("#login-button")
    msg = page.locator("#login-error")
    msg.wait_for(state="visible")
    assert "Wrong username or password" in msg.inner_text()
    assert page.locator("#home-view").is_hidden() and page.locator("#stop-button").is_hidden()
    me = page.evaluate("fetch('/api/me').then(r => r.json())")
    assert me == {"username": None, "role": None}  # no session was created
    status = page.evaluate("fetch('/api/rooms').then(r => r.status)")
    assert status == 401
    shot(page, "dashboard-login-error")
    assert_contrast(page, "login page, error", 4)


def test_patient_link_on_dashboard(server: Any, api: Any, page: Any, shot: Any) -> None:
    room = api.room(users=2, condition="haptic", seconds=5)
    token = room["tokens"]["patients"][1]
    page.goto(server.base + f"/?token={token}")
    page.wait_for_selector("#token-view:not([hidden])")
    assert "patient link" in page.inner_text("#token-h")
    link = page.locator("#patient-page-link")
    assert link.get_attribute("href") == f"/patient?token={token}"
    assert page.locator("#room-view").is_hidden() and page.locator("#btn-start").is_hidden()
    shot(page, "dashboard-patient-link")
    assert_contrast(page, "patient link notice", 3)
    _, status = api.call("GET", f"/api/rooms/{room['room']['id']}")
    assert status["state"] == "lobby" and status["trials_done"] == 0


def test_viewer_is_read_only(server: Any, api: Any, page: Any, shot: Any) -> None:
    room = api.room(users=1, condition="solo", seconds=5, autostart=False)
    rid = room["room"]["id"]
    page.goto(server.base + f"/?token={room['tokens']['viewer']}")
    page.wait_for_selector("#room-view:not([hidden])")
    page.wait_for_selector("#room-state:text('lobby')")
    assert page.locator("#links").is_hidden() and page.locator("#results").is_hidden()
    # No control a viewer could press only to be told "read-only" (issue 11, finding 11).
    for control in ("#btn-start", "#btn-pause", "#btn-next", "#btn-close", "#stop-button"):
        assert page.locator(control).is_hidden(), control
    assert "log in as a therapist" in page.inner_text("#read-only-note")
    page.keyboard.press("Escape")  # the STOP shortcut: nothing to stop for a viewer
    _, status = api.call("GET", f"/api/rooms/{rid}")
    assert status["state"] == "lobby" and status["trials_done"] == 0 and status["trial"] is None
    shot(page, "dashboard-viewer")
    assert_contrast(page, "viewer page")


def test_keyboard_only_login_and_stop(server: Any, api: Any, page: Any) -> None:
    room = api.room(users=1, condition="solo", seconds=5)
    rid = room["room"]["id"]
    page.goto(server.base + f"/#/room/{rid}")
    page.wait_for_selector("#login-view:not([hidden])")
    page.keyboard.type(USER)  # the username field has focus
    page.keyboard.press("Tab")
    page.keyboard.type(PASSWORD)
    for _ in range(5):
        page.keyboard.press("Tab")
        if page.evaluate("document.activeElement.id") == "login-button":
            break
    assert page.evaluate("document.activeElement.id") == "login-button"
    page.keyboard.press("Enter")
    page.wait_for_selector("#room-view:not([hidden])")
    page.wait_for_selector("#room-state:text('lobby')")

    # Tab through the page until STOP has focus; the focus ring is visible; Enter presses it
    for _ in range(80):
        page.keyboard.press("Tab")
        if page.evaluate("document.activeElement.id") == "stop-button":
            break
    assert page.evaluate("document.activeElement.id") == "stop-button"
    outline = page.evaluate("getComputedStyle(document.activeElement).outlineStyle")
    assert outline != "none"
    page.keyboard.press("Enter")
    page.locator(".msg:has-text('STOP sent')").first.wait_for(timeout=2_000)
    # and the Esc shortcut from anywhere
    page.focus("#btn-start")
    page.keyboard.press("Escape")
    page.wait_for_function("document.querySelectorAll('#messages .msg').length >= 2", timeout=2_000)
    _, status = api.call("GET", f"/api/rooms/{rid}")
    assert status["autostart"] is False


def test_home_contrast_and_screenshots(server: Any, api: Any, page: Any, shot: Any) -> None:
    api.call("POST", "/api/patients", {"code": "P-100", "notes": "pilot"})
    api.room(users=3, condition="haptic", seconds=5, name="morning group")
    login(page, server)
    page.wait_for_selector("#rooms-list a:has-text('morning group')")
    page.check("#plan-on")
    page.select_option("#room-latency", "custom")
    page.select_option("#room-resistance", "custom")
    shot(page, "dashboard-home")
    assert_contrast(page, "home page", 30)
    # the helper itself catches low contrast (grey #999 on white is 2.8:1) and skips hidden text
    page.evaluate("""() => {
        const p = document.createElement('p'); p.id = 'probe'; p.textContent = 'low contrast';
        p.style.color = '#999999'; document.querySelector('#home-view .card').append(p);
        const q = document.createElement('p'); q.hidden = true; q.textContent = 'hidden';
        q.style.color = '#eeeeee'; document.querySelector('#home-view .card').append(q);
    }""")
    failures = page.evaluate(CONTRAST_JS)["failures"]
    assert [f["text"] for f in failures] == ["low contrast"] and 2.7 < failures[0]["ratio"] < 2.9


def _recorded_config(data_dir: Path, room_id: str) -> dict[str, Any] | None:
    """The room's config as the server's records hold it (read beside the running server)."""
    with open_store(data_dir) as store:
        rec = store.room(room_id)
    return None if rec is None else rec.config


def test_plan_custom_link_and_patient_notes_through_the_form(
    server: Any, api: Any, page: Any, tmp_path: Path
) -> None:
    api.call("POST", "/api/patients", {"code": "P-200", "notes": "first visit"})
    login(page, server)
    page.select_option("#room-users", "2")
    page.select_option("#room-condition", "visual")
    page.select_option("#room-resistance", "custom")
    page.fill("#room-resistance-custom", "7.5")
    page.select_option("#room-latency", "custom")
    page.fill("#lat-delay", "30")
    page.fill("#lat-jitter", "2")
    page.fill("#lat-loss", "0.01")
    page.select_option("#slot-patient-1", "P-200")
    # the haptic channel and the deadband: offered with their defaults, each with its hint
    assert page.eval_on_selector("#room-channel", "s => s.value") == "gain"
    assert not page.is_checked("#room-deadband")
    for control, hint in (("#room-channel", "#channel-help"), ("#room-deadband", "#deadband-help")):
        assert page.get_attribute(control, "aria-describedby") == hint[1:]
        assert page.is_visible(hint) and page.inner_text(hint).strip()
    page.select_option("#room-channel", "passivity")
    page.check("#room-deadband")
    page.check("#plan-on")
    page.fill("#plan-baseline", "1")
    page.fill("#plan-training", "3")
    page.fill("#plan-post", "1")
    page.click("#room-create")
    page.wait_for_selector("#room-view:not([hidden])")
    rid = page.evaluate("location.hash").split("/")[-1]
    _, st = api.call("GET", f"/api/rooms/{rid}")
    cfg = st["config"]
    assert cfg["latency"] == "delay=30,jitter=2,loss=0.01" and cfg["resistance_n"] == 7.5
    assert cfg["patients"] == ["", "P-200"] and cfg["condition"] == "visual"
    assert (cfg["channel"], cfg["deadband"]) == ("passivity", True)
    # ... as the records keep the room (what a restarted server reopens it with)
    deadline = time.monotonic() + 5.0
    while (stored := _recorded_config(tmp_path / "server", rid)) is None:
        assert time.monotonic() < deadline, "the room never reached the records"
        time.sleep(0.05)
    assert (stored["channel"], stored["deadband"]) == ("passivity", True)
    page.wait_for_function(
        "document.getElementById('room-settings').textContent.includes('passivity layer')"
    )
    assert "passivity layer · deadband on" in page.inner_text("#room-settings")
    assert [(p["phase"], p["condition"], p["trials"]) for p in st["plan"]] == [
        ("baseline", "solo", 1),
        ("training", "visual", 3),
        ("post-test", "solo", 1),
    ]
    page.wait_for_selector("#room-phase:text('phase 1 of 3')")
    assert "baseline" in page.inner_text("#room-phase")
    page.wait_for_selector("img.qr >> nth=1")
    assert page.eval_on_selector_all("img.qr", "imgs => imgs.every(i => i.naturalWidth > 0)")

    # edit a patient's notes
    page.goto(server.base + "/#/patient/P-200")
    page.wait_for_selector("#patient-view:not([hidden])")
    page.wait_for_function("document.getElementById('patient-notes-edit').value === 'first visit'")
    page.fill("#patient-notes-edit", "second visit: tired")
    page.click("#notes-save")
    page.locator(".msg:has-text('saved')").first.wait_for()
    _, body = api.call("GET", "/api/patients")
    assert {p["code"]: p["notes"] for p in body["patients"]}["P-200"] == "second visit: tired"


def test_a_room_that_falls_back_to_the_gain_schedule_says_why(
    server: Any, api: Any, page: Any
) -> None:
    # A passivity room whose second terminal speaks only wire protocol 1: its trial runs the
    # gain schedule without the deadband, and the therapist reads which terminal is the reason.
    room = api.room(
        users=2, condition="haptic", seconds=30, countdown_s=0, channel="passivity", deadband=True
    )
    rid = room["room"]["id"]
    with contextlib.ExitStack() as stack:
        for token, version in zip(room["tokens"]["terminals"], (2, 1), strict=True):
            ws = stack.enter_context(ws_connect(f"{server.ws_base}/ws/terminal", open_timeout=5))
            ws.send(p.encode(p.Hello(version, token, "test", "scripted")).decode())
            assert orjson.loads(ws.recv(timeout=5))["protocol"] == version
        login(page, server)
        page.goto(server.base + f"/#/room/{rid}")
        page.wait_for_selector("#room-view:not([hidden])")
        status, _ = api.call("POST", f"/api/rooms/{rid}/start", {})
        assert status == 200
        page.wait_for_function(
            "document.getElementById('room-settings').textContent.includes('this trial runs')"
        )
        text = page.inner_text("#room-settings")
        assert "passivity layer · deadband on" in text  # what the room asks for
        assert (
            "this trial runs the gain schedule, deadband off "
            "(terminal 2 speaks only protocol 1)" in text
        )
