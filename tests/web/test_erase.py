"""In the dashboard, an administrator erases a patient: the card is there for administrators only,
its button wakes only when the code typed is the patient's, and afterwards the patient is gone
from the list, its pages answer 404 and the audit log has the entry."""

from __future__ import annotations

import subprocess
import sys
from typing import Any

from tests.web.conftest import USER
from tests.web.test_dashboard import login


def test_an_administrator_erases_a_patient_with_the_code_typed_again(
    server: Any, api: Any, page: Any
) -> None:
    assert api.call("POST", "/api/patients", {"code": "P-901"})[0] == 201
    assert api.call("POST", "/api/patients", {"code": "P-902"})[0] == 201
    # As a therapist: no erase card.
    login(page, server)
    page.goto(server.base + "/#/patient/P-901")
    page.wait_for_selector("#patient-view:not([hidden])")
    assert page.locator("#erase-card").is_hidden()
    # Made an administrator on the server's console; the dashboard asks who it is on load.
    data_dir = server.proc.args[server.proc.args.index("--data-dir") + 1]
    subprocess.run(
        [sys.executable, "-m", "haptinet", "user", "role", USER, "admin", "--data-dir", data_dir],
        check=True,
        capture_output=True,
    )
    page.reload()
    page.wait_for_selector("#erase-card:not([hidden])")
    assert page.get_attribute("#patient-json", "href") == "/api/patients/P-901/export"
    button = page.locator("#erase-button")
    page.fill("#erase-confirm", "P-902")  # the other patient's code
    assert button.is_disabled()
    page.fill("#erase-confirm", "P-901")
    assert button.is_enabled()
    button.click()
    page.wait_for_selector("#home-view:not([hidden])")
    assert "Patient P-901 erased" in page.inner_text("#home-notice")
    page.wait_for_selector("#patients-list a:has-text('P-902')")
    assert page.locator("#patients-list a:has-text('P-901')").count() == 0
    api.login()
    assert api.call("GET", "/api/patients/P-901/csv")[0] == 404
    status, audit = api.call("GET", "/api/audit")
    assert status == 200
    assert [(e["actor"], e["target"], e["status"]) for e in audit["entries"]
            if e["action"] == "patient.erase"] == [(USER, "code=P-901", 200)]  # fmt: skip
