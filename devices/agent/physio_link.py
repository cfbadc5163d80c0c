"""The agent's physiological channel: record LSL streams per trial and upload them
(docs/design.md §10.1, docs/protocol.md "Physiological recordings").

:class:`PhysioLink` sits beside the network process's WebSocket and hears what it hears: the
welcome (where the server is, the terminal's token), each ``start`` and ``end``, the terminal's
own states. For each trial it cuts the recorded streams to the trial's window on the server
clock (:data:`PRE_S` before the game's start to :data:`POST_S` after its end), adds a marker
stream (``trial_start``; ``catch:<n>`` and ``miss:<n>`` as the referee's events arrive, n the
count so far; ``trial_end:<reason>``), writes one XDF file and uploads it to the
server (``POST /api/terminal/physio``), retrying; a file the server never took stays in
``--physio-dir`` and the agent says so — a recording is never dropped silently. What could not be
recorded (a stream not found, samples lost) goes with the upload and, before trials, in a status
report the lobby shows (``POST /api/terminal/physio/status``).

With ``--physio-emulate NAME`` the agent also runs an emulated amplifier
(:mod:`physio.emulate`) fed with its own terminal's hand force: synthetic signals, for demos and
tests.
"""

from __future__ import annotations

import asyncio
import io
import json
import logging
import ssl
import time
import zlib
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Final
from urllib.parse import urlsplit, urlunsplit

import aiohttp

from physio.capture import Recorder, lost_samples
from physio.emulate import EmulatedAmplifier
from physio.xdf import Stream, markers, write_xdf

log = logging.getLogger("haptinet.agent.physio")

#: Recorded before the game's start and after its end (s): the paper's analyses use 3-13 s of a
#: trial; a margin either side keeps the filters' edges outside the analysed span.
PRE_S: Final = 2.0
POST_S: Final = 1.0
#: LSL delivers in chunks with some latency: wait this long after the end before cutting.
SETTLE_S: Final = 0.5
UPLOAD_TRIES: Final = 4
UPLOAD_TIMEOUT_S: Final = 30.0


def physio_link(
    names: tuple[str, ...],
    emulate: str | None,
    directory: Path | None,
    offset: Callable[[], float],
    say: Callable[[str], None],
    warn: Callable[[str], None],
) -> PhysioLink:
    """The agent's link from its options (``--physio``, ``--physio-emulate``)."""
    # Each amplifier's noise is its own (seeded by its name): two with one seed would be
    # coherent by construction.
    amplifier = EmulatedAmplifier(emulate, zlib.crc32(emulate.encode())) if emulate else None
    return PhysioLink(
        Recorder(names) if names else None,
        amplifier,
        directory=directory,
        offset=offset,
        say=say,
        warn=warn,
    )


def http_base(ws_url: str) -> str:
    """``ws://host:port/ws/terminal`` → ``http://host:port`` (``wss`` → ``https``).

    >>> http_base("wss://clinic.example:8443/ws/terminal")
    'https://clinic.example:8443'
    """
    parts = urlsplit(ws_url)
    scheme = {"ws": "http", "wss": "https"}.get(parts.scheme, parts.scheme)
    return urlunsplit((scheme, parts.netloc, "", "", ""))


#: The referee's events that become markers (the others are about the room, not the game).
MARKED_EVENTS: Final = frozenset({"catch", "miss"})


@dataclass(frozen=True)
class TrialWindow:
    trial: int
    t0: float
    seconds: float
    #: (server time the agent heard it, marker) for each catch and miss of the trial.
    events: list[tuple[float, str]] = field(default_factory=list)


