"""The recorder's sans-IO buffer (:class:`physio.capture.StreamBuffer`): chunks in on this
machine's LSL clock, a trial's window out on the server clock; gaps counted; memory bounded."""

from __future__ import annotations

import numpy as np
import pytest

from physio.capture import QUIET_S, StreamBuffer, StreamInfo

EEG = StreamInfo("amp-eeg", "EEG", ("F3", "F4"), 500.0, "src", "microvolts", True)


def chunked(buf: StreamBuffer, t0: float, n: int, rate: float, size: int = 7) -> None:
    t = t0 + np.arange(n) / rate
    x = np.column_stack([np.arange(n), -np.arange(n)]).astype(float)
    for i in range(0, n, size):
        buf.add(t[i : i + size], x[i : i + size])


def test_a_window_is_cut_on_the_server_clock_with_the_offset_given() -> None:
    buf = StreamBuffer(EEG)
    chunked(buf, 100.0, 5000, 500.0)  # 100-110 s local
    offset = 900.0  # server = local + 900
    w = buf.window(1002.0, 1004.0, offset)
    assert w.timestamps.size == 1000  # 2 s at 500 Hz, [start, end)
    assert w.timestamps[0] == pytest.approx(1002.0, abs=1e-9)
    assert w.timestamps[-1] == pytest.approx(1004.0 - 1 / 500.0, abs=1e-9)
    # The samples that go with those stamps: sample k was stamped 100 + k/500 locally.
    assert w.samples[0, 0] == 1000.0 and w.samples[0, 1] == -1000.0
    assert (w.name, w.type, w.channels, w.synthetic) == ("amp-eeg", "EEG", ("F3", "F4"), True)
    assert buf.samples == 5000 and buf.dropped == 0


def test_gaps_in_a_regular_stream_count_as_lost_samples() -> None:
    buf = StreamBuffer(EEG)
    t = 10.0 + np.arange(1000) / 500.0
    keep = np.ones(1000, bool)
    keep[100:125] = False  # 25 samples never arrive
    keep[600:601] = False  # and one more
    for i in range(0, 1000, 10):
        sl = slice(i, i + 10)
        buf.add(t[sl][keep[sl]], np.zeros((int(keep[sl].sum()), 2)))
    assert buf.dropped == 26
    assert buf.samples == 974


def test_history_is_bounded_and_a_stream_goes_quiet() -> None:
    buf = StreamBuffer(EEG, history_s=5.0, opened_local_s=0.0)
    assert not buf.quiet(QUIET_S - 0.1) and buf.quiet(QUIET_S + 0.1)  # nothing since opened
    chunked(buf, 0.0, 500 * 20, 500.0, size=50)
    w = buf.window(-1e9, 1e9, 0.0)
    # Whole chunks older than the history went; what is left covers about the last 5 s.
    assert 5.0 <= w.timestamps[-1] - w.timestamps[0] < 5.2
    last = float(w.timestamps[-1])
    assert not buf.quiet(last + QUIET_S - 0.1) and buf.quiet(last + QUIET_S + 0.1)


def test_markers_are_kept_as_strings_and_never_quiet() -> None:
    info = StreamInfo("events", "Markers", ("label",), 0.0)
    buf = StreamBuffer(info)
    buf.add([1.0, 2.5], [["go"], ["stop"]])
    w = buf.window(0.0, 3.0, 10.0)
    assert w.timestamps.size == 0  # on the server clock they are at 11 and 12.5
    w = buf.window(10.0, 13.0, 10.0)
    assert [str(v[0]) for v in w.samples] == ["go", "stop"]
    assert not buf.quiet(1e6) and buf.dropped == 0


def test_lost_samples_counts_gaps_and_a_silent_tail_but_not_an_unopened_head() -> None:
    from physio.capture import lost_samples
    from physio.xdf import Stream

    rate = 100.0
    t = 10.0 + np.arange(1000) / rate  # 10.00 ... 19.99
    keep = np.ones(1000, bool)
    keep[200:210] = False  # 10 lost inside
    s = Stream("x", "EEG", ("F3",), rate, t[keep], np.zeros((int(keep.sum()), 1)))
    assert lost_samples(s, 10.0, 20.0) == 10
    # Opened 2 s into the window: the head is not a loss; stopped 1 s early: the tail is.
    assert lost_samples(s, 8.0, 21.0) == 10 + 100
    empty = Stream("x", "EEG", ("F3",), rate, np.zeros(0), np.zeros((0, 1)))
    assert lost_samples(empty, 10.0, 12.0) == 200
    marks = Stream("m", "Markers", ("label",), 0.0, np.zeros(0), np.zeros((0, 1), dtype=object))
    assert lost_samples(marks, 10.0, 12.0) == 0
