"""No element covers another (issue 11, findings 10, 11, 13): the key controls of the dashboard's
pages and of the patient page at 1366×900, 1024×768 and 390×844, each scrolled into view as a
person would, checked against each other and the fixed STOP button and messages by their
bounding boxes; the room page opens at its top after "Create room".
"""

from __future__ import annotations

from typing import Any

from tests.web.test_dashboard import login

SIZES = [(1366, 900), (1024, 768), (390, 844)]
WAIT_MS = 90_000  # a failure bound on a busy machine, not a speed requirement

# For each element matching the selectors: scroll it to the middle of the viewport (the browser
# clamps at the page's ends, which is where fixed buttons cover the last controls), then list
# what its box intersects: another key control, STOP or a message, or the viewport's edge.
OVERLAP_JS = """
(sels) => {
  const vis = (e) => {
    const r = e.getBoundingClientRect(), cs = getComputedStyle(e);
    return r.width > 0 && r.height > 0 && cs.visibility !== "hidden" && !e.closest("[hidden]");
  };
  const items = [];
  for (const s of sels) {
    for (const e of document.querySelectorAll(s)) if (vis(e)) items.push([s, e]);
  }
  const overlays = [...document.querySelectorAll("#stop-button, #messages .msg")].filter(vis);
  const area = (a, b) => Math.max(0, Math.min(a.right, b.right) - Math.max(a.left, b.left))
    * Math.max(0, Math.min(a.bottom, b.bottom) - Math.max(a.top, b.top));
  const name = (e) => e.id ? "#" + e.id : e.tagName.toLowerCase() + "." + e.className;
  const hits = [];
  for (const [s, e] of items) {
    e.scrollIntoView({ block: "center", inline: "center" });
    const r = e.getBoundingClientRect();
    const label = `${s} "${e.textContent.trim().slice(0, 30)}"`;
    if (r.left < -1 || r.right > innerWidth + 1) hits.push([label, "the viewport's edge"]);
    for (const o of overlays) {
      const covered = area(r, o.getBoundingClientRect()) > 1;
      if (o !== e && !o.contains(e) && covered) hits.push([label, name(o)]);
    }
    for (const [s2, e2] of items) {
      if (e2 === e || e2.contains(e) || e.contains(e2)) continue;
      const other = `${s2} "${e2.textContent.trim().slice(0, 30)}"`;
      if (area(r, e2.getBoundingClientRect()) > 1) hits.push([label, other]);
    }
  }
  window.scrollTo(0, 0);
  return { checked: items.length, hits };
}
"""

ROOM_CONTROLS = [
    "#btn-start", "#btn-pause", "#btn-next", "#btn-close", "#room-state", "#room-next",
    "#lobby-table th", "#lobby-table td", ".patient-link", ".link-box button", "#room-timeline li",
    "#answers-table td",
]  # fmt: skip
PATIENT_CONTROLS = ["#trial", "#phase", "#status", "#score", "#caught"]
QUEST_CONTROLS = ["#quest-title", "#quest legend", "#quest .choice", "#quest-submit", "#quest-more"]


def no_overlap(page: Any, sels: list[str], where: str, minimum: int) -> None:
    res = page.evaluate(OVERLAP_JS, sels)
    assert res["checked"] >= minimum, f"{where}: only {res['checked']} controls found"
    assert not res["hits"], f"{where}: {res['hits']}"


