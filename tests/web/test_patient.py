"""The patient game view (/patient) and the shared live renderer (js/game_canvas.js).

Real server, real simulated agents, Debian's Chromium (tests/web/conftest.py).
"""

from __future__ import annotations

import itertools
import re
import time
from pathlib import Path
from typing import Any

import pytest

DOCS = Path(__file__).resolve().parents[2] / "docs"


# Every visible element with its own text: WCAG contrast of its colour against the effective
# background (its own and its ancestors' backgrounds composited, alpha included).
CONTRAST_JS = """
() => {
  const parse = (c) => {
    const m = c.match(/rgba?\\(([^)]+)\\)/);
    if (!m) return [0, 0, 0, 0];
    const p = m[1].split(/[ ,\\/]+/).filter(Boolean).map(Number);
    return [p[0], p[1], p[2], p.length > 3 ? p[3] : 1];
  };
  const over = (top, bottom) => {
    const a = top[3] + bottom[3] * (1 - top[3]);
    if (a === 0) return [0, 0, 0, 0];
    const mix = (i) => (top[i] * top[3] + bottom[i] * bottom[3] * (1 - top[3])) / a;
    return [mix(0), mix(1), mix(2), a];
  };
  const lum = (c) => {
    const f = (v) => { v /= 255; return v <= 0.03928 ? v / 12.92 : ((v + 0.055) / 1.055) ** 2.4; };
    return 0.2126 * f(c[0]) + 0.7152 * f(c[1]) + 0.0722 * f(c[2]);
  };
  const background = (el) => {
    const chain = [];
    for (let e = el; e; e = e.parentElement) chain.push(parse(getComputedStyle(e).backgroundColor));
    let bg = [255, 255, 255, 1];  // the canvas of the page: white unless something paints it
    for (let i = chain.length - 1; i >= 0; i -= 1) bg = over(chain[i], bg);
    return bg;
  };
  const out = [];
  for (const el of document.querySelectorAll("body *")) {
    const own = [...el.childNodes].some((n) => n.nodeType === 3 && n.textContent.trim());
    if (!own) continue;
    const r = el.getBoundingClientRect();
    const st = getComputedStyle(el);
    if (!r.width || !r.height || st.visibility === "hidden" || st.display === "none") continue;
    if (el.closest(".visually-hidden")) continue;
    const bg = background(el);
    let fg = parse(st.color);
    fg = over([fg[0], fg[1], fg[2], fg[3] * Number(st.opacity)], bg);
    const l1 = lum(fg), l2 = lum(bg);
    const ratio = (Math.max(l1, l2) + 0.05) / (Math.min(l1, l2) + 0.05);
    out.push({text: el.textContent.trim().slice(0, 40), ratio});
  }
  return out;
}
"""


def contrast_failures(page: Any) -> list[dict[str, Any]]:
    rows: list[dict[str, Any]] = page.evaluate(CONTRAST_JS)
    assert rows, "no visible text found"
    return [r for r in rows if r["ratio"] < 4.5]


def snapshot(page: Any) -> str:
    url: str = page.evaluate("() => document.getElementById('canvas').toDataURL()")
    return url


def patient_room(api: Any, **extra: Any) -> dict[str, Any]:
    config = {
        "users": 2,
        "condition": "haptic",
        "predictor": "cvmp",
        "latency": "0ms",
        "countdown_s": 3.0,
        "seconds": 5.0,
        "trials": 1,
        "autostart": True,
        **extra,
    }
    return api.room(**config)


