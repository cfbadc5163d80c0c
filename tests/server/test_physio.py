"""The physiological channels on the server (issue 18): a terminal's XDF upload, its refusals,
the stream report in the room status, a trial's recordings and report, damaged files, the
patient CSV's columns and erasure (server.api_physio, server.records.physio)."""

from __future__ import annotations

import asyncio
import csv
import hashlib
import io
import statistics
import threading
import time
from pathlib import Path
from typing import Any

import aiohttp
import numpy as np
import orjson
import pytest

from physio.channels import EEG_CHANNELS, MUSCLES
from physio.report import trial_report
from physio.signals import synth_eeg, synth_semg
from physio.xdf import Stream, write_xdf
from server import auth, physio_analysis
from server.keys import PHYSIO
from server.records import LogRow, log_block
from tests.server.harness import (
    PASSWORD,
    Running,
    create_room,
    running_server,
    therapist_session,
)

T0 = 1234.5  # the trial's game start on the server clock, in its log (exact in binary)
SECONDS = 16.0


def _streams(slot: int, *, seconds: float = SECONDS, seed: int = 0) -> list[Stream]:
    """EEG (256 Hz, the emulator's montage) and sEMG (1 kHz, the eight muscles) around the
    trial, synthetic; every terminal's muscles follow one shared 2 Hz activation (the pair's
    coherence), plus its own noise."""
    rng = np.random.default_rng(100 + slot + seed)
    start, span = T0 - 1.5, seconds + 3.0
    fs_eeg, fs_emg = 256.0, 1000.0
    n_eeg, n_emg = int(span * fs_eeg), int(span * fs_emg)
    t_eeg = start + np.arange(n_eeg) / fs_eeg
    t_emg = start + np.arange(n_emg) / fs_emg
    eeg = synth_eeg(n_eeg, fs_eeg, rng, beta_gain=1.0 + 0.5 * slot)
    act = 0.4 + 0.3 * np.sin(2 * np.pi * 2.0 * (t_emg - start))[:, None]
    emg = synth_semg(np.repeat(act, len(MUSCLES), axis=1), fs_emg, rng)
    return [
        Stream(f"emu-eeg-{slot}", "EEG", EEG_CHANNELS, fs_eeg, t_eeg, eeg, synthetic=True),
        Stream(f"emu-emg-{slot}", "EMG", MUSCLES, fs_emg, t_emg, emg, synthetic=True),
    ]


def _xdf(streams: list[Stream]) -> bytes:
    buf = io.BytesIO()
    write_xdf(buf, streams)
    return buf.getvalue()


async def _recorded_trial(
    srv: Running, room_id: str, number: int = 1, patients: tuple[str | None, ...] = (None, None)
) -> int:
    """A finished trial of the room in the records, with log rows that put its t0 at T0."""
    w = srv.hub.writer
    rec = await w.call(
        w.store.start_trial, room_id, number, "haptic", 10.0, "cvmp", "0ms", len(patients),
        SECONDS, "multisine", 7, time.time(), list(patients),
    )  # fmt: skip
    rows = [
        LogRow(slot, k, T0 + g, g, T0 + g, 0.0, 0.0, 0.0, 0.0, 1.0, 0)
        for k, g in enumerate((0.5, 0.75, 1.0))
        for slot in range(len(patients))
    ]
    await w.call(w.store.append_log_block, rec.id, log_block.encode(rows))
    await w.call(
        w.store.finish_trial, rec.id, time.time(), "complete", {"score": 1.0},
        [{} for _ in patients],
    )  # fmt: skip
    return int(rec.id)


async def _upload(
    anon: aiohttp.ClientSession,
    token: str,
    summary: dict[str, Any] | bytes,
    file: bytes | None = None,
) -> aiohttp.ClientResponse:
    form = aiohttp.FormData()
    raw = summary.decode() if isinstance(summary, bytes) else orjson.dumps(summary).decode()
    form.add_field("summary", raw, content_type="application/json")
    if file is not None:
        form.add_field("file", file, filename="t.xdf", content_type="application/octet-stream")
    return await anon.post(
        "/api/terminal/physio", data=form, headers={"Authorization": f"Bearer {token}"}
    )


def _rows(srv: Running) -> list[tuple[Any, ...]]:
    """Every physio_recordings row, read straight from the database."""
    store = srv.hub.writer.store
    with store._tx() as c:
        return list(c.execute("SELECT trial_id, slot, sha256, bytes FROM physio_recordings"))


