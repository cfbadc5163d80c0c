"""physio.xdf: our writer against pyxdf's reader (an independent implementation of XDF 1.0).

Round trips an 8-channel 1 kHz stream, a 6-channel 500 Hz stream, a unicode marker stream and
an empty stream; checks timestamps come back bit-exact and samples to float32 precision, that
``pyxdf.load_xdf`` called directly sees the same streams and headers, that the atomic write
leaves no temporary file and nothing under the final name when it fails, and the rejections.
"""

from __future__ import annotations

import io
import os
from pathlib import Path
from typing import Any

import numpy as np
import pytest

pyxdf = pytest.importorskip("pyxdf")

from physio import xdf  # noqa: E402
from physio.channels import EEG_CHANNELS, MUSCLES  # noqa: E402
from physio.xdf import Stream, markers, read_xdf, write_xdf  # noqa: E402

EIGHT = ("F3", "F4", "Fz", "C3", "C4", "Pz", "O1", "O2")


def _eeg() -> Stream:
    rng = np.random.default_rng(11)
    n = 2500  # three Samples chunks, the last partial
    # Jittered, irregular-looking times: bit-exactness must not rely on a regular grid.
    stamps = 1234.5 + np.arange(n) / 1000.0 + rng.uniform(0, 1e-5, n)
    return Stream(
        name="EEG amp",
        type="EEG",
        channels=EIGHT,
        nominal_srate=1000.0,
        timestamps=stamps,
        samples=rng.normal(0.0, 30.0, (n, 8)),
        source_id="eeg-1",
        synthetic=True,
    )


def _emg() -> Stream:
    rng = np.random.default_rng(12)
    n = 1200
    return Stream(
        name="EMG amp",
        type="EMG",
        channels=MUSCLES[:6],
        nominal_srate=500.0,
        timestamps=1234.0 + np.arange(n) / 500.0,
        samples=rng.normal(0.0, 200.0, (n, 6)),
        source_id="emg-1",
        unit="microvolts",
    )


def _markers() -> Stream:
    events = [(1234.6, "trial_start"), (1235.0, "Co-op ✓ β"), (1235.0, "同時"), (1236.25, "end")]
    return markers("Trial markers", events)


def _empty() -> Stream:
    return Stream(
        name="silent",
        type="EEG",
        channels=EEG_CHANNELS,
        nominal_srate=250.0,
        timestamps=np.zeros(0),
        samples=np.zeros((0, len(EEG_CHANNELS))),
        unit="uV",
    )


def _all() -> list[Stream]:
    return [_eeg(), _emg(), _markers(), _empty()]


def _assert_same(got: Stream, want: Stream) -> None:
    assert got.name == want.name
    assert got.type == want.type
    assert got.channels == want.channels
    assert got.nominal_srate == want.nominal_srate
    assert got.source_id == want.source_id
    assert got.unit == want.unit
    assert got.synthetic == want.synthetic
    assert got.timestamps.dtype == np.float64
    assert np.array_equal(got.timestamps, want.timestamps)  # bit-exact
    assert got.samples.shape == want.samples.shape
    if want.samples.dtype == object:
        assert got.samples.dtype == object
        assert got.samples.tolist() == want.samples.tolist()
    else:
        assert got.samples.dtype == np.float64
        # Stored as float32: exactly the float32 rounding of what was written.
        expected = want.samples.astype(np.float32).astype(np.float64)
        assert np.array_equal(got.samples, expected)
        np.testing.assert_allclose(got.samples, want.samples, rtol=2**-23, atol=0)


def test_round_trip_path(tmp_path: Path) -> None:
    streams = _all()
    path = tmp_path / "session.xdf"
    write_xdf(path, streams, info={"session": "s01", "condition": "Co-op"})
    header, back = read_xdf(path)
    assert header == {"version": "1.0", "clock": "server", "session": "s01", "condition": "Co-op"}
    assert len(back) == len(streams)
    for got, want in zip(back, streams, strict=True):
        _assert_same(got, want)
    assert sorted(os.listdir(tmp_path)) == ["session.xdf"]  # no temporary file left


