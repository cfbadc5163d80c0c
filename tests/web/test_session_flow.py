"""The session as a therapist and two patients live it (issue 11), in Debian's Chromium.

A three-phase plan (baseline solo 1 → training haptic 2 → post-test solo 1) with two simulated
terminals, the therapist's dashboard at 1366×900 and a patient page per slot on a tablet
(1024×768) and a phone (390×844): every questionnaire, a STOP and re-run in training, Next pressed
while the patients answer. Every answer reaches the records exactly once; every counter either
side sees is right at every step (each text the counters ever showed is recorded in the page by a
MutationObserver and checked at the end). Waits are on page state only, never on sleeps.
"""

from __future__ import annotations

import re
from pathlib import Path
from typing import Any

from tests.web.test_dashboard import login

WAIT_MS = 90_000  # a failure bound on a busy 2-core machine, not a speed requirement
TABLET = {"width": 1024, "height": 768}
PHONE = {"width": 390, "height": 844}
DESK = {"width": 1366, "height": 900}
DOCS = Path(__file__).resolve().parents[2] / "docs"

PLAN = [
    {"phase": "baseline", "condition": "solo", "trials": 1},
    {"phase": "training", "condition": "haptic", "trials": 2},
    {"phase": "post-test", "condition": "solo", "trials": 1},
]

# Records every text an element ever shows (the counters), into window.seen[selector].
RECORD_JS = """
(sels) => {
  window.seen = {};
  for (const sel of sels) {
    const el = document.querySelector(sel);
    const seen = (window.seen[sel] = [el.textContent.trim()]);
    new MutationObserver(() => {
      const t = el.textContent.trim();
      if (seen[seen.length - 1] !== t) seen.push(t);
    }).observe(el, { childList: true, characterData: true, subtree: true });
  }
}
"""


def wait_text(page: Any, sel: str, pattern: str) -> None:
    """Until the element's text matches ``pattern`` (a regular expression, whole text)."""
    page.wait_for_function(
        "([s, p]) => { const e = document.querySelector(s);"
        " return !!e && new RegExp('^(?:' + p + ')$').test(e.textContent.trim()); }",
        arg=[sel, pattern],
        timeout=WAIT_MS,
    )


def wait_state(page: Any, state: str) -> None:
    page.wait_for_function("(s) => document.body.dataset.state === s", arg=state, timeout=WAIT_MS)


def answer(page: Any, title: str, values: dict[str, int]) -> None:
    """Answer the questionnaire now on screen (its title names the phase) and submit."""
    quest = page.locator("#quest")
    quest.wait_for(state="visible", timeout=WAIT_MS)
    wait_text(page, "#quest-title", re.escape(title))
    assert page.locator("#quest fieldset").count() == len(values)
    for key, v in values.items():
        page.click(f"label[for='q-{key}-{v}']")
    page.click("#quest-submit")
    page.locator("#quest-thanks").wait_for(state="visible", timeout=WAIT_MS)


def error_log(page: Any) -> list[str]:
    errors: list[str] = []
    page.on("console", lambda m: errors.append(m.text) if m.type == "error" else None)
    page.on("pageerror", lambda e: errors.append(str(e)))
    return errors


