"""Emulated amplifiers: synthetic EEG and sEMG published as LSL streams (docs/design.md §10.3).

**The signals are synthetic** (:mod:`physio.signals`): a model of band power and muscle
activation, not physiology. They exist so that recording, clock alignment, the analyses and the
dashboard can be exercised end to end without an amplifier, and every stream says so in its
description (``<synthetic>true</synthetic>``), which the recordings and the reports carry on.

One :class:`EmulatedAmplifier` publishes two streams, ``<name>-eeg`` (:data:`EEG_CHANNELS` at
:data:`EEG_RATE_HZ`) and ``<name>-emg`` (:data:`MUSCLES` at :data:`EMG_RATE_HZ`). Its drive is
a person's hand force: fed by the device agent from its own terminal's states (``haptinet agent
--physio-emulate NAME``: the simulated person's force, so partners' muscles couple through the
shared box exactly as much as their forces do), or, standing alone (``haptinet physio emulate``),
a seeded slow force of its own. The force becomes β power and muscle activations by
:func:`physio.signals.engagement_gain` and :func:`physio.signals.muscle_activations`.

Samples are handed out a block (:data:`BLOCK_S`) at a time, gained by the force of the block
before (so the signals trail the force by one block; partners' coupling is unaffected, both
trail alike), and each is stamped with its nominal time on this machine's LSL clock, pushed when
that time has come. The noise underneath is generated :data:`SPAN_S` at a time and sliced (the
spectra need long realisations: a half-second one would have 2-Hz bins and a heart that
restarts every block), the β component and the muscles' carriers apart from the rest so that
the force can scale them sample by sample.

An *event* (:meth:`EmulatedAmplifier.event_at`) is a pulse of :data:`physio.signals.EVENT_UV`
on every channel of both streams at a chosen local time: two amplifiers given the same instant
let a test find it in both recordings on the server clock.

Loopback: :func:`loopback_config` writes liblsl's configuration for discovery on this machine
only (``ResolveScope = machine``, the multicast responder bound to 127.0.0.1). liblsl's data port
itself listens on every interface and has no setting to narrow it; an emulator serves only
synthetic data.
"""

from __future__ import annotations

import math
import os
import threading
import time
from collections import deque
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Final

import numpy as np

from physio.channels import EEG_CHANNELS, EEG_TYPE, EMG_TYPE, MUSCLES
from physio.signals import (
    EegModel,
    add_event,
    engagement_gain,
    muscle_activations,
    synth_eeg,
    synth_semg,
)

EEG_RATE_HZ: Final = 500.0
EMG_RATE_HZ: Final = 1000.0
#: Generated ahead per step: long enough for the band shaping's lowest band (θ, 4 Hz: two cycles
#: per block), short enough that the signals follow the force within half a second.
BLOCK_S: Final = 0.5
#: Noise generated per realisation (a join once a minute).
SPAN_S: Final = 60.0
#: Samples are pushed this often (an amplifier's typical chunk).
PUSH_S: Final = 0.01
#: The force the β gain and activations are read against (the paper's resistance level, 10 N).
REFERENCE_FORCE_N: Final = 10.0
#: Full activation at this force (a handle pushed at 3× the resistance: well above the trials').
MAX_FORCE_N: Final = 30.0
#: Constant grip activation of the triceps while the handle is held (paper, Fig. 2E's TB).
GRIP: Final = 0.15

LSL_CONFIG: Final = """\
; HaptiNet's emulated amplifiers: discovery on this machine only.
[ports]
IPv6 = disable
[multicast]
ResolveScope = machine
ListenAddress = 127.0.0.1
[lab]
KnownPeers = {127.0.0.1}
"""


def loopback_config(directory: Path) -> Path:
    """Write liblsl's loopback configuration and point ``LSLAPICFG`` at it (before pylsl's
    first use in this process; child processes inherit it)."""
    path = directory / "lsl_api.cfg"
    path.write_text(LSL_CONFIG)
    os.environ["LSLAPICFG"] = str(path)
    return path


