"""Recording LSL amplifier streams on the server clock (docs/design.md §10.1).

Two layers, as everywhere in HaptiNet:

- :class:`StreamBuffer` — sans-IO: chunks of one stream go in with their timestamps on this
  machine's LSL clock, a trial's window comes out with timestamps on the server clock. It counts
  the samples lost on the way (gaps in a regular stream) and keeps a bounded history.
- :class:`Recorder` — the I/O: it resolves the named streams (pylsl), opens one inlet each and
  pulls them in a thread, into their buffers.

The clock chain (why two corrections): an amplifier stamps each sample on *its* host's LSL clock;
``StreamInlet.time_correction`` (applied per chunk here, the ``proc_clocksync`` post-processing)
brings that onto this machine's LSL clock, which is ``CLOCK_MONOTONIC`` — the clock the agent's
sync to the server is measured on (``game.clock_sync``: server = local + offset). The offset is
applied when a trial's window is cut, with the agent's best estimate at that moment (min-RTT
filtered, docs/design.md §4.2), and written into the file's stream description.

Missing streams are never silent: a name that does not resolve is in :attr:`Recorder.missing`
(reported to the server before trials and with every upload); a stream that stops delivering is
counted in :attr:`StreamBuffer.dropped` from the gap when it resumes, and a stream that has gone
quiet for longer than :data:`QUIET_S` is reported as such.
"""

from __future__ import annotations

import contextlib
import logging
import threading
import time
from collections import deque
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any, Final

import numpy as np
import numpy.typing as npt

from physio.xdf import Stream

log = logging.getLogger("haptinet.physio")

#: How much of each stream is kept (s): a trial's window is cut after its end, and trials of the
#: paper's protocol last tens of seconds; two minutes bound the memory of a long one.
HISTORY_S: Final = 180.0
#: A regular stream silent for this long is reported as quiet (LSL buffers a stalled link and
#: delivers late, so a few hundred ms of silence is not yet a loss).
QUIET_S: Final = 2.0
#: A gap longer than this many sample periods counts as lost samples.
GAP_PERIODS: Final = 1.5
#: How long the network is searched for the streams before one is reported missing.
RESOLVE_TIMEOUT_S: Final = 2.0
#: How often a missing stream is looked for again.
RESOLVE_EVERY_S: Final = 5.0

FloatArray = npt.NDArray[np.float64]


@dataclass(frozen=True)
class StreamInfo:
    """What an amplifier says about its stream (LSL's stream header)."""

    name: str
    type: str
    channels: tuple[str, ...]
    nominal_srate: float
    source_id: str = ""
    unit: str = "microvolts"
    synthetic: bool = False

    def to_json(self) -> dict[str, Any]:
        return {
            "name": self.name,
            "type": self.type,
            "channels": list(self.channels),
            "srate": self.nominal_srate,
        }