def test_game_runs_with_countdown_score_and_moving_canvas(
    api: Any, agents: Any, page: Any, server: Any, shot: Any
) -> None:
    made = patient_room(api)
    tokens = made["tokens"]
    page.set_viewport_size({"width": 1280, "height": 800})
    page.goto(f"{server.base}/patient?token={tokens['patients'][0]}")
    page.wait_for_function("() => window.haptinet && window.haptinet.socket.welcome")
    assert page.evaluate("() => window.haptinet.page.slot") == 0
    page.locator("#status").filter(has_text=re.compile("Waiting")).wait_for(timeout=5000)
    procs = agents(tokens["terminals"])

    countdown = page.locator("#countdown")
    countdown.wait_for(state="visible", timeout=15000)
    assert re.fullmatch(r"[1-3]", countdown.inner_text().strip()), countdown.inner_text()
    shot(page, "patient-countdown")
    assert not contrast_failures(page)

    # The game proper: the countdown goes, the picture moves, a score appears.
    countdown.wait_for(state="hidden", timeout=6000)
    page.wait_for_function(
        "() => /^\\d+$/.test(document.getElementById('score').textContent)", timeout=5000
    )
    # The picture moves and keeps being drawn: waited for (a busy machine's browser draws at
    # its own pace), never counted against the wall clock.
    a = snapshot(page)
    page.wait_for_function(
        "(a) => document.getElementById('canvas').toDataURL() !== a", arg=a, timeout=15000
    )
    n0 = page.evaluate("() => window.haptinet.canvas.drawCount")
    page.wait_for_function(
        "(n0) => window.haptinet.canvas.drawCount >= n0 + 10", arg=n0, timeout=15000
    )
    assert re.match(r"Trial 1( of 1)?$", page.locator("#trial").inner_text().strip())
    assert not contrast_failures(page)
    shot(page, "patient-running", docs="patient.png", full_page=False)
    # The clock probe ran (ping every 2 s → pong): an RTT was measured.
    assert page.evaluate("() => window.haptinet.socket.rttMs") is not None
    # The partner's agent goes away mid-trial: a calm line says so.
    procs[1].terminate()
    page.locator("#status").filter(has_text="Your partner's connection dropped").wait_for(
        timeout=5000
    )
    shot(page, "patient-partner-dropped")


def test_invalid_token_shows_the_expired_message_and_no_game(
    page: Any, server: Any, shot: Any
) -> None:
    page.goto(f"{server.base}/patient?token=not-a-real-token")
    fatal = page.locator("#fatal")
    fatal.wait_for(state="visible", timeout=5000)
    assert "expired or is not valid" in fatal.inner_text()
    assert page.locator("canvas").count() == 0
    assert page.evaluate("() => window.haptinet.socket.closed") is True
    assert not contrast_failures(page)
    shot(page, "patient-invalid-token")
    # No link at all: the same message, and no socket is opened.
    page.goto(f"{server.base}/patient")
    fatal.wait_for(state="visible", timeout=5000)
    assert "expired or is not valid" in fatal.inner_text()
    assert page.locator("canvas").count() == 0


def _answer_by_keyboard(page: Any, values: list[int]) -> None:
    for v in values:
        page.keyboard.press("Tab")  # into the next question's radio group (value 1)
        page.keyboard.press("Space")  # choose 1 …
        for _ in range(v - 1):
            page.keyboard.press("ArrowRight")  # … then move the choice up to v
    page.keyboard.press("Tab")  # to Submit
    focused = page.evaluate("() => document.activeElement.id")
    assert focused == "quest-submit", focused
    page.keyboard.press("Enter")


def test_questionnaire_after_the_phase_is_answered_by_keyboard_and_stored(
    api: Any, agents: Any, page: Any, server: Any, shot: Any
) -> None:
    made = patient_room(
        api,
        countdown_s=1.0,
        seconds=3.0,
        plan=[{"phase": "training", "condition": "haptic", "trials": 1}],
    )
    room_id, tokens = made["room"]["id"], made["tokens"]
    page.goto(f"{server.base}/patient?token={tokens['patients'][0]}")
    page.wait_for_function("() => window.haptinet && window.haptinet.socket.welcome")
    agents(tokens["terminals"])

    quest = page.locator("#quest")
    quest.wait_for(state="visible", timeout=20000)
    assert page.locator("#quest fieldset").count() == 4  # a co-op phase: all four questions
    answers = [4, 3, 2, 5]
    _answer_by_keyboard(page, answers)
    page.locator("#quest-thanks").wait_for(state="visible", timeout=5000)
    shot(page, "patient-questionnaire-thanks")
    quest.wait_for(state="hidden", timeout=5000)  # back to the game
    assert page.locator("#canvas").is_visible()

    status, results = api.call("GET", f"/api/rooms/{room_id}/results")
    assert status == 200, results
    stored = [
        q for ph in results["phases"] for q in ph.get("questionnaires", []) if q.get("slot") == 0
    ]
    assert stored, results
    keys = ["engagement", "haptic_realism", "cooperation_difficulty", "cooperation_realism"]
    assert [stored[-1][k] for k in keys] == answers