def test_no_control_covers_another_at_three_sizes(
    server: Any, api: Any, agents: Any, page: Any, browser: Any, shot: Any
) -> None:
    api.call("POST", "/api/patients", {"code": "P-300"})
    made = api.room(
        name="layout",
        users=1,
        condition="solo",
        predictor="cvmp",
        countdown_s=1.0,
        seconds=2.0,
        trials=1,
        autostart=True,
        patients=["P-300"],
    )
    rid, tokens = made["room"]["id"], made["tokens"]
    login(page, server)
    page.goto(f"{server.base}/#/room/{rid}")
    page.wait_for_selector("#room-view:not([hidden])")
    agents(tokens["terminals"])
    # One trial ends (its results, answers table and the history's CSV links exist then).
    page.wait_for_selector("#room-state:text('plan complete')", timeout=WAIT_MS)
    patient = browser.new_context().new_page()
    patient.goto(f"{server.base}/patient?token={tokens['patients'][0]}")
    quest = patient.locator("#quest")
    quest.wait_for(state="visible", timeout=WAIT_MS)  # the phase's questionnaire: owed

    for w, h in SIZES:
        size = f"{w}×{h}"
        page.set_viewport_size({"width": w, "height": h})
        page.goto(f"{server.base}/#/room/{rid}")
        page.wait_for_selector("#lobby-table tbody tr", timeout=WAIT_MS)
        page.wait_for_selector(".patient-link", timeout=WAIT_MS)
        no_overlap(page, ROOM_CONTROLS, f"room page {size}", 10)
        # The previous size's table must not answer the wait for this one.
        page.evaluate("() => document.getElementById('patient-trials').replaceChildren()")
        page.goto(f"{server.base}/#/patient/P-300")
        page.wait_for_selector("#patient-trials a[download]", timeout=WAIT_MS)
        no_overlap(page, ["#patient-trials a", "#patient-csv", "#notes-form button"], size, 3)
        page.goto(f"{server.base}/#/")
        page.wait_for_selector("#room-create", timeout=WAIT_MS)
        no_overlap(page, ["#room-create", "#patient-add", "#patients-list a"], f"home {size}", 3)

        patient.set_viewport_size({"width": w, "height": h})
        no_overlap(patient, QUEST_CONTROLS, f"solo questionnaire {size}", 12)
        # The four-question form (a co-op phase), opened directly: its layout, not its trigger.
        patient.evaluate("() => window.haptinet.page.quest.show('training', false, 'Training')")
        patient.wait_for_selector("#quest fieldset >> nth=3")
        no_overlap(patient, QUEST_CONTROLS, f"co-op questionnaire {size}", 22)
        # Questions below the fold are announced on screen, never hidden without a cue.
        below = patient.evaluate(
            "() => { const q = document.getElementById('quest');"
            " return q.scrollHeight - q.clientHeight > 4; }"
        )
        assert patient.locator("#quest-more").is_visible() == below, size
        if w == 1024:
            shot(patient, "layout-patient-tablet-questionnaire", full_page=False)
        patient.evaluate("() => window.haptinet.page.quest.hide()")
        no_overlap(patient, PATIENT_CONTROLS, f"patient HUD {size}", 4)
        assert patient.locator("#trial").evaluate("e => e.getClientRects().length") == 1

    # "Create room" opens the room page at its top, and the message covers no control.
    page.set_viewport_size({"width": 1366, "height": 900})
    page.goto(f"{server.base}/#/")
    page.wait_for_selector("#room-create")
    page.locator("#room-create").scroll_into_view_if_needed()
    page.click("#room-create")
    page.wait_for_selector("#room-view:not([hidden])", timeout=WAIT_MS)
    page.locator("#messages .msg").first.wait_for(timeout=WAIT_MS)
    assert page.evaluate("() => window.scrollY") == 0
    no_overlap(page, ROOM_CONTROLS, "room page just created", 8)


def test_lobby_figures_that_mean_wrong_forces_are_in_the_warning_colour(
    page: Any, server: Any
) -> None:
    page.goto(f"{server.base}/")
    page.wait_for_selector("#login-view:not([hidden])")
    out = page.evaluate("""async () => {
        const m = await import('/static/js/dash_session.js');
        const cell = (v, limit) => {
          const td = m.lateCell(v, limit, 'loop lateness', String(v));
          return [td.classList.contains('late'), td.textContent, td.title];
        };
        return { late: cell(1.8, m.LOOP_P99_WARN_MS), fine: cell(0.4, m.LOOP_P99_WARN_MS),
                 none: cell(null, m.LOOP_P99_WARN_MS),
                 plain: m.linkLimit({ latency: '30ms' }),
                 named: m.linkLimit({ latency: 'intercity-ab' }) };
    }""")
    late, text, title = out["late"]
    assert late and "forces late" in text and "over 1 ms" in title
    assert out["fine"] == [False, "0.4", ""] and out["none"][0] is False
    assert out["plain"] == 40 and out["named"] is None  # 30 ms emulated + 10 ms excess
