"""The physiological channels' HTTP endpoints (issue 18; docs/protocol.md, "Physiological
recordings"):

* ``POST /api/terminal/physio`` — a terminal's agent uploads a trial's XDF recording (multipart:
  ``summary`` JSON and an optional ``file``), with its terminal token as ``Authorization: Bearer``;
* ``POST /api/terminal/physio/status`` — the agent says, before trials, which LSL streams it
  found and which it did not (shown in the room status and on the dashboard);
* ``GET /api/trials/{trial_id}/physio`` — a therapist reads a trial's recordings and their
  report (server.physio_analysis), under the same access rules as the trial's other records.

A terminal token is checked as its WebSocket hello is (``Hub.lookup_token``: the token hashed,
looked up among the live rooms' tokens, expiry checked) and must be a terminal's: its room and
slot are the upload's. Refusals are the API's ``{"error": …}`` with a ``code`` naming the kind.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import os
import time
from pathlib import Path
from typing import IO, Any, NoReturn

import orjson
from aiohttp import BodyPartReader, web

from server import access, physio_analysis, physio_files
from server.api_base import ACTOR, DETAIL, fail, json_response, read_body, therapist
from server.config import RoomConfig
from server.keys import DATA_DIR, HUB, PHYSIO, PHYSIO_MAX_BYTES
from server.physio_files import PhysioFileError
from server.records import PhysioRecording, RecordsError, TokenRecord, TrialRecord
from server.records.physio import MAX_STREAMS, dropped_counts, stream_names
from server.room import Room, RoomState

log = logging.getLogger("haptinet.server")

#: The ``summary`` part and the status body are small; this bounds them.
MAX_SUMMARY_BYTES = 64 * 1024
#: The upload is written to disk in pieces of this size (off the event loop).
WRITE_CHUNK_BYTES = 1 << 20


def refuse(status: type[web.HTTPException], code: str, message: str) -> NoReturn:
    raise status(
        text=orjson.dumps({"error": message, "code": code}).decode(),
        content_type="application/json",
    )


def too_big(cap: int, message: str) -> NoReturn:
    """413 (aiohttp's exception wants the limit as its first argument)."""
    raise web.HTTPRequestEntityTooLarge(
        cap,
        text=orjson.dumps({"error": message, "code": "too_big"}).decode(),
        content_type="application/json",
    )


def _bearer(request: web.Request) -> str:
    header = request.headers.get("Authorization", "")
    return header[7:] if header.startswith("Bearer ") else ""


def _uploader(request: web.Request) -> tuple[TokenRecord, Room | None]:
    """:func:`_terminal`, or a terminal token whose room closed on this server less than
    ``server.registry.UPLOAD_GRACE_S`` ago, with no room: the upload of the room's last trial
    may come after the therapist closed it."""
    token = _bearer(request)
    closed = request.app[HUB].lookup_closed_upload(token) if token else None
    if closed is None:
        return _terminal(request)
    request[ACTOR] = f"{closed.role}:{closed.room_id}/{closed.slot}"
    return closed, None


def _terminal(request: web.Request) -> tuple[TokenRecord, Room]:
    """The terminal token of ``Authorization: Bearer …`` and its live room: 401 without a
    valid token (unknown, expired, its room closed), 403 for another role's token."""
    token = _bearer(request)
    hub = request.app[HUB]
    rec = hub.lookup_token(token) if token else None
    if rec is None:
        refuse(web.HTTPUnauthorized, "auth", "a terminal token (Authorization: Bearer) is needed")
    request[ACTOR] = f"{rec.role}:{rec.room_id}/{rec.slot}"  # the audit's entry says who
    if rec.role != "terminal":
        refuse(web.HTTPForbidden, "auth", f"a {rec.role} token cannot upload recordings")
    room = hub.live_room(rec.room_id)
    if room is None or room.state is RoomState.CLOSED:
        refuse(web.HTTPUnauthorized, "auth", "the room of this token is closed")
    return rec, room


def _summary(raw: bytes) -> tuple[int, list[str], dict[str, int]]:
    try:
        data = orjson.loads(raw)
    except orjson.JSONDecodeError as exc:
        refuse(web.HTTPBadRequest, "bad_summary", f"summary is not valid JSON: {exc}")
    if not isinstance(data, dict) or set(data) - {"trial", "missing", "dropped"}:
        refuse(
            web.HTTPBadRequest,
            "bad_summary",
            'summary must be {"trial": <number>, "missing": [names], "dropped": {name: n}}',
        )
    number = data.get("trial")
    if type(number) is not int or number < 1:
        refuse(web.HTTPBadRequest, "bad_summary", "summary.trial must be the trial's number ≥ 1")
    try:
        missing = stream_names(data.get("missing", []), "summary.missing")
        dropped = dropped_counts(data.get("dropped", {}))
    except RecordsError as exc:
        refuse(web.HTTPBadRequest, "bad_summary", str(exc))
    return number, missing, dropped


async def _read_small(part: BodyPartReader, what: str) -> bytes:
    out = bytearray()
    while chunk := await part.read_chunk(16 * 1024):
        out += chunk
        if len(out) > MAX_SUMMARY_BYTES:
            too_big(MAX_SUMMARY_BYTES, f"{what} over {MAX_SUMMARY_BYTES} B")
    return bytes(out)


async def _stream_to(part: BodyPartReader, temp: Path, cap: int) -> int:
    """The file part written to ``temp``; its size. 413 (and ``temp`` removed) over ``cap``."""
    f: IO[bytes] = await asyncio.to_thread(temp.open, "wb")
    n = 0
    try:
        pending = bytearray()
        while chunk := await part.read_chunk(256 * 1024):
            n += len(chunk)
            if n > cap:
                too_big(cap, f"the file is over {cap} bytes")
            pending += chunk
            if len(pending) >= WRITE_CHUNK_BYTES:
                await asyncio.to_thread(f.write, bytes(pending))
                pending.clear()
        if pending:
            await asyncio.to_thread(f.write, bytes(pending))
    except BaseException:
        await asyncio.to_thread(f.close)
        with contextlib.suppress(OSError):
            temp.unlink()
        raise
    await asyncio.to_thread(f.close)
    return n


async def upload(request: web.Request) -> web.Response:
    """``POST /api/terminal/physio``: store one terminal's recording of one trial (also for a
    while after its room closed: no room then)."""
    rec, room = _uploader(request)
    if not request.content_type.startswith("multipart/form-data"):
        refuse(
            web.HTTPUnsupportedMediaType,
            "bad_body",
            "send multipart/form-data: a summary field and an optional file",
        )
    data_dir = request.app[DATA_DIR]
    cap = request.app[PHYSIO_MAX_BYTES]
    summary: bytes | None = None
    temp: Path | None = None
    size = 0
    try:
        reader = await request.multipart()
        while (part := await reader.next()) is not None:
            if not isinstance(part, BodyPartReader):
                refuse(web.HTTPBadRequest, "bad_body", "nested multipart is not accepted")
            if part.name == "summary" and summary is None:
                summary = await _read_small(part, "summary")
            elif part.name == "file" and temp is None:
                rel = physio_files.relative_path(rec.room_id, 0, rec.slot)
                temp = await asyncio.to_thread(physio_files.temp_path, data_dir, rel)
                size = await _stream_to(part, temp, cap)
            else:
                refuse(
                    web.HTTPBadRequest,
                    "bad_body",
                    f"unexpected field {part.name!r}: send one summary and at most one file",
                )
        if summary is None:
            refuse(web.HTTPBadRequest, "bad_summary", "the summary field is required")
        number, missing, dropped = _summary(summary)
        async with request.app[PHYSIO].lock(rec.room_id, number, rec.slot):
            return await _store(request, rec, room, number, missing, dropped, temp, size)
    finally:
        if temp is not None:
            with contextlib.suppress(OSError):
                await asyncio.to_thread(os.unlink, temp)


async def _store(
    request: web.Request,
    rec: TokenRecord,
    room: Room | None,
    number: int,
    missing: list[str],
    dropped: dict[str, int],
    temp: Path | None,
    size: int,
) -> web.Response:
    hub = request.app[HUB]
    w = hub.writer
    trial = await w.call(w.store.trial_by_number, rec.room_id, number)
    if trial is None:
        refuse(web.HTTPNotFound, "unknown_trial", f"this room has no trial {number}")
    if not 0 <= rec.slot < trial.users:
        refuse(web.HTTPBadRequest, "bad_slot", f"trial {number} had no terminal {rec.slot}")
    data_dir = request.app[DATA_DIR]
    rel, sha = "", ""
    streams: list[dict[str, Any]] = []
    if temp is not None:
        rel = physio_files.relative_path(rec.room_id, trial.id, rec.slot)
        try:
            sha, streams = await asyncio.to_thread(
                physio_files.check_and_place, temp, data_dir, rel
            )
        except PhysioFileError as exc:
            refuse(web.HTTPBadRequest, exc.code, str(exc))
    recording = PhysioRecording(
        trial.id, rec.slot, rel, sha, size, time.time(), streams, missing, dropped
    )
    try:
        await w.call(w.store.set_physio_recording, recording)
    except RecordsError as exc:
        refuse(web.HTTPBadRequest, "bad_summary", str(exc))
    if room is not None and hub.live_room(room.id) is room:
        room.on_physio_upload(rec.slot, number, len(streams), missing, dropped)
    request[DETAIL] = (
        f"trial {trial.id} slot {rec.slot}: {len(streams)} streams, {size} B"
        + (f", missing {', '.join(missing)}" if missing else "")
        + (f", dropped {sum(dropped.values())} samples" if dropped else "")
    )
    return json_response(
        {
            "trial_id": trial.id,
            "slot": rec.slot,
            "sha256": sha,
            "bytes": size,
            "streams": len(streams),
        },
        status=201,
    )


def _stream_info(value: object) -> dict[str, Any]:
    if not isinstance(value, dict) or set(value) - {"name", "type", "channels", "srate"}:
        refuse(
            web.HTTPBadRequest,
            "bad_status",
            'each stream is {"name", "type", "channels", "srate"}',
        )
    name, kind = value.get("name"), value.get("type", "")
    channels, srate = value.get("channels", 0), value.get("srate", 0.0)
    if not isinstance(name, str) or not name or len(name) > 128:
        refuse(web.HTTPBadRequest, "bad_status", "a stream's name is a string of 1–128 chars")
    if not isinstance(kind, str) or len(kind) > 64:
        refuse(web.HTTPBadRequest, "bad_status", "a stream's type is a string")
    if isinstance(channels, list):
        if len(channels) > 1024 or not all(isinstance(c, str) and len(c) <= 64 for c in channels):
            refuse(web.HTTPBadRequest, "bad_status", "channels: a list of labels")
    elif type(channels) is not int or channels < 0:
        refuse(web.HTTPBadRequest, "bad_status", "channels: a count or a list of labels")
    if isinstance(srate, bool) or not isinstance(srate, int | float) or not 0 <= srate < 1e6:
        refuse(web.HTTPBadRequest, "bad_status", "srate: the nominal rate in Hz (0: irregular)")
    return {"name": name, "type": kind, "channels": channels, "srate": float(srate)}


async def status(request: web.Request) -> web.Response:
    """``POST /api/terminal/physio/status``: the agent's streams before trials."""
    rec, room = _terminal(request)
    data = await read_body(request)
    if set(data) - {"streams", "missing"}:
        refuse(web.HTTPBadRequest, "bad_status", 'send {"streams": [...], "missing": [names]}')
    streams = data.get("streams", [])
    if not isinstance(streams, list) or len(streams) > MAX_STREAMS:
        refuse(web.HTTPBadRequest, "bad_status", f"streams: a list of at most {MAX_STREAMS}")
    infos = [_stream_info(s) for s in streams]
    try:
        missing = stream_names(data.get("missing", []), "missing")
    except RecordsError as exc:
        refuse(web.HTTPBadRequest, "bad_status", str(exc))
    hub = request.app[HUB]
    room.on_physio_status(rec.slot, infos, missing, hub.now())
    lacking = f", missing {', '.join(missing)}" if missing else ""
    request[DETAIL] = f"{len(infos)} streams{lacking}"
    return json_response({"slot": rec.slot, "physio": room.slots[rec.slot].physio})


async def trial_span(request: web.Request, trial_id: int) -> tuple[float, float] | None:
    """The trial's game on the server clock: (t0, seconds). t0 from its log (every row holds
    its server time and its game time); a trial that logged nothing: its recorded start on
    this process's clock plus its room's countdown. None if neither is known."""
    hub = request.app[HUB]
    w = hub.writer
    rec = await hub.trial(trial_id)
    if rec is None:
        return None
    t0 = await w.call(w.store.trial_t0_s, trial_id)
    if t0 is None:
        room = await hub.room_record(rec.room_id)
        countdown = RoomConfig.from_json(room.config).countdown_s if room else 0.0
        t0 = hub.clock.from_wall(rec.started_s) + countdown
    return t0, rec.seconds


async def trial_physio_json(request: web.Request, trial_id: int) -> dict[str, Any]:
    """A trial's recordings (each checked against its SHA-256) and the report over them."""
    hub = request.app[HUB]
    w = hub.writer
    data_dir = request.app[DATA_DIR]
    rows = await w.call(w.store.physio_recordings, trial_id)
    checked = await asyncio.to_thread(physio_analysis.check, data_dir, rows)
    span = await trial_span(request, trial_id)
    report: dict[str, Any] | None = None
    error: str | None = None
    if span is not None and any(c.status == "ok" for c in checked):
        try:
            report = await request.app[PHYSIO].report(data_dir, trial_id, checked, *span)
        except Exception as exc:  # the rows (and what was missing) are shown all the same
            log.exception("physiological report of trial %d failed", trial_id)
            error = f"{type(exc).__name__}: {exc}"
    return {
        "trial_id": trial_id,
        "start_s": span[0] if span else None,
        "seconds": span[1] if span else None,
        "recordings": [c.to_json() for c in checked],
        "damaged": [c.rec.slot for c in checked if c.status == "damaged"],
        "missing": {str(r.slot): r.missing for r in rows if r.missing},
        "dropped": {str(r.slot): r.dropped for r in rows if r.dropped},
        "report": report,
        "report_error": error,
    }


async def _readable_trial(request: web.Request) -> TrialRecord:
    """The trial of the path, or 404 if there is none or the therapist may not read it (the
    rule of every trial record endpoint: server.api_records)."""
    who = await therapist(request)
    try:
        tid = int(request.match_info["trial_id"])
    except ValueError:
        fail(web.HTTPBadRequest, "a trial id is an integer")
    rec = await request.app[HUB].trial(tid)
    if rec is None or not await access.may_read_trial(request, who, rec):
        fail(web.HTTPNotFound, f"no trial {tid}")
    return rec


async def trial_physio(request: web.Request) -> web.Response:
    """``GET /api/trials/{trial_id}/physio``."""
    rec = await _readable_trial(request)
    return json_response(await trial_physio_json(request, rec.id))


async def patient_physio_cells(
    request: web.Request, code: str
) -> dict[tuple[int, int], dict[str, object]]:
    """The patient CSV's analysis cells, by (trial id, slot), for every trial of the patient
    that has recordings (each trial's report from the cache, or computed)."""
    w = request.app[HUB].writer
    rows = await w.call(w.store.patient_physio, code)
    by_trial: dict[int, list[PhysioRecording]] = {}
    for r in rows:
        by_trial.setdefault(r.trial_id, []).append(r)
    out: dict[tuple[int, int], dict[str, object]] = {}
    for trial_id, recs in by_trial.items():
        doc = await trial_physio_json(request, trial_id)
        ok = {c["slot"] for c in doc["recordings"] if c["status"] == "ok"}
        cells = physio_analysis.csv_cells(doc["report"], [r for r in recs if r.slot in ok])
        for slot, c in cells.items():
            out[(trial_id, slot)] = c
    return out


def add_routes(app: web.Application) -> None:
    r = app.router
    r.add_post("/api/terminal/physio", upload)
    r.add_post("/api/terminal/physio/status", status)
    r.add_get("/api/trials/{trial_id}/physio", trial_physio)