def test_contrast_of_every_screen(api: Any, page: Any, server: Any, shot: Any) -> None:
    made = patient_room(api)
    page.goto(f"{server.base}/patient?token={made['tokens']['patients'][0]}")
    page.wait_for_function("() => window.haptinet && window.haptinet.socket.welcome")
    page.locator("#status").filter(has_text=re.compile("Waiting")).wait_for(timeout=5000)
    bad = contrast_failures(page)
    assert not bad, bad
    # The countdown overlay and the questionnaire (opened directly: its look, not its trigger).
    page.evaluate("""() => { const c = document.getElementById('countdown');
                            c.hidden = false; c.textContent = '3'; }""")
    bad = contrast_failures(page)
    assert not bad, bad
    page.evaluate("() => window.haptinet.page.quest.show('baseline', true)")
    assert page.locator("#quest fieldset").count() == 2  # solo: no cooperation questions
    page.keyboard.press("Tab")
    page.keyboard.press("Space")
    page.keyboard.press("ArrowRight")
    assert (
        page.evaluate("() => document.querySelector('input[name=engagement]:checked').value") == "2"
    )
    bad = contrast_failures(page)
    assert not bad, bad
    shot(page, "patient-questionnaire")
    body = page.evaluate("""async () => {
        const m = await import('/static/js/questionnaire.js');
        return m.questionnaireBody('baseline', {engagement: 2, haptic_realism: 5,
            cooperation_difficulty: null, cooperation_realism: null}, true); }""")
    assert body == {"phase": "baseline", "engagement": 2, "haptic_realism": 5}


# Synthetic frames at 30 Hz, the box moving at a steady 0.1 m/s; frame 20 arrives 150 ms late.
STUTTER_JS = """
async () => {
  const { GameCanvas } = await import('/static/js/game_canvas.js');
  const canvas = document.createElement('canvas');
  canvas.style.cssText = 'position:fixed;left:0;top:0;width:640px;height:400px';
  document.body.append(canvas);
  const gc = new GameCanvas(canvas, { ownSlot: 0 });
  gc.start();
  const base = 5000 - performance.now() / 1000;   // the "server clock": another origin
  const period = 1 / 30, v = 0.1, n = 60, late = 20;
  const t0 = performance.now() / 1000 + base;
  const frame = (k) => {
    const t = t0 + k * period, x = -0.2 + v * k * period;
    return { type: 'frame', t, state: 'running', phase: 'training', phase_index: 0, trial: 1,
             condition: 'haptic', game_t: k * period, seconds: 5, countdown_s: 0, target_x: x,
             replicas: [x, x + 0.001], hands: [x, x + 0.01],
             games: [{ slots: [0, 1], box_x: x, items: [[0.1, 0.4 - k * 0.005]], score: 50,
                       caught: 1, dropped: 2 }] };
  };
  await new Promise((resolve) => {
    for (let k = 0; k < n; k += 1) {
      setTimeout(() => gc.push(frame(k)), k * period * 1000 + (k === late ? 150 : 0));
    }
    setTimeout(resolve, n * period * 1000 + 400);
  });
  gc.stop();
  const lateT = t0 + late * period;
  return { log: gc.drawLog.filter((d) => d.box !== null), lateT, v,
           mid: gc.positionAt(t0 + 10.5 * period), midWant: -0.2 + v * 10.5 * period };
}
"""


