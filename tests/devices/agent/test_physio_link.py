"""The agent's physiological link (devices.agent.physio_link) against a small HTTP server in
this process: a trial's window is cut on the server clock, written as XDF with its markers and
uploaded with the terminal's token; a server that fails is retried; a recording the server
never takes is kept on disk and said."""

from __future__ import annotations

import asyncio
import json
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from aiohttp import web
from aiohttp.test_utils import TestServer

from devices.agent.physio_link import PhysioLink, http_base
from physio.xdf import Stream, read_xdf


class FakeRecorder:
    """A recorder whose one EEG stream holds 40 s at 100 Hz stamped 100-140 s locally."""

    def __init__(self) -> None:
        self.missing = ["amp-emg"]
        self.buffers: dict[str, Any] = {}
        self.cut: list[tuple[float, float, float]] = []

    def window(self, start_s: float, end_s: float, offset_s: float) -> list[Stream]:
        self.cut.append((start_s, end_s, offset_s))
        t = 100.0 + np.arange(4000) / 100.0 + offset_s
        keep = (t >= start_s) & (t < end_s)
        keep[1500:1505] = False  # 5 samples lost on the way (local 115.00-115.04 s)
        return [
            Stream("amp-eeg", "EEG", ("F3", "F4"), 100.0, t[keep], np.ones((int(keep.sum()), 2)))
        ]

    def status(self) -> dict[str, Any]:
        return {"streams": [{"name": "amp-eeg"}], "missing": self.missing}

    def close(self) -> None:
        pass


async def serve(fail_first: int) -> tuple[TestServer, list[dict[str, Any]]]:
    got: list[dict[str, Any]] = []
    calls = {"n": 0}

    async def upload(request: web.Request) -> web.Response:
        calls["n"] += 1
        if calls["n"] <= fail_first:
            return web.json_response({"error": "restarting"}, status=503)
        form = await request.post()
        file, summary = form["file"], form["summary"]
        assert isinstance(file, web.FileField)
        # A part with a content type comes as bytes (aiohttp), a plain one as text.
        text = bytes(summary).decode() if isinstance(summary, bytes | bytearray) else summary
        got.append(
            {
                "auth": request.headers.get("Authorization"),
                "summary": json.loads(str(text)),  # the JSON the agent sent
                "xdf": file.file.read(),
            }
        )
        return web.json_response({"ok": True}, status=201)

    async def status(request: web.Request) -> web.Response:
        got.append({"status": await request.json()})
        return web.json_response({"ok": True})

    app = web.Application()
    app.router.add_post("/api/terminal/physio", upload)
    app.router.add_post("/api/terminal/physio/status", status)
    server = TestServer(app, host="127.0.0.1")
    await server.start_server()
    return server, got


def link(tmp_path: Path, lines: list[str]) -> tuple[PhysioLink, FakeRecorder]:
    rec = FakeRecorder()
    physio = PhysioLink(
        rec,  # type: ignore[arg-type]
        None,
        directory=tmp_path / "kept",
        offset=lambda: 1000.0,  # server = local + 1000
        say=lines.append,
        warn=lines.append,
        retry_s=0.01,
    )
    return physio, rec


def test_http_base_follows_the_terminal_url() -> None:
    assert http_base("ws://127.0.0.1:8080/ws/terminal") == "http://127.0.0.1:8080"
    assert http_base("wss://clinic.example/ws/terminal") == "https://clinic.example"


