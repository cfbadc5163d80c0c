"""The emulated amplifier's sans-IO part (:meth:`physio.emulate.EmulatedAmplifier.block`): what
it hands out per block, without LSL."""

from __future__ import annotations

import numpy as np
from scipy import signal  # type: ignore[import-untyped]

from physio.channels import EEG_TYPE, EMG_TYPE, MUSCLES
from physio.emulate import BLOCK_S, EEG_RATE_HZ, EMG_RATE_HZ, EmulatedAmplifier
from physio.signals import EVENT_UV, EegModel


def blocks(amp: EmulatedAmplifier, t0: float, count: int) -> dict[str, np.ndarray]:
    out: dict[str, list[np.ndarray]] = {EEG_TYPE: [], EMG_TYPE: []}
    stamps: list[np.ndarray] = []
    for k in range(count):
        b = amp.block(t0 + k * BLOCK_S)
        for kind, (t, x) in b.items():
            out[kind].append(x)
            if kind == EEG_TYPE:
                stamps.append(t)
    res = {kind: np.concatenate(v) for kind, v in out.items()}
    res["eeg_t"] = np.concatenate(stamps)
    return res


def test_blocks_are_slices_of_one_long_realisation_so_the_eeg_bands_hold() -> None:
    # θ (4-8 Hz) over 20 s of consecutive half-second blocks at rest (no force fed: the
    # seeded drive): with a fresh realisation per block the θ band would have two 2-Hz bins
    # and joins every 0.5 s; sliced from one span its power is the model's θ (+ background).
    amp = EmulatedAmplifier("t", seed=5)
    x = blocks(amp, 100.0, 40)
    eeg = x[EEG_TYPE]
    t = x["eeg_t"]
    assert np.allclose(np.diff(t), 1 / EEG_RATE_HZ)  # one regular grid across the blocks
    f, p = signal.welch(eeg, fs=EEG_RATE_HZ, nperseg=2000, axis=0)
    df = f[1] - f[0]
    m = EegModel()
    lo, hi = m.background_band_hz

    def power(a: float, b: float) -> np.ndarray:
        return np.asarray(p[(f >= a) & (f < b)].sum(axis=0) * df)

    def pink(a: float, b: float) -> float:  # the 1/f background's power in [a, b)
        return m.background_uv**2 * float(np.log(b / a) / np.log(hi / lo))

    # θ: the model's θ and its share of the background (closed form), within 15 %.
    theta = power(4.0, 8.0)
    assert np.all(np.abs(theta / (m.theta_uv**2 + pink(4.0, 8.0)) - 1) < 0.15), theta
    # 1-2 Hz holds only background: a half-second realisation has no bin below 2 Hz at all.
    slow = power(1.0, 2.0)
    assert np.all(slow > 0.5 * pink(1.0, 2.0)), (slow, pink(1.0, 2.0))


def test_the_fed_force_drives_the_muscles_a_block_later() -> None:
    amp = EmulatedAmplifier("t", seed=2)
    # Push hard for 1 s, then nothing: the triceps (a pusher) is loud in the block after the
    # push and quiet after the rest; the biceps (a puller) stays quiet.
    for k in range(2001):
        t = 10.0 + k / 1000
        amp.feed(t, 25.0 if t < 11.0 else 0.0)
    pushed = amp.block(10.5)[EMG_TYPE][1]  # driven by the force of [10.0, 10.5)
    rested = amp.block(11.5)[EMG_TYPE][1]  # driven by [11.0, 11.5)
    tb, bb = MUSCLES.index("TB"), MUSCLES.index("BB")
    rms = lambda x: float(np.sqrt(np.mean(x**2)))  # noqa: E731
    assert rms(pushed[:, tb]) > 5 * rms(rested[:, tb])
    assert rms(pushed[:, bb]) < 0.2 * rms(pushed[:, tb])


def test_an_event_is_a_pulse_at_the_first_sample_at_or_after_its_time_in_each_stream() -> None:
    amp = EmulatedAmplifier("t", seed=1)
    amp.event_at(20.2003)
    b = amp.block(20.0)
    done = dict(amp.events_done)
    for kind, rate, name in (
        (EEG_TYPE, EEG_RATE_HZ, "t-eeg"),
        (EMG_TYPE, EMG_RATE_HZ, "t-emg"),
    ):
        t, x = b[kind]
        hit = np.flatnonzero(np.all(x >= EVENT_UV / 2, axis=1))
        assert hit.size == 1
        assert done[name] == t[hit[0]]
        assert 20.2003 <= done[name] < 20.2003 + 1 / rate