def test_renderer_interpolates_and_does_not_jump_back_on_a_late_frame(
    page: Any, server: Any
) -> None:
    page.goto(f"{server.base}/patient")  # no token: no socket, just the modules
    page.locator("#fatal").wait_for(state="visible", timeout=5000)
    t = time.monotonic()
    out = page.evaluate(STUTTER_JS)
    assert time.monotonic() - t < 10
    assert out["mid"] == pytest.approx(out["midWant"], abs=1e-9)  # linear interpolation
    log = out["log"]
    assert len(log) > 60, len(log)  # rAF ran at the display's rate, not at the frame rate
    times = [d["t"] for d in log]
    boxes = [d["box"] for d in log]
    assert all(b >= a for a, b in itertools.pairwise(times)), "render clock went back"
    assert all(b >= a - 1e-9 for a, b in itertools.pairwise(boxes)), "box jumped back"
    # Continuous: no draw-to-draw step bigger than the motion in that interval allows.
    for a, b in itertools.pairwise(log):
        dt_s = (b["at"] - a["at"]) / 1000
        assert b["box"] - a["box"] <= out["v"] * max(dt_s, 1 / 30) * 2 + 1e-4, (a, b)
    # The late frame's interval was really drawn (bridged), not skipped.
    around = [d for d in log if out["lateT"] - 0.1 <= d["t"] <= out["lateT"] + 0.1]
    assert len(around) >= 6, len(around)


def test_solo_phase_own_game_two_questions_and_therapist_lanes(
    api: Any, agents: Any, page: Any, server: Any, shot: Any
) -> None:
    made = patient_room(
        api,
        countdown_s=1.0,
        seconds=3.0,
        plan=[
            {"phase": "baseline", "condition": "solo", "trials": 1},
            {"phase": "training", "condition": "haptic", "trials": 1},
        ],
    )
    room_id, tokens = made["room"]["id"], made["tokens"]
    page.goto(f"{server.base}/patient?token={tokens['patients'][1]}")
    page.wait_for_function("() => window.haptinet && window.haptinet.socket.welcome")
    assert page.evaluate("() => window.haptinet.page.slot") == 1
    # The therapist's renderer (ownSlot null) on the same frames, in a strip over the page.
    page.evaluate("""async () => {
        const { GameCanvas } = await import('/static/js/game_canvas.js');
        const c = document.createElement('canvas');
        c.id = 'therapist';
        c.style.cssText = 'position:fixed;left:0;bottom:0;width:900px;height:420px;z-index:9';
        document.body.append(c);
        const gc = new GameCanvas(c, { ownSlot: null });
        gc.start();
        window.therapist = gc;
        const own = window.haptinet.canvas, push = own.push.bind(own);
        own.push = (f) => { push(f); gc.push(f); };
    }""")
    agents(tokens["terminals"])
    page.wait_for_function(
        "() => { const f = window.haptinet.page.lastFrame;"
        " return f && f.state === 'running' && f.countdown_s === 0 && f.games.length === 2; }",
        timeout=15000,
    )
    page.wait_for_timeout(400)
    drawn = page.evaluate("""() => {
        const gc = window.haptinet.canvas, t = gc.renderTime(), s = gc.sample(t);
        return { box: gc.positionAt(t), own: s.replicas[1], other: s.replicas[0],
                 game: s.games.find((g) => g.slots.includes(1)).box_x,
                 lanes: window.therapist.sample(window.therapist.renderTime()).games.length };
    }""")
    assert drawn["box"] == drawn["own"]  # the patient's own replica is the box …
    assert drawn["box"] == pytest.approx(drawn["game"], abs=1e-6)  # … of their own game
    assert drawn["lanes"] == 2
    page.locator("#therapist").screenshot(
        path=str(Path(shot(page, "patient-solo")).with_name("therapist-solo-lanes.png"))
    )

    quest = page.locator("#quest")
    quest.wait_for(state="visible", timeout=15000)
    assert page.locator("#quest fieldset").count() == 2  # solo: no cooperation questions
    _answer_by_keyboard(page, [2, 5])
    page.locator("#quest-thanks").wait_for(state="visible", timeout=5000)
    status, results = api.call("GET", f"/api/rooms/{room_id}/results")
    assert status == 200, results
    base = next(ph for ph in results["phases"] if ph["phase"] == "baseline")
    mine = [q for q in base["questionnaires"] if q["slot"] == 1]
    assert mine and mine[-1]["engagement"] == 2 and mine[-1]["haptic_realism"] == 5, base
    assert mine[-1].get("cooperation_difficulty") is None