@pytest.mark.asyncio
async def test_a_trial_is_cut_to_its_window_and_uploaded_after_a_failing_attempt(
    tmp_path: Path,
) -> None:
    server, got = await serve(fail_first=1)
    lines: list[str] = []
    physio, rec = link(tmp_path, lines)
    try:
        physio.on_welcome(f"ws://127.0.0.1:{server.port}/ws/terminal", "tok-1", None)  # type: ignore[arg-type]
        physio.on_start(trial=4, t0=1110.0, seconds=8.0)
        # The referee's events of this trial are marked; another trial's, or the room's, not.
        physio.on_event(4, "catch", 1, t_server_s=1111.25)
        physio.on_event(4, "partner_dropped", 0, t_server_s=1112.0)
        physio.on_event(3, "catch", 9, t_server_s=1112.5)
        physio.on_event(4, "miss", 1, t_server_s=1113.5)
        physio.on_end(4, "complete", t_server_s=1118.2)
        physio.on_event(4, "catch", 2, t_server_s=1118.3)  # after the end message: not kept
        await physio.close(timeout_s=20.0)
    finally:
        await server.close()
    uploads = [g for g in got if "xdf" in g]
    assert len(uploads) == 1, lines
    up = uploads[0]
    assert up["auth"] == "Bearer tok-1"
    # The samples lost inside this trial's window are counted from its timestamps.
    assert up["summary"] == {"trial": 4, "missing": ["amp-emg"], "dropped": {"amp-eeg": 5}}
    # Cut 2 s before the game's start to 1 s after its end (the end is the start + 8 s: the
    # end message came 0.2 s later), with the offset of the moment.
    assert rec.cut == [(1108.0, 1119.0, 1000.0)]
    info, streams = read_xdf(tmp_path / "kept" / "trial-4.xdf")
    assert (info["trial"], float(info["t0"]), float(info["seconds"])) == ("4", 1110.0, 8.0)
    eeg = next(s for s in streams if s.name == "amp-eeg")
    assert eeg.timestamps[0] == pytest.approx(1108.0) and eeg.timestamps.size == 1100 - 5
    marks = next(s for s in streams if s.type == "Markers")
    assert [str(v[0]) for v in marks.samples] == [
        "trial_start",
        "catch:1",
        "miss:1",
        "trial_end:complete",
    ]
    assert list(marks.timestamps) == [1110.0, 1111.25, 1113.5, 1118.0]
    assert up["xdf"] == (tmp_path / "kept" / "trial-4.xdf").read_bytes()
    assert any("upload of trial 4 refused: 503" in line for line in lines)
    assert physio.uploaded == [4] and physio.kept == []
    # The lobby was told what was missing.
    assert {"streams": [{"name": "amp-eeg"}], "missing": ["amp-emg"]} in [
        g.get("status") for g in got
    ]


@pytest.mark.asyncio
async def test_a_recording_the_server_never_takes_is_kept_and_said(tmp_path: Path) -> None:
    server, got = await serve(fail_first=100)
    lines: list[str] = []
    physio, _rec = link(tmp_path, lines)
    try:
        physio.on_welcome(f"ws://127.0.0.1:{server.port}/ws/terminal", "tok-1", None)  # type: ignore[arg-type]
        physio.on_start(trial=1, t0=1110.0, seconds=8.0)
        physio.on_end(1, "stopped", t_server_s=1113.0)  # stopped early: cut at the stop
        await physio.close(timeout_s=20.0)
    finally:
        await server.close()
    assert physio.uploaded == [] and physio.kept == [tmp_path / "kept" / "trial-1.xdf"]
    assert any("not uploaded; its recording is kept at" in line for line in lines)
    _info, streams = read_xdf(physio.kept[0])
    marks = next(s for s in streams if s.type == "Markers")
    assert [str(v[0]) for v in marks.samples] == ["trial_start", "trial_end:stopped"]
    assert float(marks.timestamps[1]) == 1113.0
    assert not [g for g in got if "xdf" in g]


@pytest.mark.asyncio
async def test_an_end_of_another_trial_records_nothing(tmp_path: Path) -> None:
    lines: list[str] = []
    physio, rec = link(tmp_path, lines)
    physio.on_start(trial=2, t0=1110.0, seconds=8.0)
    physio.on_end(1, "complete", t_server_s=1118.0)
    await asyncio.sleep(0)
    await physio.close(timeout_s=5.0)
    assert rec.cut == [] and physio.uploaded == [] and physio.kept == []
