"""The channel names and frequency bands the recordings and the analyses agree on.

EEG follows the 10-20 system; the paper's engagement index uses F3 and F4 (Results, "Haptic
interaction enhances physiological engagement"). The eight sEMG muscles are the paper's Fig. 2
upper-limb set, by its abbreviations. An amplifier's stream is recognised by its LSL ``type``
(``EEG`` or ``EMG``) and its channels by these labels.
"""

from __future__ import annotations

#: The emulator's EEG montage: the frontal pair the index is read from and a few neighbours.
EEG_CHANNELS: tuple[str, ...] = ("F3", "F4", "Fz", "C3", "C4", "Pz")

#: The paper's engagement channels.
ENGAGEMENT_CHANNELS: tuple[str, ...] = ("F3", "F4")

#: Biceps brachii, triceps brachii, anterior / middle / posterior deltoid, pectoralis major,
#: middle trapezius, latissimus dorsi (Fig. 2A, E).
MUSCLES: tuple[str, ...] = ("BB", "TB", "AD", "MD", "PD", "PM", "MT", "LD")

#: EEG bands in Hz, [low, high): θ, α and β as the paper gives α and β (8-13, 13-30 Hz).
BANDS: dict[str, tuple[float, float]] = {
    "theta": (4.0, 8.0),
    "alpha": (8.0, 13.0),
    "beta": (13.0, 30.0),
}

#: The inter-participant coherence band of Fig. 2E.
COHERENCE_BAND_HZ: tuple[float, float] = (1.0, 3.0)

#: The engagement index's task span, seconds after the trial's start (Fig. 2B, C).
TASK_SPAN_S: tuple[float, float] = (3.0, 13.0)

#: LSL stream types.
EEG_TYPE = "EEG"
EMG_TYPE = "EMG"
MARKER_TYPE = "Markers"