class StreamBuffer:
    """One stream's recent samples on the local LSL clock; windows out on the server clock."""

    def __init__(
        self, info: StreamInfo, history_s: float = HISTORY_S, opened_local_s: float = 0.0
    ) -> None:
        self.info = info
        self.opened_local_s = opened_local_s
        self.history_s = history_s
        self._chunks: deque[tuple[FloatArray, np.ndarray]] = deque()
        self.samples = 0
        #: Samples lost in gaps of a regular stream (estimated from the gap and the rate).
        self.dropped = 0
        self.last_local_s = float("nan")
        self._lock = threading.Lock()

    def add(self, local_s: Sequence[float] | FloatArray, values: Any) -> None:
        """A chunk as pulled: timestamps on this machine's LSL clock (already corrected for the
        amplifier's clock) and its samples, (n, channels)."""
        t = np.asarray(local_s, dtype=np.float64)
        if t.size == 0:
            return
        if self.info.type == "Markers":
            x: np.ndarray = np.array([[str(v[0])] for v in values], dtype=object)
        else:
            x = np.asarray(values, dtype=np.float64).reshape(t.size, -1)
        with self._lock:
            rate = self.info.nominal_srate
            if rate > 0 and np.isfinite(self.last_local_s):
                stamps = np.concatenate(([self.last_local_s], t))
                gaps = np.diff(stamps) * rate
                self.dropped += int(np.sum(np.round(gaps[gaps > GAP_PERIODS]) - 1))
            self._chunks.append((t, x))
            self.samples += t.size
            self.last_local_s = float(t[-1])
            # Bounded memory: a whole chunk goes once the next one alone still reaches back
            # the full history (at least ``history_s`` is always kept).
            horizon = self.last_local_s - self.history_s
            while len(self._chunks) > 1 and self._chunks[1][0][0] <= horizon:
                self._chunks.popleft()

    def quiet(self, now_local_s: float) -> bool:
        """No sample for :data:`QUIET_S` from a regular stream (counted from its opening while
        none has come yet)."""
        if self.info.nominal_srate <= 0:
            return False
        last = self.last_local_s if np.isfinite(self.last_local_s) else self.opened_local_s
        return now_local_s - last >= QUIET_S

    def window(self, start_s: float, end_s: float, offset_s: float) -> Stream:
        """Samples stamped in [start_s, end_s) on the server clock (local + ``offset_s``)."""
        with self._lock:
            chunks = list(self._chunks)
        n_ch = max(1, len(self.info.channels))
        if chunks:
            t = np.concatenate([c[0] for c in chunks]) + offset_s
            x = np.concatenate([c[1] for c in chunks])
        else:
            t = np.zeros(0)
            x = np.zeros((0, n_ch), dtype=object if self.info.type == "Markers" else np.float64)
        keep = (t >= start_s) & (t < end_s)
        return Stream(
            name=self.info.name,
            type=self.info.type,
            channels=self.info.channels,
            nominal_srate=self.info.nominal_srate,
            timestamps=t[keep],
            samples=x[keep],
            source_id=self.info.source_id,
            unit=self.info.unit,
            synthetic=self.info.synthetic,
        )


def lost_samples(stream: Stream, start_s: float, end_s: float) -> int:
    """Samples a regular stream should have delivered in [start_s, end_s) and did not: its
    gaps longer than :data:`GAP_PERIODS` periods and an uncovered tail (a stream that stopped);
    everything, if it delivered nothing. Not an uncovered head: a stream opened just before
    the first trial has nothing earlier to give, and that is not a loss."""
    rate = stream.nominal_srate
    if rate <= 0:
        return 0
    t = np.asarray(stream.timestamps, dtype=np.float64)
    if t.size == 0:
        return round((end_s - start_s) * rate)
    edges = np.concatenate((t, [end_s]))
    gaps = np.diff(edges) * rate
    return int(np.sum(np.round(gaps[gaps > GAP_PERIODS]) - 1))


def info_of(lsl_info: Any) -> StreamInfo:
    """Our :class:`StreamInfo` from a ``pylsl.StreamInfo`` (full header, from an inlet)."""
    labels: list[str] = []
    unit = "microvolts"
    synthetic = False
    desc = lsl_info.desc()
    ch = desc.child("channels").child("channel")
    while not ch.empty():
        labels.append(ch.child_value("label"))
        unit = ch.child_value("unit") or unit
        ch = ch.next_sibling()
    if desc.child_value("synthetic").lower() in ("1", "true", "yes"):
        synthetic = True
    n = lsl_info.channel_count()
    if len(labels) != n:
        labels = [f"ch{i + 1}" for i in range(n)]
    return StreamInfo(
        name=lsl_info.name(),
        type=lsl_info.type(),
        channels=tuple(labels),
        nominal_srate=float(lsl_info.nominal_srate()),
        source_id=lsl_info.source_id(),
        unit=unit,
        synthetic=synthetic,
    )