def test_round_trip_file_object() -> None:
    streams = _all()
    buf = io.BytesIO()
    write_xdf(buf, streams)
    assert not buf.closed
    buf.seek(0)
    header, back = read_xdf(buf)
    assert not buf.closed  # pyxdf closes what it reads; read_xdf must not close ours
    assert header["clock"] == "server"
    for got, want in zip(back, streams, strict=True):
        _assert_same(got, want)


def _pyxdf_info(d: dict[str, Any], key: str) -> str:
    value: str = d["info"][key][0]
    return value


def test_pyxdf_directly(tmp_path: Path) -> None:
    streams = _all()
    path = tmp_path / "direct.xdf"
    write_xdf(path, streams, info={"site": "lab"})
    raw, header = pyxdf.load_xdf(str(path), synchronize_clocks=False, dejitter_timestamps=False)
    assert header["info"]["version"] == ["1.0"]
    assert header["info"]["clock"] == ["server"]
    assert header["info"]["site"] == ["lab"]
    assert len(raw) == len(streams)
    for sid, (d, want) in enumerate(zip(raw, streams, strict=True), start=1):
        assert d["info"]["stream_id"] == sid
        assert _pyxdf_info(d, "name") == want.name
        assert _pyxdf_info(d, "type") == want.type
        assert int(_pyxdf_info(d, "channel_count")) == len(want.channels)
        assert float(_pyxdf_info(d, "nominal_srate")) == want.nominal_srate
        is_string = want.samples.dtype == object
        assert _pyxdf_info(d, "channel_format") == ("string" if is_string else "float32")
        chans = d["info"]["desc"][0]["channels"][0]["channel"]
        assert [c["label"][0] for c in chans] == list(want.channels)
        assert np.array_equal(d["time_stamps"], want.timestamps)
        footer = d["footer"]["info"]
        assert int(footer["sample_count"][0]) == len(want.timestamps)
        if len(want.timestamps):
            assert float(footer["first_timestamp"][0]) == want.timestamps[0]
            assert float(footer["last_timestamp"][0]) == want.timestamps[-1]
        # One clock offset of 0 per stream: the times are server-clock already.
        assert d["clock_values"] == [0.0]
        if is_string:
            assert d["time_series"] == want.samples.tolist()
        else:
            if len(want.timestamps):  # pyxdf makes an empty stream's array float64
                assert d["time_series"].dtype == np.float32
            assert np.array_equal(d["time_series"], want.samples.astype(np.float32))


def test_pyxdf_clock_sync_is_a_no_op(tmp_path: Path) -> None:
    streams = _all()
    path = tmp_path / "sync.xdf"
    write_xdf(path, streams)
    raw, _ = pyxdf.load_xdf(str(path), synchronize_clocks=True, dejitter_timestamps=False)
    for d, want in zip(raw, streams, strict=True):
        assert np.array_equal(d["time_stamps"], want.timestamps)


def test_samples_are_chunked_with_boundaries(tmp_path: Path) -> None:
    path = tmp_path / "chunks.xdf"
    n = xdf.CHUNK_SAMPLES * (xdf.BOUNDARY_EVERY + 1) + 3
    stamps = np.arange(n) / 1000.0
    big = Stream("big", "EEG", EIGHT, 1000.0, stamps, np.ones((n, 8)))
    write_xdf(path, [big])
    data = path.read_bytes()
    assert data[:4] == b"XDF:"
    # A boundary after BOUNDARY_EVERY Samples chunks and one before the footers.
    assert data.count(bytes.fromhex("43A546DCCBF5410FB30ED5467383CBE4")) == 2
    _, back = read_xdf(path)
    assert np.array_equal(back[0].timestamps, stamps)


def test_markers_helper() -> None:
    m = markers("ev", [(1.0, "a"), (2.5, "ü")])
    assert m.type == "Markers"
    assert m.nominal_srate == 0.0
    assert m.channels == ("label",)
    assert m.samples.shape == (2, 1)
    assert m.samples.dtype == object
    assert m.samples[:, 0].tolist() == ["a", "ü"]
    assert m.timestamps.tolist() == [1.0, 2.5]
    empty = markers("none", [])
    assert empty.samples.shape == (0, 1)
    assert empty.timestamps.shape == (0,)