class PhysioLink:
    """One agent's recordings: its :class:`~physio.capture.Recorder` (``None``: nothing to
    record) and emulated amplifier (``None``: none), with the network process's callbacks."""

    def __init__(
        self,
        recorder: Recorder | None,
        amplifier: EmulatedAmplifier | None,
        *,
        directory: Path | None,
        offset: Callable[[], float],
        say: Callable[[str], None],
        warn: Callable[[str], None],
        retry_s: float = 0.5,
    ) -> None:
        self.recorder = recorder
        self.amplifier = amplifier
        self.directory = directory
        self.retry_s = retry_s
        self._offset = offset
        self._say = say
        self._warn = warn
        self._base: str | None = None
        self._token = ""
        #: aiohttp's ``ssl``: the agent's verifying context for https, the default for http.
        self._ssl: ssl.SSLContext | bool = True
        self._trial: TrialWindow | None = None
        self._tasks: set[asyncio.Task[None]] = set()
        self._session: aiohttp.ClientSession | None = None
        self._reported: dict[str, Any] | None = None
        #: Trials uploaded, and those whose file stayed here (the server never took it).
        self.uploaded: list[int] = []
        self.kept: list[Path] = []

    async def start(self) -> None:
        if self.amplifier is not None:
            self.amplifier.start()
            self._say(
                f"emulating amplifier {self.amplifier.name!r} (synthetic signals): streams "
                + ", ".join(self.amplifier.stream_names)
            )
        if self.recorder is not None:
            await asyncio.to_thread(self.recorder.start)
            for name in self.recorder.missing:
                self._warn(f"physio: LSL stream {name!r} not found (looked for it again later)")

    async def close(self, timeout_s: float = 60.0) -> None:
        """Finish the uploads under way (up to ``timeout_s``), then stop recording."""
        if self._tasks:
            await asyncio.wait(list(self._tasks), timeout=timeout_s)
        if self.recorder is not None:
            self.recorder.close()
            for name, buf in self.recorder.buffers.items():
                if buf.dropped:
                    self._warn(f"physio: {name}: {buf.dropped} sample(s) lost over the run")
        if self.amplifier is not None:
            self.amplifier.close()
        if self._session is not None:
            await self._session.close()

    # -- what the network process hears -----------------------------------------------------------
    def on_welcome(self, ws_url: str, token: str, tls: ssl.SSLContext) -> None:
        self._base = http_base(ws_url)
        self._token = token
        self._ssl = tls if ws_url.startswith("wss") else True
        self._reported = None
        self._spawn(self._report_status())

    def on_state(self, t_server_s: float, force_n: float) -> None:
        if self.amplifier is not None:
            self.amplifier.feed(t_server_s - self._offset(), force_n)

    def on_start(self, trial: int, t0: float, seconds: float) -> None:
        self._trial = TrialWindow(trial, t0, seconds)
        self._spawn(self._report_status())

    def on_event(self, trial: int, kind: str, count: int, t_server_s: float) -> None:
        """A referee's ``event`` heard at ``t_server_s`` (server clock): a catch or miss of the
        trial being recorded becomes a marker. Its time is when the agent heard it: the referee
        finds a catch on its 100 Hz tick, so up to 10 ms after the hand did it, plus the way
        down (about a millisecond on a clinic's network)."""
        window = self._trial
        if window is not None and window.trial == trial and kind in MARKED_EVENTS:
            window.events.append((t_server_s, f"{kind}:{count}"))

    def on_end(self, trial: int, reason: str, t_server_s: float) -> None:
        window = self._trial
        if self.recorder is None or window is None or window.trial != trial:
            return
        self._trial = None
        end = min(t_server_s, window.t0 + window.seconds)
        self._spawn(self._record(window, end, reason))

    # -- work -----------------------------------------------------------------------------------
    def _spawn(self, coro: Any) -> None:
        task = asyncio.ensure_future(coro)
        self._tasks.add(task)
        task.add_done_callback(self._done)

    def _done(self, task: asyncio.Task[None]) -> None:
        self._tasks.discard(task)
        if not task.cancelled() and task.exception() is not None:
            self._warn(f"physio: {task.exception()!r}")

    def _http(self) -> aiohttp.ClientSession:
        if self._session is None:
            self._session = aiohttp.ClientSession(
                timeout=aiohttp.ClientTimeout(total=UPLOAD_TIMEOUT_S)
            )
        return self._session

    async def _report_status(self) -> None:
        if self.recorder is None or self._base is None:
            return
        status = self.recorder.status()
        if status == self._reported:
            return
        try:
            async with self._http().post(
                self._base + "/api/terminal/physio/status",
                json=status,
                headers={"Authorization": f"Bearer {self._token}"},
                ssl=self._ssl,
            ) as r:
                if r.status >= 400:
                    self._warn(f"physio: the server refused the stream report ({r.status})")
                    return
            self._reported = status
        except (aiohttp.ClientError, TimeoutError) as exc:
            self._warn(f"physio: stream report not sent: {exc}")

    async def _record(self, window: TrialWindow, end_s: float, reason: str) -> None:
        assert self.recorder is not None
        await asyncio.sleep(SETTLE_S + POST_S)
        offset = self._offset()
        streams: list[Stream] = self.recorder.window(window.t0 - PRE_S, end_s + POST_S, offset)
        streams.append(
            markers(
                "haptinet-trial",
                # Every event of the trial heard before its end message, in time order (a catch on
                # the referee's last tick is heard a moment after the nominal end).
                sorted(
                    [(window.t0, "trial_start"), *window.events, (end_s, f"trial_end:{reason}")],
                    key=lambda mark: mark[0],
                ),
            )
        )
        summary = {
            "trial": window.trial,
            "missing": list(self.recorder.missing),
            # Lost in this trial's window (gaps, and a stream that delivered nothing in it).
            "dropped": {
                s.name: lost_samples(s, window.t0 - PRE_S, end_s + POST_S)
                for s in streams
                if s.nominal_srate > 0
            },
        }
        data = await asyncio.to_thread(_xdf_bytes, streams, window, offset)
        path: Path | None = None
        if self.directory is not None:
            self.directory.mkdir(parents=True, exist_ok=True)
            path = self.directory / f"trial-{window.trial}.xdf"
            await asyncio.to_thread(path.write_bytes, data)
        for attempt in range(UPLOAD_TRIES):
            if await self._upload(summary, data):
                self.uploaded.append(window.trial)
                n = sum(int(s.timestamps.size) for s in streams[:-1])
                self._say(f"physio: trial {window.trial} uploaded ({n} samples, {len(data)} B)")
                return
            await asyncio.sleep(self.retry_s * 2**attempt)
        if path is None:
            path = Path.cwd() / f"haptinet-physio-trial-{window.trial}-{int(time.time())}.xdf"
            await asyncio.to_thread(path.write_bytes, data)
        self.kept.append(path)
        self._warn(f"physio: trial {window.trial} not uploaded; its recording is kept at {path}")

    async def _upload(self, summary: dict[str, Any], data: bytes) -> bool:
        if self._base is None:
            return False
        form = aiohttp.FormData()
        form.add_field("summary", json.dumps(summary), content_type="application/json")
        form.add_field("file", data, filename="trial.xdf", content_type="application/octet-stream")
        try:
            async with self._http().post(
                self._base + "/api/terminal/physio",
                data=form,
                headers={"Authorization": f"Bearer {self._token}"},
                ssl=self._ssl,
            ) as r:
                if r.status in (200, 201):
                    return True
                text = (await r.text())[:200]
                self._warn(f"physio: upload of trial {summary['trial']} refused: {r.status} {text}")
                # A refusal for what was sent (4xx) will not change on a retry, but a server
                # that is restarting answers 5xx for a moment.
                return False
        except (aiohttp.ClientError, TimeoutError) as exc:
            self._warn(f"physio: upload of trial {summary['trial']} failed: {exc}")
            return False


def _xdf_bytes(streams: list[Stream], window: TrialWindow, offset_s: float) -> bytes:
    buf = io.BytesIO()
    write_xdf(
        buf,
        streams,
        info={
            "trial": str(window.trial),
            "t0": repr(window.t0),
            "seconds": repr(window.seconds),
            "clock_offset_s": repr(offset_s),
        },
    )
    return buf.getvalue()