def _files(data_dir: Path) -> list[str]:
    root = data_dir / "physio"
    return sorted(str(p.relative_to(data_dir)) for p in root.rglob("*") if p.is_file())


@pytest.mark.asyncio
async def test_an_upload_is_stored_once_and_a_retry_replaces_it(tmp_path: Path) -> None:
    async with running_server(tmp_path) as srv, therapist_session(srv.base) as s:
        room = await create_room(s, users=2)
        rid, terminal = room["room"]["id"], room["tokens"]["terminals"][1]
        tid = await _recorded_trial(srv, rid)
        data = _xdf(_streams(1, seconds=4.0))
        async with aiohttp.ClientSession(srv.base) as anon:
            r = await _upload(anon, terminal, {"trial": 1, "missing": [], "dropped": {}}, data)
            assert r.status == 201, await r.text()
            got = await r.json()
            sha = hashlib.sha256(data).hexdigest()
            assert got == {
                "trial_id": tid, "slot": 1, "sha256": sha, "bytes": len(data), "streams": 2,
            }  # fmt: skip
            path = tmp_path / "physio" / rid / f"trial-{tid}-terminal-1.xdf"
            assert path.read_bytes() == data
            assert _rows(srv) == [(tid, 1, sha, len(data))]
            # The same upload again (an agent retrying): still one row, one file.
            r = await _upload(anon, terminal, {"trial": 1}, data)
            assert r.status == 201
            assert _rows(srv) == [(tid, 1, sha, len(data))]
            # A different recording for the same (trial, slot) replaces the first.
            other = _xdf(_streams(1, seconds=4.0, seed=1))
            r = await _upload(anon, terminal, {"trial": 1, "dropped": {"emu-emg-1": 40}}, other)
            assert r.status == 201
            sha2 = hashlib.sha256(other).hexdigest()
            assert sha2 != sha and _rows(srv) == [(tid, 1, sha2, len(other))]
            assert path.read_bytes() == other
            assert _files(tmp_path) == [f"physio/{rid}/trial-{tid}-terminal-1.xdf"]
        doc = await (await s.get(f"/api/trials/{tid}/physio")).json()
        (one,) = doc["recordings"]
        assert (one["slot"], one["status"], one["dropped"]) == (1, "ok", {"emu-emg-1": 40})
        assert [(x["name"], x["type"], x["samples"]) for x in one["streams"]] == [
            ("emu-eeg-1", "EEG", int(7.0 * 256)),
            ("emu-emg-1", "EMG", int(7.0 * 1000)),
        ]
        assert one["streams"][0]["first_s"] == pytest.approx(T0 - 1.5)
        assert one["streams"][0]["channels"] == list(EEG_CHANNELS)
        assert all(x["synthetic"] for x in one["streams"])
        assert doc["dropped"] == {"1": {"emu-emg-1": 40}}
        # The lobby hears it: the room status shows the last upload's losses.
        st = await (await s.get(f"/api/rooms/{rid}")).json()
        last = st["terminals"][1]["physio"]["last_upload"]
        assert last == {"trial": 1, "streams": 2, "missing": [], "dropped": {"emu-emg-1": 40}}