class Recorder:
    """The named LSL streams, pulled in one thread into :class:`StreamBuffer` s."""

    def __init__(
        self,
        names: Sequence[str],
        *,
        resolve_timeout_s: float = RESOLVE_TIMEOUT_S,
        history_s: float = HISTORY_S,
    ) -> None:
        if not names:
            raise ValueError("name at least one LSL stream to record")
        self.names = tuple(dict.fromkeys(names))
        self.resolve_timeout_s = resolve_timeout_s
        self.history_s = history_s
        self.buffers: dict[str, StreamBuffer] = {}
        self.missing: list[str] = list(self.names)
        self._inlets: dict[str, Any] = {}
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._resolver: threading.Thread | None = None
        self._lock = threading.Lock()

    # -- I/O ------------------------------------------------------------------------------------
    def start(self) -> None:
        """Resolve and open what can be found now; the rest is looked for again every
        :data:`RESOLVE_EVERY_S` by a thread of its own (an amplifier switched on after the
        agent), so a search never holds up the pulling."""
        self._resolve_missing()
        self._thread = threading.Thread(target=self._run, name="haptinet-physio", daemon=True)
        self._thread.start()
        self._resolver = threading.Thread(
            target=self._resolve_forever, name="haptinet-physio-resolve", daemon=True
        )
        self._resolver.start()

    def close(self) -> None:
        self._stop.set()
        for thread in (self._thread, self._resolver):
            if thread is not None:
                thread.join(self.resolve_timeout_s + 2.0)
        for inlet in self._inlets.values():
            with contextlib.suppress(Exception):
                inlet.close_stream()

    def _resolve_missing(self) -> None:
        import pylsl

        # One search for every name: liblsl answers what it sees within the wait.
        seen = {info.name(): info for info in pylsl.resolve_streams(self.resolve_timeout_s)}
        for name in list(self.missing):
            if name not in seen:
                continue
            inlet = pylsl.StreamInlet(
                seen[name],
                max_buflen=int(self.history_s),
                processing_flags=pylsl.proc_clocksync,
            )
            info = info_of(inlet.info(timeout=self.resolve_timeout_s))
            inlet.open_stream(timeout=self.resolve_timeout_s)
            with self._lock:
                # The buffer first: the pulling thread reads the inlets without the lock.
                self.buffers[name] = StreamBuffer(info, self.history_s, time.monotonic())
                self._inlets[name] = inlet
                self.missing.remove(name)
            log.info("physio: recording %s (%s, %g Hz)", name, info.type, info.nominal_srate)

    def _resolve_forever(self) -> None:
        while not self._stop.wait(RESOLVE_EVERY_S):
            if self.missing:
                try:
                    self._resolve_missing()
                except Exception as exc:  # a failing search is said, and tried again
                    log.warning("physio: looking for %s: %s", ", ".join(self.missing), exc)

    def _run(self) -> None:
        while not self._stop.is_set():
            got = False
            for name, inlet in list(self._inlets.items()):
                try:
                    values, stamps = inlet.pull_chunk(timeout=0.0)
                except Exception as exc:
                    log.warning("physio: %s: %s", name, exc)
                    continue
                if stamps:
                    self.buffers[name].add(stamps, values)
                    got = True
            if not got:
                self._stop.wait(0.01)

    # -- what the agent asks --------------------------------------------------------------------
    def status(self, now_local_s: float | None = None) -> dict[str, Any]:
        """What the lobby shows (``POST /api/terminal/physio/status``): the streams delivering,
        and what is not — names not found, and streams found that have gone silent."""
        now = time.monotonic() if now_local_s is None else now_local_s
        with self._lock:
            buffers = list(self.buffers.values())
            missing = list(self.missing)
        quiet = [b for b in buffers if b.quiet(now)]
        return {
            "streams": [b.info.to_json() for b in buffers if b not in quiet],
            "missing": missing + [f"{b.info.name} (silent for {QUIET_S:g} s)" for b in quiet],
        }

    def window(self, start_s: float, end_s: float, offset_s: float) -> list[Stream]:
        with self._lock:
            buffers = list(self.buffers.values())
        return [b.window(start_s, end_s, offset_s) for b in buffers]