@dataclass
class _Drive:
    """The hand force over time (local clock): fed, or seeded when nothing is fed."""

    seed: int
    fed: deque[tuple[float, float]] = field(default_factory=lambda: deque(maxlen=4000))

    def own(self, t: np.ndarray) -> np.ndarray:
        # A person idly working the handle: three slow sines (0.3-1.1 Hz) of seeded phase,
        # around the reference force. Not a model of anyone; a drive for the plumbing.
        rng = np.random.default_rng(self.seed)
        freqs = np.array([0.31, 0.67, 1.09])
        phases = rng.uniform(0.0, 2.0 * math.pi, 3)
        wave = np.sin(2.0 * math.pi * freqs[None, :] * t[:, None] + phases[None, :]).sum(axis=1)
        out: np.ndarray = REFERENCE_FORCE_N * (0.2 + 0.35 * wave)
        return out

    def force(self, t: np.ndarray) -> np.ndarray:
        if not self.fed:
            return self.own(t)
        times = np.fromiter((p[0] for p in self.fed), dtype=np.float64)
        values = np.fromiter((p[1] for p in self.fed), dtype=np.float64)
        out: np.ndarray = np.interp(t, times, values)
        return out


class EmulatedAmplifier:
    """Two LSL outlets (EEG, sEMG) fed from a force, pushed in real time by a thread."""

    def __init__(self, name: str, seed: int = 1) -> None:
        if not name:
            raise ValueError("an emulated amplifier needs a name")
        self.name = name
        self.seed = seed
        self._drive = _Drive(seed)
        self._rng = np.random.default_rng(seed)
        #: Per stream type: (span start on the local clock, the parts of the noise).
        self._spans: dict[str, tuple[float, dict[str, np.ndarray]]] = {}
        self._events: list[float] = []
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._outlets: dict[str, Any] = {}
        #: (stream name, local stamp of the pulse's first sample) of every event written: the
        #: true time of each event in each stream (a stream's samples fall on its own grid).
        self.events_done: list[tuple[str, float]] = []

    @property
    def stream_names(self) -> tuple[str, str]:
        return (f"{self.name}-eeg", f"{self.name}-emg")

    def feed(self, t_local_s: float, force_n: float) -> None:
        """The person's hand force at ``t_local_s`` (monotonic): the drive from now on."""
        self._drive.fed.append((t_local_s, force_n))

    def event_at(self, t_local_s: float) -> None:
        """A pulse on every channel of both streams at this local time (must be ahead of the
        block being generated: more than :data:`BLOCK_S` from now)."""
        with self._lock:
            self._events.append(t_local_s)

    def start(self) -> None:
        import pylsl

        for stream_name, kind, labels, rate in (
            (self.stream_names[0], EEG_TYPE, EEG_CHANNELS, EEG_RATE_HZ),
            (self.stream_names[1], EMG_TYPE, MUSCLES, EMG_RATE_HZ),
        ):
            info = pylsl.StreamInfo(
                stream_name, kind, len(labels), rate, "float32", f"haptinet-emu-{stream_name}"
            )
            desc = info.desc()
            desc.append_child_value("synthetic", "true")
            desc.append_child_value("manufacturer", "HaptiNet emulator (synthetic signals)")
            chans = desc.append_child("channels")
            for label in labels:
                ch = chans.append_child("channel")
                ch.append_child_value("label", label)
                ch.append_child_value("unit", "microvolts")
                ch.append_child_value("type", kind)
            self._outlets[kind] = pylsl.StreamOutlet(info, chunk_size=0, max_buffered=60)
        self._thread = threading.Thread(target=self._run, name=f"emu-{self.name}", daemon=True)
        self._thread.start()

    def close(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(2.0)
        self._outlets.clear()

    def block(self, t0: float) -> dict[str, tuple[np.ndarray, np.ndarray]]:
        """The samples of [t0, t0 + BLOCK_S) on the local clock, per stream type: (stamps,
        values). Sans-IO: the drive and the events decide them."""
        out: dict[str, tuple[np.ndarray, np.ndarray]] = {}
        with self._lock:
            events = [e for e in self._events if t0 <= e < t0 + BLOCK_S]
        for kind, rate in ((EEG_TYPE, EEG_RATE_HZ), (EMG_TYPE, EMG_RATE_HZ)):
            n = round(BLOCK_S * rate)
            stamps = t0 + np.arange(n) / rate
            # The force of the block before drives this one (see the module docstring).
            force = self._drive.force(stamps - BLOCK_S)
            parts = self._parts(kind, t0, n, rate)
            if kind == EEG_TYPE:
                gain = engagement_gain(force, rate, reference_n=REFERENCE_FORCE_N)
                values = parts["rest"] + np.sqrt(gain)[:, None] * parts["beta"]
            else:
                act = muscle_activations(force, max_force_n=MAX_FORCE_N, grip=GRIP)
                values = parts["rest"] + act * parts["carrier"]
            stream = self.stream_names[0 if kind == EEG_TYPE else 1]
            for e in events:
                index = min(n - 1, math.ceil((e - t0) * rate - 1e-9))
                values = add_event(values, index)
                self.events_done.append((stream, float(stamps[index])))
            out[kind] = (stamps, values)
        return out

    def _parts(self, kind: str, t0: float, n: int, rate: float) -> dict[str, np.ndarray]:
        """The noise of [t0, t0 + n / rate), sliced from the current span (a new one when it
        runs out). EEG: ``beta`` (the β component at gain 1) and ``rest`` (background, θ, α);
        sEMG: ``carrier`` (20-450 Hz noise at full activation) and ``rest`` (baseline noise,
        the heart in PM)."""
        span = self._spans.get(kind)
        if span is not None:
            first = round((t0 - span[0]) * rate)
            if first >= 0 and first + n <= next(iter(span[1].values())).shape[0]:
                return {k: v[first : first + n] for k, v in span[1].items()}
        total = round(SPAN_S * rate)
        if kind == EEG_TYPE:
            parts = {
                "beta": synth_eeg(
                    total,
                    rate,
                    self._rng,
                    model=EegModel(background_uv=0.0, theta_uv=0.0, alpha_uv=0.0),
                ),
                "rest": synth_eeg(
                    total, rate, self._rng, model=EegModel(beta_uv=0.0), beta_gain=0.0
                ),
            }
        else:
            ones = np.ones((total, len(MUSCLES)))
            parts = {
                "carrier": synth_semg(ones, rate, self._rng, noise_uv=0.0, cardiac_uv=0.0),
                "rest": synth_semg(0.0 * ones, rate, self._rng),
            }
        self._spans[kind] = (t0, parts)
        return {k: v[:n] for k, v in parts.items()}

    def _run(self) -> None:
        t_block = time.monotonic() + 0.05
        pending: list[tuple[str, np.ndarray, np.ndarray]] = []
        while not self._stop.is_set():
            now = time.monotonic()
            if not pending or now + BLOCK_S / 2 > t_block:
                for kind, (stamps, values) in self.block(t_block).items():
                    pending.append((kind, stamps, values))
                t_block += BLOCK_S
            keep: list[tuple[str, np.ndarray, np.ndarray]] = []
            for kind, stamps, values in pending:
                due = stamps <= now
                if np.any(due):
                    outlet = self._outlets.get(kind)
                    if outlet is not None:
                        outlet.push_chunk(
                            values[due].astype(np.float32).tolist(), stamps[due].tolist()
                        )
                if not np.all(due):
                    keep.append((kind, stamps[~due], values[~due]))
            pending = keep
            self._stop.wait(PUSH_S)