@pytest.mark.asyncio
async def test_refused_uploads_store_nothing(tmp_path: Path) -> None:
    async with (
        running_server(tmp_path, physio_max_bytes=4096) as srv,
        therapist_session(srv.base) as s,
    ):
        a = await create_room(s, users=2, name="A")
        b = await create_room(s, users=2, name="B")
        await _recorded_trial(srv, b["room"]["id"])  # room B's trial 1; room A has none
        small = _xdf([_tiny_stream()])
        assert len(small) < 4096
        ta = a["tokens"]["terminals"][0]
        ok = {"trial": 1}
        async with aiohttp.ClientSession(srv.base) as anon:
            r = await _upload(anon, "not-a-token", ok, small)
            assert r.status == 401 and (await r.json())["code"] == "auth"
            r = await anon.post("/api/terminal/physio", data=b"x")  # no token at all
            assert r.status == 401
            for role in ("viewer", "patients"):
                tok = b["tokens"][role] if role == "viewer" else b["tokens"][role][0]
                r = await _upload(anon, tok, ok, small)
                assert r.status == 403, role
            # Room A's token for trial 1, which only room B has.
            r = await _upload(anon, ta, ok, small)
            assert r.status == 404 and (await r.json())["code"] == "unknown_trial"
            tb = b["tokens"]["terminals"][0]
            r = await _upload(anon, tb, ok, b"PK\x03\x04 not an XDF file")
            assert r.status == 400 and (await r.json())["code"] == "not_xdf"
            r = await _upload(anon, tb, ok, b"XDF:" + bytes(range(200)))
            assert r.status == 400 and (await r.json())["code"] == "bad_xdf"
            for bad in (b"{", {"trial": "1"}, {"trial": 1, "missing": "emg"}, {"x": 1}):
                r = await _upload(anon, tb, bad, small)
                assert r.status == 400 and (await r.json())["code"] == "bad_summary", bad
            r = await _upload(anon, tb, ok, small + b"\0" * 4096)
            assert r.status == 413 and (await r.json())["code"] == "too_big"
            assert _rows(srv) == [] and _files(tmp_path) == []
            # And within the cap the same room's token is accepted.
            r = await _upload(anon, tb, ok, small)
            assert r.status == 201, await r.text()
            assert len(_rows(srv)) == 1


@pytest.mark.asyncio
async def test_the_last_trial_s_recording_is_taken_after_the_room_closed(tmp_path: Path) -> None:
    # A therapist closes the room as its last trial ends; the agents' uploads come seconds
    # later (devices/agent/physio_link.py), and must not be lost.
    async with running_server(tmp_path) as srv, therapist_session(srv.base) as s:
        made = await create_room(s, users=2, name="closing")
        rid, tokens = made["room"]["id"], made["tokens"]
        await _recorded_trial(srv, rid)
        r = await s.post(f"/api/rooms/{rid}/close", json={})
        assert r.status == 200, await r.text()
        small = _xdf([_tiny_stream()])
        async with aiohttp.ClientSession(srv.base) as anon:
            r = await _upload(anon, tokens["terminals"][1], {"trial": 1}, small)
            assert r.status == 201, await r.text()
            assert (await r.json())["slot"] == 1
            # Still the closed room's own trials only, and still only terminals.
            r = await _upload(anon, tokens["terminals"][0], {"trial": 2}, small)
            assert r.status == 404 and (await r.json())["code"] == "unknown_trial"
            r = await _upload(anon, tokens["patients"][0], {"trial": 1}, small)
            assert r.status == 401
            # The stream report is for a live room's lobby: refused once it closed.
            r = await anon.post(
                "/api/terminal/physio/status",
                json={"streams": [], "missing": []},
                headers={"Authorization": f"Bearer {tokens['terminals'][0]}"},
            )
            assert r.status == 401
        assert [(row[1], row[3]) for row in _rows(srv)] == [(1, len(small))]
        assert _files(tmp_path) == [f"physio/{rid}/trial-{_rows(srv)[0][0]}-terminal-1.xdf"]


