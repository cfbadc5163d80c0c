"""A trial's physiological report over its stored recordings (issue 18), as the API serves it.

:func:`analyse` checks each recorded file against its SHA-256 (a file that no longer matches, or
is gone, is *damaged*: reported, never analysed), reads the intact ones with
:func:`physio.xdf.read_xdf` and runs :func:`physio.report.trial_report` over the trial's span on
the server clock. It blocks (hashing, parsing, spectra): :class:`ReportCache` runs it in a
thread (``asyncio.to_thread``), so the event loop never waits for it, and keeps the answer per
(trial id, set of (slot, SHA-256)) — a re-upload changes the key, a damaged file drops out of
it. :func:`csv_cells` turns a report into the patient CSV's physiological cells.
"""

from __future__ import annotations

import asyncio
import statistics
from collections import OrderedDict
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from server import physio_files
from server.records import PhysioRecording

#: Reports kept (a report of two 3-terminal trials' worth of spectra is some hundred kB).
CACHE_ENTRIES = 32


@dataclass(frozen=True)
class Checked:
    """A recording with what its file's check found: "ok", "damaged" (the file's SHA-256 is
    not the recorded one, or it cannot be read) or "no_file" (nothing was recorded)."""

    rec: PhysioRecording
    status: str
    problem: str | None

    def to_json(self) -> dict[str, Any]:
        return {**self.rec.to_json(), "status": self.status, "problem": self.problem}


def check(data_dir: Path, recordings: Sequence[PhysioRecording]) -> list[Checked]:
    """Each recording's file checked against its SHA-256 (blocking: hashes every file)."""
    out = []
    for rec in recordings:
        if not rec.path:
            out.append(Checked(rec, "no_file", None))
            continue
        try:
            path = physio_files.resolve(data_dir, rec.path)
        except ValueError as exc:
            out.append(Checked(rec, "damaged", str(exc)))
            continue
        got = physio_files.sha256_of(path)
        if got is None:
            out.append(Checked(rec, "damaged", f"the file {rec.path} cannot be read"))
        elif got != rec.sha256:
            out.append(
                Checked(rec, "damaged", f"the file's SHA-256 is {got}, recorded {rec.sha256}")
            )
        else:
            out.append(Checked(rec, "ok", None))
    return out


def analyse(
    data_dir: Path, checked: Sequence[Checked], start_s: float, seconds: float
) -> dict[str, Any] | None:
    """The report over the intact recordings (None when there is none). Blocking."""
    from physio.report import trial_report

    streams = {}
    for c in checked:
        if c.status == "ok":
            streams[c.rec.slot] = physio_files.parse(physio_files.resolve(data_dir, c.rec.path))
    if not streams:
        return None
    return trial_report(streams, start_s=start_s, seconds=seconds)


#: A report's cache key: the trial and the (slot, SHA-256) of each readable recording.
_Key = tuple[int, frozenset[tuple[int, str]]]


class ReportCache:
    """Reports per (trial id, frozenset of (slot, sha256)), computed once each in a thread;
    concurrent requests for one key share its computation. Least recently used entries go."""

    def __init__(self, entries: int = CACHE_ENTRIES) -> None:
        self.entries = entries
        self._done: OrderedDict[_Key, dict[str, Any] | None] = OrderedDict()
        self._running: dict[_Key, asyncio.Future[Any]] = {}
        #: How many reports were computed (not served from the cache): the tests read it.
        self.computed = 0
        #: One upload at a time per (room id, trial number, slot): the file and its row agree.
        self.upload_locks: dict[tuple[str, int, int], asyncio.Lock] = {}

    async def report(
        self,
        data_dir: Path,
        trial_id: int,
        checked: Sequence[Checked],
        start_s: float,
        seconds: float,
    ) -> dict[str, Any] | None:
        key = (trial_id, frozenset((c.rec.slot, c.rec.sha256) for c in checked if c.status == "ok"))
        if key in self._done:
            self._done.move_to_end(key)
            return self._done[key]
        running = self._running.get(key)
        if running is None:
            self.computed += 1
            running = asyncio.ensure_future(
                asyncio.to_thread(analyse, data_dir, checked, start_s, seconds)
            )
            self._running[key] = running
            running.add_done_callback(lambda done: self._finished(key, done))
        # Shielded: a request that goes away (the therapist left the page) does not cancel a
        # computation that others wait for, or that the next request would find done.
        result: dict[str, Any] | None = await asyncio.shield(running)
        return result

    def _finished(self, key: _Key, done: asyncio.Future[Any]) -> None:
        del self._running[key]
        if done.cancelled() or done.exception() is not None:
            return  # nothing kept: the next request computes it again
        self._done[key] = done.result()
        while len(self._done) > self.entries:
            self._done.popitem(last=False)

    def lock(self, room_id: str, number: int, slot: int) -> asyncio.Lock:
        return self.upload_locks.setdefault((room_id, number, slot), asyncio.Lock())


def _mean(values: Sequence[Any]) -> float | None:
    nums = [float(v) for v in values if isinstance(v, int | float) and not isinstance(v, bool)]
    return statistics.fmean(nums) if nums else None


def csv_cells(
    report: Mapping[str, Any] | None, recordings: Sequence[PhysioRecording]
) -> dict[int, dict[str, object]]:
    """Per slot, the patient CSV's analysis cells (server.records.PHYSIO_RESULT_COLUMNS)."""
    out: dict[int, dict[str, object]] = {}
    engagement = (report or {}).get("engagement", {})
    coherence = (report or {}).get("coherence", {})
    for rec in recordings:
        cells: dict[str, object] = {
            "physio_synthetic": int(any(bool(s.get("synthetic")) for s in rec.streams))
        }
        means = engagement.get(str(rec.slot), {}).get("mean_3_13", {})
        cells["ei_3_13_F3"] = means.get("F3")
        cells["ei_3_13_F4"] = means.get("F4")
        cells["ei_3_13_F3_F4"] = means.get("F3+F4")
        pairs = []
        for name, pair in sorted(coherence.items()):
            a, b = (int(x) for x in name.split("-"))
            if rec.slot in (a, b):
                value = _mean(list(pair.get("band_1_3", {}).values()))
                if value is not None:
                    pairs.append((name, value))
        cells["coherence_1_3"] = _mean([v for _n, v in pairs])
        cells["coherence_1_3_pairs"] = ";".join(f"{n}={v!r}" for n, v in pairs) or None
        out[rec.slot] = cells
    return out
