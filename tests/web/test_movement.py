"""The movement metrics in the dashboard (issue 14 item 5): per trial and user in a room's
results, and per patient a trend over sessions, from two real trials (two rooms, simulated
agents)."""

from __future__ import annotations

import re
import time
from typing import Any

from tests.web.test_dashboard import login

NUMBER = re.compile(r"^-?\d+\.\d+( s)?$")


def _run_one_trial(api: Any, agents: Any, name: str) -> str:
    room = api.room(name=name, users=1, condition="solo", seconds=4, trials=1, patients=["P-301"])
    rid = room["room"]["id"]
    agents(room["tokens"]["terminals"])
    deadline = time.monotonic() + 30
    while not all(t["connected"] for t in api.call("GET", f"/api/rooms/{rid}")[1]["terminals"]):
        assert time.monotonic() < deadline, "the agent did not connect"
        time.sleep(0.2)
    status, body = api.call("POST", f"/api/rooms/{rid}/start", {})
    assert status == 200, body
    deadline = time.monotonic() + 40
    # The room counts the trial done before the records writer has stored its results.
    while [t["status"] for t in api.call("GET", f"/api/rooms/{rid}/trials")[1]["trials"]] != [
        "complete"
    ]:
        assert time.monotonic() < deadline, "the trial's results were not recorded"
        time.sleep(0.3)
    return str(rid)


def test_results_and_patient_history_show_movement_metrics(
    server: Any, api: Any, agents: Any, page: Any, shot: Any
) -> None:
    api.call("POST", "/api/patients", {"code": "P-301", "notes": ""})
    first = _run_one_trial(api, agents, "monday")
    _run_one_trial(api, agents, "thursday")

    login(page, server)
    page.goto(server.base + f"/#/room/{first}")
    page.wait_for_selector("#movement-table tbody tr", timeout=15_000)
    head = page.locator("#movement-table thead th").all_inner_texts()
    assert head[:5] == ["Trial", "User", "Score", "Tracking MAE", "Force"]
    assert head[5:] == ["SPARC", "LDLJ", "Movement time", "Peaks/s", "Path ratio"]
    row = page.locator("#movement-table tbody tr").first
    cells = {
        k: row.locator(f"td[data-metric={k}]").inner_text()
        for k in ("sparc", "ldlj", "movement_time_s", "peaks_per_s", "path_length_ratio")
    }
    # A simulated person tracking the target: every figure computed, shown as a number.
    assert all(NUMBER.match(v) for v in cells.values()), cells
    assert float(cells["sparc"]) < 0 and float(cells["path_length_ratio"]) > 0
    assert "User 1 (P-301)" in row.inner_text()
    shot(page, "dashboard-movement-results")

    page.goto(server.base + "/#/patient/P-301")
    page.wait_for_selector("#patient-view:not([hidden]) #patient-sessions tbody tr")
    assert page.locator("#patient-sessions tbody tr").count() == 2
    assert page.locator("#chart-trend-sparc circle.point").count() == 2
    assert page.locator("#chart-trend-score circle.point").count() == 2
    assert page.locator("#chart-trend-sparc polyline").count() == 1  # the trend line
    desc = page.locator("#chart-trend-sparc desc").text_content() or ""
    assert desc.count("session ") == 2
    shot(page, "dashboard-movement-trend")
    sparc_cells = page.locator("#patient-trials td[data-metric=sparc]").all_inner_texts()
    assert len(sparc_cells) == 2 and all(NUMBER.match(v) for v in sparc_cells), sparc_cells