@pytest.mark.asyncio
async def test_a_report_whose_first_request_went_away_is_computed_once_and_kept(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    gate = threading.Event()
    calls: list[int] = []

    def slow(*_: Any) -> dict[str, Any]:
        calls.append(1)
        assert gate.wait(30.0)
        return {"engagement": "computed"}

    monkeypatch.setattr(physio_analysis, "analyse", slow)
    cache = physio_analysis.ReportCache()
    first = asyncio.ensure_future(cache.report(tmp_path, 7, [], 0.0, 1.0))
    second = asyncio.ensure_future(cache.report(tmp_path, 7, [], 0.0, 1.0))
    while not calls:  # the computation has started in its thread
        await asyncio.sleep(0.01)
    first.cancel()  # the therapist who asked first left the page
    with pytest.raises(asyncio.CancelledError):
        await first
    gate.set()
    assert await second == {"engagement": "computed"}  # the other request still gets it
    assert await cache.report(tmp_path, 7, [], 0.0, 1.0) == {"engagement": "computed"}
    assert len(calls) == 1 and cache.computed == 1  # and it was kept


def _tiny_stream() -> Stream:
    t = T0 + np.arange(8) / 256.0
    return Stream("tiny", "EEG", ("F3",), 256.0, t, np.zeros((8, 1)))


@pytest.mark.asyncio
async def test_missing_streams_are_recorded_without_a_file(tmp_path: Path) -> None:
    async with running_server(tmp_path) as srv, therapist_session(srv.base) as s:
        room = await create_room(s, users=2)
        rid = room["room"]["id"]
        tid = await _recorded_trial(srv, rid)
        async with aiohttp.ClientSession(srv.base) as anon:
            r = await _upload(
                anon,
                room["tokens"]["terminals"][0],
                {"trial": 1, "missing": ["emu-eeg-0", "emu-emg-0"], "dropped": {}},
            )
            assert r.status == 201
            assert (await r.json())["sha256"] == "" and (await r.json())["bytes"] == 0
        doc = await (await s.get(f"/api/trials/{tid}/physio")).json()
        assert doc["missing"] == {"0": ["emu-eeg-0", "emu-emg-0"]}
        (one,) = doc["recordings"]
        assert (one["status"], one["path"], one["streams"]) == ("no_file", "", [])
        assert doc["report"] is None
        assert _files(tmp_path) == []


@pytest.mark.asyncio
async def test_the_stream_report_is_in_the_room_status(tmp_path: Path) -> None:
    async with running_server(tmp_path) as srv, therapist_session(srv.base) as s:
        room = await create_room(s, users=2)
        rid, tok = room["room"]["id"], room["tokens"]["terminals"][1]
        report = {
            "streams": [{"name": "emu-eeg-1", "type": "EEG", "channels": 6, "srate": 256}],
            "missing": ["emu-emg-1"],
        }
        async with aiohttp.ClientSession(srv.base) as anon:
            h = {"Authorization": f"Bearer {tok}"}
            r = await anon.post("/api/terminal/physio/status", json=report, headers=h)
            assert r.status == 200, await r.text()
            r = await anon.post(
                "/api/terminal/physio/status", json={"streams": [{"srate": 1}]}, headers=h
            )
            assert r.status == 400
            r = await anon.post(
                "/api/terminal/physio/status",
                json=report,
                headers={"Authorization": f"Bearer {room['tokens']['viewer']}"},
            )
            assert r.status == 403
        st = await (await s.get(f"/api/rooms/{rid}")).json()
        assert st["terminals"][0]["physio"] is None
        physio = st["terminals"][1]["physio"]
        assert physio["missing"] == ["emu-emg-1"]
        assert physio["streams"] == [
            {"name": "emu-eeg-1", "type": "EEG", "channels": 6, "srate": 256.0}
        ]


def _band_mean(pair: dict[str, Any]) -> float:
    return statistics.fmean(pair["band_1_3"].values())


@pytest.mark.asyncio
async def test_two_terminals_report_csv_damage_and_erasure(tmp_path: Path) -> None:
    async with running_server(tmp_path) as srv, therapist_session(srv.base) as s:
        assert (await s.post("/api/patients", json={"code": "P01"})).status == 201
        room = await create_room(s, users=2)
        rid = room["room"]["id"]
        tid = await _recorded_trial(srv, rid, patients=("P01", None))
        streams = {slot: _streams(slot) for slot in (0, 1)}
        files = {slot: _xdf(streams[slot]) for slot in (0, 1)}
        async with aiohttp.ClientSession(srv.base) as anon:
            for slot in (0, 1):
                tok = room["tokens"]["terminals"][slot]
                r = await _upload(anon, tok, {"trial": 1}, files[slot])
                assert r.status == 201, await r.text()
        # What physio's own analysis gives for these streams over [T0, T0 + SECONDS).
        expected = trial_report(streams, start_s=T0, seconds=SECONDS)
        assert set(expected["engagement"]) == {"0", "1"} and "0-1" in expected["coherence"]
        doc = await (await s.get(f"/api/trials/{tid}/physio")).json()
        assert (doc["start_s"], doc["seconds"]) == (T0, SECONDS)
        assert [c["status"] for c in doc["recordings"]] == ["ok", "ok"]
        rep = doc["report"]
        assert rep["synthetic"] is True
        for key in ("0", "1"):
            assert rep["engagement"][key]["mean_3_13"] == pytest.approx(
                expected["engagement"][key]["mean_3_13"]
            )
        assert rep["coherence"]["0-1"]["band_1_3"] == pytest.approx(
            expected["coherence"]["0-1"]["band_1_3"]
        )
        # The shared 2 Hz activation makes the pair coherent above the significance limit there.
        pair = rep["coherence"]["0-1"]
        at_2hz = pair["f_hz"].index(2.0)
        assert all(pair["msc"][m][at_2hz] > pair["limit"] for m in pair["muscles"])
        cache = srv.app[PHYSIO]
        computed = cache.computed
        again = await (await s.get(f"/api/trials/{tid}/physio")).json()
        assert again["report"] == rep and cache.computed == computed  # from the cache

        # The patient CSV: P01's row (slot 0) carries the results.
        text = await (await s.get("/api/patients/P01/csv")).text()
        (row,) = csv.DictReader(io.StringIO(text))
        assert row["physio_sha256"] == hashlib.sha256(files[0]).hexdigest()
        assert (row["physio_missing"], row["physio_dropped"], row["physio_synthetic"]) == (
            "",
            "",
            "1",
        )
        means = expected["engagement"]["0"]["mean_3_13"]
        assert float(row["ei_3_13_F3"]) == pytest.approx(means["F3"])
        assert float(row["ei_3_13_F4"]) == pytest.approx(means["F4"])
        assert float(row["ei_3_13_F3_F4"]) == pytest.approx(means["F3+F4"])
        coh = _band_mean(expected["coherence"]["0-1"])
        assert float(row["coherence_1_3"]) == pytest.approx(coh)
        name, value = row["coherence_1_3_pairs"].split("=")
        assert name == "0-1" and float(value) == pytest.approx(coh)

        # A file changed on disk is damaged: reported, not analysed.
        path = tmp_path / "physio" / rid / f"trial-{tid}-terminal-1.xdf"
        raw = bytearray(path.read_bytes())
        raw[-10] ^= 0xFF
        path.write_bytes(bytes(raw))
        doc = await (await s.get(f"/api/trials/{tid}/physio")).json()
        assert doc["damaged"] == [1]
        assert [c["status"] for c in doc["recordings"]] == ["ok", "damaged"]
        assert "SHA-256" in doc["recordings"][1]["problem"]
        assert set(doc["report"]["engagement"]) == {"0"} and doc["report"]["coherence"] == {}

        # Erasing P01 (an administrator) removes their slot's row and file; the partner's stay.
        w = srv.hub.writer
        admin_hash = auth.hash_password(PASSWORD, n=2**10)
        await w.call(w.store.add_therapist, "boss", admin_hash, time.time(), "admin")
        async with aiohttp.ClientSession(
            srv.base, cookie_jar=aiohttp.CookieJar(unsafe=True)
        ) as admin:
            r = await admin.post("/api/login", json={"username": "boss", "password": PASSWORD})
            assert r.status == 200
            r = await admin.post("/api/patients/P01/erase", json={"confirm": "P01"})
            assert r.status == 200, await r.text()
        assert _files(tmp_path) == [f"physio/{rid}/trial-{tid}-terminal-1.xdf"]
        assert [(r[0], r[1]) for r in _rows(srv)] == [(tid, 1)]


@pytest.mark.asyncio
async def test_a_real_trial_s_start_is_the_report_s_start(tmp_path: Path) -> None:
    """Over the wire: the trial's t0 (the ``start`` message) is what the report spans from."""
    from tests.server.harness import hello, recv_until, state_frame

    async with running_server(tmp_path) as srv, therapist_session(srv.base) as s:
        room = await create_room(s, users=1, condition="solo", countdown_s=0.2, seconds=2)
        rid, tok = room["room"]["id"], room["tokens"]["terminals"][0]
        ws, _ = await hello(srv.ws_base, tok)
        assert (await s.post(f"/api/rooms/{rid}/next", json={})).status == 200
        start = await recv_until(ws, "start")
        k = 0
        while srv.hub.now() < start["t0"] + 2.2:
            k += 1
            await ws.send(state_frame(k, srv.hub.now()))
            await asyncio.sleep(0.02)
        await recv_until(ws, "end")
        await ws.close()
        await srv.hub.flush_records()
        async with aiohttp.ClientSession(srv.base) as anon:
            r = await _upload(anon, tok, {"trial": start["trial"]}, _xdf([_tiny_stream()]))
            assert r.status == 201, await r.text()
            tid = (await r.json())["trial_id"]
        doc = await (await s.get(f"/api/trials/{tid}/physio")).json()
        assert doc["start_s"] == pytest.approx(start["t0"], abs=1e-9)
        assert doc["seconds"] == 2.0
        assert doc["report"]["trial"]["start_s"] == pytest.approx(start["t0"], abs=1e-9)
