"""In the dashboard, an administrator reads the audit log: the link is there for administrators
only, the page lists the newest entries (who, what, on which, from where, the answer) and links
the whole log as CSV; a therapist who opens the page's address is refused by the server."""

from __future__ import annotations

import subprocess
import sys
from typing import Any

from tests.web.conftest import USER
from tests.web.test_dashboard import login


def test_an_administrator_reads_the_audit_log_in_the_dashboard(
    server: Any, api: Any, page: Any
) -> None:
    page.allowed_errors.append("status of 403")  # the therapist's refused read, on purpose
    assert api.call("POST", "/api/patients", {"code": "P-903"})[0] == 201
    assert api.call("POST", "/api/patients", {"code": "Jane Doe"})[0] == 400  # refused: a name
    login(page, server)
    assert page.locator("#audit-link").is_hidden()
    page.goto(server.base + "/#/audit")
    page.wait_for_selector("#audit-error:not([hidden])")
    assert "administrator" in page.inner_text("#audit-error")
    assert page.locator("#audit-table").count() == 0
    # Made an administrator on the server's console; the dashboard asks who it is on load.
    data_dir = server.proc.args[server.proc.args.index("--data-dir") + 1]
    subprocess.run(
        [sys.executable, "-m", "haptinet", "user", "role", USER, "admin", "--data-dir", data_dir],
        check=True,
        capture_output=True,
    )
    page.goto(server.base + "/#/")
    page.reload()
    page.wait_for_selector("#audit-link:not([hidden])")
    page.click("#audit-link")
    page.wait_for_selector("#audit-table")
    rows = page.locator("#audit-table tbody tr")
    actions = [rows.nth(i).get_attribute("data-action") for i in range(rows.count())]
    # Newest first: the refused read of the log above is among them, the patient added before.
    assert actions.index("audit.read") < actions.index("patient.create")
    created = page.locator("#audit-table tbody tr[data-action='patient.create']")
    cells = [c.inner_text() for c in created.nth(1).locator("td, th").all()]
    assert cells[1:6] == [USER, "patient.create", "–", "127.0.0.1", "201"], cells
    refused = [c.inner_text() for c in created.nth(0).locator("td, th").all()]
    assert refused[5] == "400", refused
    assert page.get_attribute("#audit-csv", "href") == "/api/audit?format=csv"
    # STOP stays at hand on this page too.
    assert page.locator("#stop-button").is_visible()
