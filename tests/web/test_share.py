"""In the dashboard, a therapist shares a patient with a colleague: until then the colleague's
dashboard does not list the patient and its page finds nothing; afterwards both do, and a
colleague who tries to share it on is refused with the server's sentence."""

from __future__ import annotations

import subprocess
import sys
from typing import Any

from tests.web.conftest import USER
from tests.web.test_dashboard import login

COLLEAGUE, COLLEAGUE_PW = "ben", "ben's long password"


def _login_as(page: Any, server: Any, user: str, password: str) -> None:
    page.goto(server.base + "/")
    page.fill("#login-user", user)
    page.fill("#login-pass", password)
    page.click("#login-button")
    page.wait_for_selector("#home-view:not([hidden])")


def test_a_patient_shared_in_the_dashboard_is_the_colleagues_to_read(
    server: Any, api: Any, page: Any, browser: Any
) -> None:
    data_dir = server.proc.args[server.proc.args.index("--data-dir") + 1]
    subprocess.run(
        [sys.executable, "-m", "haptinet", "user", "add", COLLEAGUE, "--password-stdin",
         "--data-dir", data_dir],
        input=COLLEAGUE_PW, text=True, check=True, capture_output=True,
    )  # fmt: skip
    assert api.call("POST", "/api/patients", {"code": "P-904", "notes": "left side"})[0] == 201
    other = browser.new_context().new_page()
    other_errors: list[str] = []
    other.on("pageerror", lambda e: other_errors.append(str(e)))
    _login_as(other, server, COLLEAGUE, COLLEAGUE_PW)
    other.wait_for_selector("#patients-list")
    assert other.locator("#patients-list a:has-text('P-904')").count() == 0

    login(page, server)
    page.goto(server.base + "/#/patient/P-904")
    page.wait_for_selector("#patient-view:not([hidden])")
    page.allowed_errors.append("status of 400")  # the unknown colleague, on purpose
    page.fill("#share-user", "nobody")
    page.click("#share-button")
    page.wait_for_selector("#share-error:not([hidden])")
    assert "unknown therapist 'nobody'" in page.inner_text("#share-error")
    page.fill("#share-user", COLLEAGUE)
    page.click("#share-button")
    page.wait_for_selector(f"#messages .msg:has-text('P-904 shared with {COLLEAGUE}')")
    assert page.locator("#share-error").is_hidden()

    other.reload()
    other.wait_for_selector("#patients-list a:has-text('P-904')")
    other.goto(server.base + "/#/patient/P-904")
    other.wait_for_selector("#patient-view:not([hidden])")
    assert other.input_value("#patient-notes-edit") == "left side"
    # The colleague reads it, but sharing it on is its therapist's (or an administrator's).
    other.fill("#share-user", USER)
    other.click("#share-button")
    other.wait_for_selector("#share-error:not([hidden])")
    assert "only the patient's own therapist" in other.inner_text("#share-error")
    other.context.close()
    assert not other_errors, other_errors