def test_three_phase_plan_with_two_patient_pages(
    browser: Any, server: Any, api: Any, agents: Any, page: Any, shot: Any
) -> None:
    api.call("POST", "/api/patients", {"code": "P-101"})
    made = api.room(
        name="flow",
        users=2,
        predictor="cvmp",
        latency="0ms",
        # A trial lasts 8 s with its countdown: the window for the STOP below (pressed as soon
        # as the dashboard shows the trial running) and for each counter check.
        countdown_s=2.0,
        seconds=6.0,
        autostart=False,
        # Start runs the plan by itself, holding before each new phase for the next Start.
        pause_between_phases=True,
        patients=["P-101", ""],
        plan=PLAN,
    )
    rid, tokens = made["room"]["id"], made["tokens"]

    # Therapist: the room page. Next pressed while patients answer is refused (409) on purpose.
    page.allowed_errors.append("status of 409")
    page.set_viewport_size(DESK)
    login(page, server)
    page.goto(f"{server.base}/#/room/{rid}")
    page.wait_for_selector("#room-view:not([hidden])")
    wait_text(page, "#room-next", "baseline 1 of 1 · 4 trials left")
    page.evaluate(RECORD_JS, ["#room-trial", "#room-next"])

    # Two patient screens, each in its own browser context (a tablet and a phone).
    contexts = [browser.new_context(viewport=v) for v in (TABLET, PHONE)]
    pats = [c.new_page() for c in contexts]
    errs = [error_log(p) for p in pats]
    for i, p in enumerate(pats):
        p.goto(f"{server.base}/patient?token={tokens['patients'][i]}")
        p.wait_for_function("() => window.haptinet && window.haptinet.page.slot !== null")
        p.evaluate(RECORD_JS, ["#trial", "#phase"])
    wait_text(page, "#room-screens", "1 \\(P-101\\) ✓ open · 2 ✓ open")
    a, b = pats

    agents(tokens["terminals"])
    page.wait_for_selector("#room-state:text('ready')", timeout=WAIT_MS)

    # -- baseline: one solo trial, then its questionnaire on both screens ---------------------
    page.click("#btn-start")
    wait_text(page, "#room-clock", "countdown .*|[0-9.]+ of 6 s")
    for p in pats:
        wait_text(p, "#trial", "Trial 1 of 1")
        wait_text(p, "#phase", "Baseline \\(part 1 of 3\\)")
    wait_text(page, "#room-trial", "baseline 1 of 1 · score .*")
    for p in pats:
        p.locator("#quest").wait_for(state="visible", timeout=WAIT_MS)
    wait_text(page, "#room-trial", "1 done of 4")
    # The plan's run holds at the end of the phase (pause between phases).
    wait_text(page, "#room-clock", "paused between phases: Start runs the next phase")
    wait_text(page, "#room-answers", "baseline questionnaire: waiting for 1 \\(P-101\\), 2")
    assert page.locator("#btn-anyway").is_visible()

    # Next while they answer: refused, with a sentence; nothing starts behind the questionnaire.
    page.click("#btn-next")
    err = page.locator("#room-error")
    err.wait_for(state="visible", timeout=WAIT_MS)
    assert "still answering" in err.inner_text() and "slot(s) 0, 1" in err.inner_text()
    _, st = api.call("GET", f"/api/rooms/{rid}")
    assert st["state"] == "results" and st["trial"] is None

    answer(a, "Baseline: how was it?", {"engagement": 4, "haptic_realism": 3})
    wait_text(
        page, "#room-answers", "baseline questionnaire: answered 1 \\(P-101\\); waiting for 2"
    )
    shot(b, "session-patient-phone-questionnaire", docs="patient-phone.png")
    answer(b, "Baseline: how was it?", {"engagement": 2, "haptic_realism": 5})
    wait_text(page, "#room-answers", "none awaited")
    assert page.locator("#btn-anyway").is_hidden()
    wait_text(page, "#room-next", "training 1 of 2 · 3 trials left")

    # -- training: trial 1 (Next: one trial) is STOPped; Start re-runs it as trial 1 of 2 and
    # the plan runs on by itself to trial 2 of 2, then holds before the final test. ----------
    page.click("#btn-next")
    page.wait_for_selector("#room-state:text('running')", timeout=WAIT_MS)
    page.click("#stop-button")
    page.wait_for_selector("#room-state:text('stopped')", timeout=WAIT_MS)
    _, st = api.call("GET", f"/api/rooms/{rid}")
    assert (st["last_result"]["status"], st["last_result"]["in_phase"]) == ("stopped", 1)
    for p in pats:
        wait_text(p, "#status", "Your therapist stopped the trial. Please wait…")
        wait_text(p, "#trial", "Trial 1 of 2")
    wait_text(page, "#room-next", "training 1 of 2 · 3 trials left")
    wait_text(page, "#room-trial", "1 done of 4")
    wait_text(page, "#room-clock", "waiting for Start \\(or Next for one trial\\)")  # STOP ends it

    page.click("#btn-start")
    for p in pats:
        wait_state(p, "running")
        wait_text(p, "#trial", "Trial 1 of 2")
        wait_text(p, "#phase", "Training \\(part 2 of 3\\)")
    shot(a, "session-patient-tablet-training", docs="patient-tablet.png")
    wait_text(page, "#room-next", "training 2 of 2 · 2 trials left")
    for p in pats:  # between the two training trials: no questionnaire (the phase goes on)
        assert p.locator("#quest").is_hidden()
    for p in pats:  # no Next pressed: the plan's run starts it after the rest
        wait_text(p, "#trial", "Trial 2 of 2")
    for p in pats:
        p.locator("#quest").wait_for(state="visible", timeout=WAIT_MS)
    wait_text(page, "#room-trial", "3 done of 4")
    wait_text(page, "#room-clock", "paused between phases: Start runs the next phase")
    shot(page, "session-panel", docs="session-panel.png", full_page=False)

    # Patient 1 answers; patient 2 is still answering when the therapist starts anyway.
    coop = {
        "engagement": 5,
        "haptic_realism": 4,
        "cooperation_difficulty": 2,
        "cooperation_realism": 3,
    }
    answer(a, "Training: how was it?", coop)
    wait_text(
        page, "#room-answers", "training questionnaire: answered 1 \\(P-101\\); waiting for 2"
    )
    page.click("#btn-anyway")
    for p in pats:
        wait_text(p, "#trial", "Trial 1 of 1")
        wait_text(p, "#phase", "Final test \\(part 3 of 3\\)")
        wait_state(p, "running")
    assert b.locator("#quest").is_hidden()  # the game, not the questionnaire, while it runs

    # -- post-test ends: patient 2 gets the training questionnaire back, then the post-test's
    # (never hidden by the first one's "Thank you" timer); patient 1 the post-test's.
    answer(b, "Training: how was it?", {**coop, "engagement": 1})
    answer(b, "Final test: how was it?", {"engagement": 3, "haptic_realism": 3})
    answer(a, "Final test: how was it?", {"engagement": 5, "haptic_realism": 2})
    for p in pats:
        p.locator("#quest").wait_for(state="hidden", timeout=WAIT_MS)
        wait_text(p, "#trial", "Session complete")
        wait_text(p, "#status", "The session is complete. Thank you!")
    page.wait_for_selector("#room-state:text('plan complete')", timeout=WAIT_MS)
    wait_text(page, "#room-trial", "4 done of 4")
    wait_text(page, "#room-answers", "none awaited")
    assert page.locator("#btn-start").is_disabled() and page.locator("#btn-next").is_disabled()
    wait_text(page, "#room-next", "nothing: every phase has run")

    # Every answer reached the records exactly once, as given.
    status, res = api.call("GET", f"/api/rooms/{rid}/results")
    assert status == 200, res
    got = sorted(
        (q["phase"], q["slot"], q["engagement"], q["haptic_realism"], q["cooperation_realism"])
        for ph in res["phases"]
        for q in ph["questionnaires"]
    )
    assert got == sorted(
        [
            ("baseline", 0, 4, 3, None),
            ("baseline", 1, 2, 5, None),
            ("training", 0, 5, 4, 3),
            ("training", 1, 1, 4, 3),
            ("post-test", 0, 5, 2, None),
            ("post-test", 1, 3, 3, None),
        ]
    )
    # … and the dashboard shows them, per phase and user.
    rows = page.locator("#answers-table tbody tr")
    page.wait_for_function(
        "() => document.querySelectorAll('#answers-table tbody tr').length === 6",
        timeout=WAIT_MS,
    )
    assert rows.count() == 6
    first = page.locator("#answers-table tbody tr[data-phase='baseline'][data-slot='0'] td")
    assert first.nth(0).inner_text() == "User 1 (P-101)" and first.nth(1).inner_text() == "4"

    # Every counter text either side ever showed was right (no "Trial 3 of 2", no "5 of 4").
    for p in pats:
        seen = p.evaluate("() => window.seen")
        bad = [
            t
            for t in seen["#trial"]
            if not re.fullmatch(r"Trial (1 of [12]|2 of 2)|Session complete|Trial —", t)
        ]
        assert not bad, seen["#trial"]
        assert set(seen["#phase"]) <= {
            "",
            "Baseline (part 1 of 3)",
            "Training (part 2 of 3)",
            "Final test (part 3 of 3)",
        }, seen["#phase"]
    seen = page.evaluate("() => window.seen")
    for t in seen["#room-trial"]:
        m = re.fullmatch(r"(\d) done of 4|(baseline|training|post-test) (\d) of (\d) · score .*", t)
        assert m, t
        assert (m[1] and int(m[1]) <= 4) or (m[3] and int(m[3]) <= int(m[4])), t
    for p, e in zip(pats, errs, strict=True):
        assert not e, (p.url, e)
    for c in contexts:
        c.close()
