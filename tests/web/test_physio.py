"""The physiological channels in the dashboard (issue 18): a room's trial with two terminals'
XDF uploads shows its engagement and coherence plots and says "synthetic"; a terminal whose
agent did not find a stream has a warning line in the lobby."""

from __future__ import annotations

import io
import json
import secrets
import time
import urllib.request
from typing import Any

from tests.server.test_physio import T0, _streams
from tests.web.test_dashboard import login


def _post_multipart(base: str, token: str, summary: dict[str, Any], data: bytes) -> int:
    boundary = secrets.token_hex(12)
    parts = [
        f'--{boundary}\r\nContent-Disposition: form-data; name="summary"\r\n'
        "Content-Type: application/json\r\n\r\n".encode()
        + json.dumps(summary).encode()
        + b"\r\n",
        f'--{boundary}\r\nContent-Disposition: form-data; name="file"; filename="t.xdf"\r\n'
        "Content-Type: application/octet-stream\r\n\r\n".encode()
        + data
        + b"\r\n",
        f"--{boundary}--\r\n".encode(),
    ]
    req = urllib.request.Request(base + "/api/terminal/physio", data=b"".join(parts), method="POST")
    req.add_header("Content-Type", f"multipart/form-data; boundary={boundary}")
    req.add_header("Authorization", f"Bearer {token}")
    with urllib.request.urlopen(req, timeout=30) as r:
        return int(r.status)


def _xdf_at(slot: int, start_s: float) -> bytes:
    """The server tests' synthetic streams, moved onto this trial's start."""
    from physio.xdf import Stream, write_xdf

    shifted = [
        Stream(
            s.name, s.type, s.channels, s.nominal_srate, s.timestamps - T0 + start_s,
            s.samples, synthetic=True,
        )
        for s in _streams(slot, seconds=9.0)
    ]  # fmt: skip
    buf = io.BytesIO()
    write_xdf(buf, shifted)
    return buf.getvalue()


def test_a_trial_with_recordings_shows_both_plots(
    server: Any, api: Any, agents: Any, page: Any, shot: Any
) -> None:
    # 9 s: enough for the coherence's two 4-s segments and the engagement's windows.
    room = api.room(name="physio", users=2, condition="solo", seconds=9, trials=1)
    rid = room["room"]["id"]
    tokens = room["tokens"]["terminals"]
    agents(tokens)
    deadline = time.monotonic() + 30
    while not all(t["connected"] for t in api.call("GET", f"/api/rooms/{rid}")[1]["terminals"]):
        assert time.monotonic() < deadline, "the agents did not connect"
        time.sleep(0.2)
    # Terminal 2's agent reports that it could not find its sEMG stream.
    status, body = api.call(
        "POST",
        "/api/terminal/physio/status",
        {"streams": [{"name": "emu-eeg-1", "type": "EEG", "channels": 6, "srate": 256}],
         "missing": ["emu-emg-1"]},
        headers={"Authorization": f"Bearer {tokens[1]}"},
    )  # fmt: skip
    assert status == 200, body
    status, body = api.call("POST", f"/api/rooms/{rid}/start", {})
    assert status == 200, body
    deadline = time.monotonic() + 60
    while [t["status"] for t in api.call("GET", f"/api/rooms/{rid}/trials")[1]["trials"]] != [
        "complete"
    ]:
        assert time.monotonic() < deadline, "the trial's results were not recorded"
        time.sleep(0.3)
    (trial,) = api.call("GET", f"/api/rooms/{rid}/trials")[1]["trials"]
    start_s = api.call("GET", f"/api/trials/{trial['id']}/physio")[1]["start_s"]
    for slot in (0, 1):
        assert (
            _post_multipart(server.base, tokens[slot], {"trial": 1}, _xdf_at(slot, start_s)) == 201
        )

    # The report is computed on its first request and kept (server.physio_analysis): asked for
    # here first, so that the page's wait below is for the page, not for a loaded machine's MNE
    # (beside a CPU hog per core and a second test worker it took longer than the 30 s).
    status, body = api.call("GET", f"/api/trials/{trial['id']}/physio", timeout=180.0)
    assert status == 200 and body["report"] is not None, body

    login(page, server)
    page.goto(server.base + f"/#/room/{rid}")
    page.wait_for_selector("#physio-lines li.physio-warning", timeout=15_000)
    warning = page.locator("#physio-lines li.physio-warning").first.inner_text()
    assert "terminal 2: LSL stream 'emu-emg-1' not found" in warning
    page.wait_for_selector("#trial-table tbody tr", timeout=15_000)
    page.click("button.physio-button")
    page.wait_for_selector("#chart-engagement", timeout=30_000)
    page.wait_for_selector("#chart-coherence", timeout=30_000)
    assert page.locator("#physio-synthetic").inner_text() == "synthetic"
    # One EI line per terminal; one bar per muscle and pair, and the significance limit.
    assert page.locator("#chart-engagement polyline.series-line").count() == 2
    assert page.locator("#chart-coherence rect.bar").count() == 8
    assert page.locator("#chart-coherence line.ref-line").count() == 1
    shot(page, "dashboard-physio")
