"""Who may read what (docs/design.md §7.3): the rule every endpoint and the dashboards' push
stream apply, written once.

* An administrator reads every room and patient.
* A therapist reads the rooms and patients they created and those shared with them
  (``POST /api/rooms/{id}/share``, ``POST /api/patients/{code}/share``; schema version 8);
  a trial, if they may read its room or any patient seated in it.
* What a therapist may not read answers exactly as what does not exist (404, or absent from a
  list), so a guessed room id or patient code reveals nothing.

The records answer who the readers are (server.records.access); a live room's readers are also
in its listing (``readers``), which is how the push stream (server.dash_stream) picks the
dashboards it tells.
"""

from __future__ import annotations

from collections.abc import Awaitable, Callable, Iterable

from aiohttp import web

from server.api_base import DETAIL, fail, read_body
from server.keys import HUB
from server.records import RecordsError, Therapist, TrialRecord


def may_read(who: Therapist, readers: Iterable[int] | None) -> bool:
    """``who`` may read what ``readers`` (None: it does not exist) lists."""
    return readers is not None and (who.is_admin or who.id in set(readers))


async def require_room(request: web.Request, who: Therapist, room_id: str) -> None:
    """404 unless ``who`` may read the room (live or closed)."""
    hub = request.app[HUB]
    if not may_read(who, await hub.writer.call(hub.writer.store.room_readers, room_id)):
        fail(web.HTTPNotFound, f"no room {room_id!r}")


async def require_patient(request: web.Request, who: Therapist, code: str) -> None:
    """404 unless ``who`` may read the patient."""
    hub = request.app[HUB]
    if not may_read(who, await hub.writer.call(hub.writer.store.patient_readers, code)):
        fail(web.HTTPNotFound, f"no patient {code!r}")


async def may_read_trial(request: web.Request, who: Therapist, trial: TrialRecord) -> bool:
    if who.is_admin:
        return True
    store = request.app[HUB].writer.store
    call = request.app[HUB].writer.call
    if may_read(who, await call(store.room_readers, trial.room_id)):
        return True
    for code in trial.patients:
        if code and may_read(who, await call(store.patient_readers, code)):
            return True
    return False


async def readable_rooms(request: web.Request, who: Therapist) -> frozenset[str] | None:
    """The ids of the rooms ``who`` may read; None: every room (an administrator)."""
    if who.is_admin:
        return None
    w = request.app[HUB].writer
    return await w.call(w.store.readable_rooms, who.id)


async def readable_patients(request: web.Request, who: Therapist) -> frozenset[str] | None:
    """The codes of the patients ``who`` may read; None: every patient (an administrator)."""
    if who.is_admin:
        return None
    w = request.app[HUB].writer
    return await w.call(w.store.readable_patients, who.id)


async def share(
    request: web.Request,
    who: Therapist,
    owner_id: int | None,
    what: str,
    grant: Callable[[str], Awaitable[Iterable[int]]],
) -> tuple[str, list[int]]:
    """The body of ``POST …/share`` for a room or a patient ``who`` may read already: only its
    own therapist (``owner_id``) or an administrator shares it, with the therapist the body
    names; ``grant`` records it and returns the readers' account ids. Returns (that username,
    the readers, sorted)."""
    if not who.is_admin and owner_id != who.id:
        fail(web.HTTPForbidden, f"only the {what}'s own therapist or an administrator shares it")
    username = (await read_body(request)).get("username")
    if not isinstance(username, str):
        fail(web.HTTPBadRequest, 'send {"username": "<the therapist to share with>"}')
    try:
        readers = await grant(username)
    except RecordsError as exc:
        fail(web.HTTPBadRequest, str(exc))
    request[DETAIL] = f"shared with {username}"
    return username, sorted(readers)