def test_failed_write_leaves_no_file(tmp_path: Path) -> None:
    path = tmp_path / "bad.xdf"
    bad = Stream("bad", "EEG", EIGHT, 1000.0, np.array([0.0, 1.0]), np.zeros((3, 8)))
    with pytest.raises(ValueError, match="shape"):
        write_xdf(path, [_eeg(), bad])
    assert os.listdir(tmp_path) == []


def test_failure_mid_write_keeps_old_file_and_no_temp(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    path = tmp_path / "rec.xdf"
    path.write_bytes(b"previous recording")
    real = xdf._encode_samples
    calls = {"n": 0}

    def failing(s: Stream, start: int, stop: int) -> bytes:
        calls["n"] += 1
        if calls["n"] == 2:  # after the first Samples chunk reached the temporary file
            raise OSError("disk full")
        return real(s, start, stop)

    monkeypatch.setattr(xdf, "_encode_samples", failing)
    with pytest.raises(OSError, match="disk full"):
        write_xdf(path, _all())
    assert path.read_bytes() == b"previous recording"
    assert os.listdir(tmp_path) == ["rec.xdf"]

    fresh = tmp_path / "fresh.xdf"
    calls["n"] = 0
    with pytest.raises(OSError):
        write_xdf(fresh, _all())
    assert not fresh.exists()
    assert os.listdir(tmp_path) == ["rec.xdf"]


def _numeric(stamps: Any, samples: Any, channels: tuple[str, ...] = ("a", "b")) -> Stream:
    return Stream("s", "EEG", channels, 100.0, np.asarray(stamps), np.asarray(samples))


@pytest.mark.parametrize(
    ("stream", "match"),
    [
        (_numeric([0.0, 1.0], np.zeros((3, 2))), "shape"),
        (_numeric([0.0, 1.0], np.zeros((2, 3))), "shape"),
        (_numeric([[0.0, 1.0]], np.zeros((2, 2))), "shape"),
        (_numeric([0.0, np.nan], np.zeros((2, 2))), "non-finite"),
        (_numeric([0.0, np.inf], np.zeros((2, 2))), "non-finite"),
        (_numeric([0.0, 2.0, 1.0], np.zeros((3, 2))), "increasing"),
        (_numeric([0.0, 1.0, 1.0], np.zeros((3, 2))), "increasing"),
        (_numeric([0.0], np.zeros((1, 0)), channels=()), "empty channel"),
        (_numeric([0.0], np.array([["x", "y"]])), "dtype"),
    ],
)
def test_rejections(stream: Stream, match: str) -> None:
    buf = io.BytesIO()
    with pytest.raises(ValueError, match=match):
        write_xdf(buf, [_eeg(), stream])
    assert buf.getvalue() == b""  # validated before anything is written


def test_marker_rejections() -> None:
    back = markers("m", [(2.0, "b"), (1.0, "a")])
    with pytest.raises(ValueError, match="non-decreasing"):
        write_xdf(io.BytesIO(), [back])
    labels = np.empty((1, 1), dtype=object)
    labels[0, 0] = 3
    with pytest.raises(ValueError, match="not str"):
        write_xdf(io.BytesIO(), [Stream("m", "Markers", ("label",), 0.0, np.zeros(1), labels)])


def test_info_rejections() -> None:
    with pytest.raises(ValueError, match="clock"):
        write_xdf(io.BytesIO(), [], info={"clock": "local"})
    with pytest.raises(ValueError, match="XML"):
        write_xdf(io.BytesIO(), [], info={"two words": "x"})
    buf = io.BytesIO()
    write_xdf(buf, [], info={"clock": "server"})  # the value we write anyway: accepted
    buf.seek(0)
    header, streams = read_xdf(buf)
    assert header == {"version": "1.0", "clock": "server"}
    assert streams == []
