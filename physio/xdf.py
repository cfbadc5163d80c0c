"""The recording container: XDF 1.0, the file LSL's LabRecorder writes and ``pyxdf`` reads.

Why XDF: it is what the EEG / sEMG community already opens (``pyxdf``, MNE, EEGLAB, MoBILAB),
it keeps every stream's own timestamps instead of resampling them onto one grid, and it holds
amplifier streams and event markers side by side in one file. A session's physiological record
is therefore a plain XDF file a clinician's existing tools read, not a format of ours.

What this writer puts in the file (XDF 1.0: ``XDF:`` then chunks, each ``[length][tag]
[content]`` with a variable-length length of 1, 4 or 8 bytes):

- tag 1 FileHeader: ``<info><version>1.0</version><clock>server</clock>...</info>`` plus the
  caller's ``info`` fields.
- tag 2 StreamHeader per stream (ids 1..N): name, type, channel_count, nominal_srate,
  channel_format, source_id, created_at and ``<desc>`` with ``<channels><channel><label>,
  <unit>, <type>`` per channel and ``<synthetic>true|false</synthetic>``.
- tag 4 ClockOffset, one per stream, offset 0: the timestamps are *already* on the server clock
  when they are written (the capture side converts them), which the file header says with
  ``<clock>server</clock>``; ``pyxdf``'s ``synchronize_clocks`` is then a no-op, and a reader
  that applies offsets gets the same times as one that does not.
- tag 3 Samples, at most :data:`CHUNK_SAMPLES` samples each, interleaved across streams in time
  order as a recorder would have written them. Every sample carries its own float64 timestamp
  (the "deduced" form is never used), so timestamps round-trip bit-exactly. Numeric streams are
  stored as **float32** (``channel_format`` ``float32``, the amplifiers' own resolution, half
  the size of double64) and read back as float64: values round-trip to float32 precision, not
  exactly. Marker streams are ``string`` streams, UTF-8.
- tag 5 Boundary after every :data:`BOUNDARY_EVERY` Samples chunks and before the footers, so
  a reader can resynchronise in a damaged file.
- tag 6 StreamFooter per stream: first_timestamp, last_timestamp, sample_count, clock_offsets.

Sans-IO apart from the one file it is handed: :func:`write_xdf` writes only to the target
(atomically when the target is a path: a temporary file in the same directory, fsync, rename,
so a crash never leaves half a file under the final name); :func:`read_xdf` reads only the
source, through ``pyxdf.load_xdf`` with clock synchronisation and dejittering off.
"""

from __future__ import annotations

import contextlib
import io
import os
import struct
import tempfile
import xml.etree.ElementTree as ET
from collections.abc import Iterator, Mapping, Sequence
from dataclasses import dataclass
from typing import Any, BinaryIO

import numpy as np

from physio.channels import MARKER_TYPE

#: Samples per Samples chunk (LabRecorder writes one chunk per pull, typically tens to
#: thousands of samples; 1000 keeps a chunk of an 8-channel stream at ~45 kB).
CHUNK_SAMPLES = 1000

#: A Boundary chunk after this many Samples chunks (and one before the footers).
BOUNDARY_EVERY = 10

#: The Boundary chunk's content, the UUID the XDF specification fixes.
_BOUNDARY_UUID = bytes.fromhex("43A546DCCBF5410FB30ED5467383CBE4")

_TAG_FILE_HEADER = 1
_TAG_STREAM_HEADER = 2
_TAG_SAMPLES = 3
_TAG_CLOCK_OFFSET = 4
_TAG_BOUNDARY = 5
_TAG_STREAM_FOOTER = 6

#: File-header fields this module writes itself.
_RESERVED_INFO = {"version": "1.0", "clock": "server"}


@dataclass(frozen=True)
class Stream:
    """One recorded stream: an amplifier's channels or a marker stream, on the server clock.

    ``samples`` is ``(n, len(channels))`` float64 for numeric streams; for markers (and any
    string stream) an ``(n, len(channels))`` object array of ``str``. ``synthetic`` marks data
    made by :mod:`physio.signals` rather than recorded from a person; it travels in the file.
    """

    name: str
    type: str  # "EEG", "EMG", "Markers"
    channels: tuple[str, ...]
    nominal_srate: float  # Hz, 0 for irregular (markers)
    timestamps: np.ndarray  # (n,) float64 seconds on the server clock
    samples: np.ndarray  # (n, n_channels) float64; markers: (n, 1) object array of str
    source_id: str = ""
    unit: str = "microvolts"
    synthetic: bool = False


def _is_string(s: Stream) -> bool:
    """A string (marker) stream, written with ``channel_format`` ``string``: object samples."""
    return bool(s.samples.dtype == object)


def markers(stream_name: str, events: Sequence[tuple[float, str]]) -> Stream:
    """A Markers stream (one ``label`` channel, irregular rate) from ``(time, label)`` pairs."""
    stamps = np.array([float(t) for t, _ in events], dtype=np.float64).reshape(-1)
    labels = np.empty((len(events), 1), dtype=object)
    for k, (_, label) in enumerate(events):
        labels[k, 0] = str(label)
    return Stream(
        name=stream_name,
        type=MARKER_TYPE,
        channels=("label",),
        nominal_srate=0.0,
        timestamps=stamps,
        samples=labels,
        unit="",
    )


# --------------------------------------------------------------------------------------------
# Writing


def write_xdf(
    target: str | os.PathLike[str] | BinaryIO,
    streams: Sequence[Stream],
    *,
    info: Mapping[str, str] = {},  # read only, never mutated
) -> None:
    """Write ``streams`` as one XDF 1.0 file to ``target`` (a path, or a binary file object).

    Every stream is validated before the first byte is written; :class:`ValueError` for a
    samples shape that does not match the timestamps or the channels, a non-finite or
    decreasing timestamp (numeric streams: strictly increasing; markers may share a time), an
    empty channel list, a non-string marker or an ``info`` key that is not an XML name or
    that would overwrite ``version`` / ``clock``. A path is written atomically; a file object
    is written from its current position and left open.
    """
    checked = [_validated(s) for s in streams]
    header = _file_header(info)
    if isinstance(target, (str, os.PathLike)):
        _write_atomic(os.fspath(target), header, checked)
    else:
        _write_to(target, header, checked)


def _write_atomic(path: str, header: bytes, streams: list[Stream]) -> None:
    directory = os.path.dirname(os.path.abspath(path))
    fd, tmp = tempfile.mkstemp(
        prefix="." + os.path.basename(path) + ".", suffix=".tmp", dir=directory
    )
    try:
        # mkstemp's 0600 would make a recording unreadable to the clinic's other accounts.
        with contextlib.suppress(OSError):
            os.chmod(tmp, 0o644)
        with os.fdopen(fd, "wb") as f:
            _write_to(f, header, streams)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        with contextlib.suppress(FileNotFoundError):
            os.unlink(tmp)
        raise
    _fsync_dir(directory)


def _fsync_dir(directory: str) -> None:
    """Make the rename durable where the platform allows a directory fsync (POSIX)."""
    try:
        dfd = os.open(directory, os.O_RDONLY)
    except OSError:
        return
    try:
        with contextlib.suppress(OSError):
            os.fsync(dfd)
    finally:
        os.close(dfd)


def _write_to(f: BinaryIO, header: bytes, streams: list[Stream]) -> None:
    f.write(b"XDF:")
    f.write(_chunk(_TAG_FILE_HEADER, header))
    for sid, s in enumerate(streams, start=1):
        f.write(_stream_chunk(_TAG_STREAM_HEADER, sid, _stream_header(s)))
    for sid, s in enumerate(streams, start=1):
        f.write(_stream_chunk(_TAG_CLOCK_OFFSET, sid, _clock_offset(s)))
    for count, (sid, s, start) in enumerate(_chunk_order(streams), start=1):
        stop = min(start + CHUNK_SAMPLES, len(s.timestamps))
        f.write(_stream_chunk(_TAG_SAMPLES, sid, _encode_samples(s, start, stop)))
        if count % BOUNDARY_EVERY == 0:
            f.write(_chunk(_TAG_BOUNDARY, _BOUNDARY_UUID))
    f.write(_chunk(_TAG_BOUNDARY, _BOUNDARY_UUID))
    for sid, s in enumerate(streams, start=1):
        f.write(_stream_chunk(_TAG_STREAM_FOOTER, sid, _stream_footer(s)))


def _chunk_order(streams: list[Stream]) -> Iterator[tuple[int, Stream, int]]:
    """(stream id, stream, first sample) of every Samples chunk, by the chunk's first time."""
    order: list[tuple[float, int, int]] = []
    for sid, s in enumerate(streams, start=1):
        for start in range(0, len(s.timestamps), CHUNK_SAMPLES):
            order.append((float(s.timestamps[start]), sid, start))
    order.sort()
    for _, sid, start in order:
        yield sid, streams[sid - 1], start


def _varlen(n: int) -> bytes:
    """XDF's variable-length integer: a byte count (1, 4 or 8), then the little-endian value."""
    if n < 0:
        raise ValueError(f"negative length {n}")
    if n < 1 << 8:
        return b"\x01" + struct.pack("<B", n)
    if n < 1 << 32:
        return b"\x04" + struct.pack("<I", n)
    return b"\x08" + struct.pack("<Q", n)


def _chunk(tag: int, content: bytes) -> bytes:
    return _varlen(2 + len(content)) + struct.pack("<H", tag) + content


def _stream_chunk(tag: int, stream_id: int, content: bytes) -> bytes:
    return _chunk(tag, struct.pack("<I", stream_id) + content)


def _xml(root: ET.Element) -> bytes:
    body: bytes = ET.tostring(root, encoding="utf-8", xml_declaration=False)
    return b'<?xml version="1.0"?>' + body


def _sub(parent: ET.Element, tag: str, text: str) -> ET.Element:
    el = ET.SubElement(parent, tag)
    el.text = text
    return el


def _file_header(info: Mapping[str, str]) -> bytes:
    root = ET.Element("info")
    for key, value in _RESERVED_INFO.items():
        _sub(root, key, value)
    for key, value in info.items():
        if key in _RESERVED_INFO:
            if value != _RESERVED_INFO[key]:
                raise ValueError(f"info field {key!r} is written by write_xdf ({value!r})")
            continue
        if not _is_xml_name(key):
            raise ValueError(f"info field {key!r} is not an XML element name")
        _sub(root, key, str(value))
    return _xml(root)


def _is_xml_name(key: str) -> bool:
    if not key or key.lower().startswith("xml"):
        return False
    if not (key[0].isalpha() or key[0] == "_"):
        return False
    return all(c.isalnum() or c in "_-." for c in key)


def _first_time(s: Stream) -> float:
    return float(s.timestamps[0]) if len(s.timestamps) else 0.0


def _stream_header(s: Stream) -> bytes:
    root = ET.Element("info")
    _sub(root, "name", s.name)
    _sub(root, "type", s.type)
    _sub(root, "channel_count", str(len(s.channels)))
    _sub(root, "channel_format", "string" if _is_string(s) else "float32")
    _sub(root, "source_id", s.source_id)
    _sub(root, "nominal_srate", repr(float(s.nominal_srate)))
    _sub(root, "version", "1.1")
    _sub(root, "created_at", repr(_first_time(s)))
    desc = ET.SubElement(root, "desc")
    chans = ET.SubElement(desc, "channels")
    for label in s.channels:
        ch = ET.SubElement(chans, "channel")
        _sub(ch, "label", label)
        _sub(ch, "unit", s.unit)
        _sub(ch, "type", s.type)
    _sub(desc, "synthetic", "true" if s.synthetic else "false")
    return _xml(root)


def _clock_offset(s: Stream) -> bytes:
    """Offset 0, measured at the stream's first sample: the times are server-clock already."""
    return struct.pack("<dd", _first_time(s), 0.0)


def _stream_footer(s: Stream) -> bytes:
    n = len(s.timestamps)
    root = ET.Element("info")
    _sub(root, "first_timestamp", repr(float(s.timestamps[0])) if n else "0.0")
    _sub(root, "last_timestamp", repr(float(s.timestamps[-1])) if n else "0.0")
    _sub(root, "sample_count", str(n))
    offsets = ET.SubElement(root, "clock_offsets")
    offset = ET.SubElement(offsets, "offset")
    _sub(offset, "time", repr(_first_time(s)))
    _sub(offset, "value", "0.0")
    return _xml(root)


def _encode_samples(s: Stream, start: int, stop: int) -> bytes:
    """A Samples chunk's content after the stream id: count, then (8, float64 time, values)."""
    n = stop - start
    stamps = s.timestamps[start:stop]
    if _is_string(s):
        parts = [_varlen(n)]
        for k in range(n):
            parts.append(b"\x08" + struct.pack("<d", float(stamps[k])))
            for value in s.samples[start + k]:
                raw = str(value).encode("utf-8")
                parts.append(_varlen(len(raw)) + raw)
        return b"".join(parts)
    record = np.dtype([("flag", "u1"), ("time", "<f8"), ("values", "<f4", (len(s.channels),))])
    out = np.empty(n, dtype=record)
    out["flag"] = 8
    out["time"] = stamps
    out["values"] = s.samples[start:stop]
    return _varlen(n) + out.tobytes()


def _validated(s: Stream) -> Stream:
    """The stream with float64 timestamps (and float64 samples if numeric), or ValueError."""
    where = f"stream {s.name!r}"
    if not s.channels:
        raise ValueError(f"{where}: empty channel list")
    if any(not isinstance(c, str) for c in s.channels):
        raise ValueError(f"{where}: channel labels must be str")
    if not np.isfinite(s.nominal_srate) or s.nominal_srate < 0:
        raise ValueError(f"{where}: nominal_srate {s.nominal_srate} is not a rate >= 0")
    stamps = np.asarray(s.timestamps, dtype=np.float64)
    if stamps.ndim != 1:
        raise ValueError(f"{where}: timestamps have shape {stamps.shape}, not (n,)")
    samples = np.asarray(s.samples)
    shape = (len(stamps), len(s.channels))
    if samples.shape != shape:
        raise ValueError(f"{where}: samples have shape {samples.shape}, expected {shape}")
    if not np.all(np.isfinite(stamps)):
        raise ValueError(f"{where}: non-finite timestamp")
    steps = np.diff(stamps)
    string = samples.dtype == object
    if np.any(steps < 0) or (not string and np.any(steps == 0)):
        kind = "non-decreasing" if string else "strictly increasing"
        raise ValueError(f"{where}: timestamps are not {kind}")
    if string:
        if any(not isinstance(v, str) for v in samples.flat):
            raise ValueError(f"{where}: string stream with a value that is not str")
    elif samples.dtype.kind not in "biuf":
        raise ValueError(f"{where}: samples of dtype {samples.dtype} are neither numbers nor str")
    else:
        samples = samples.astype(np.float64)
    return Stream(
        name=s.name,
        type=s.type,
        channels=tuple(s.channels),
        nominal_srate=float(s.nominal_srate),
        timestamps=stamps,
        samples=samples,
        source_id=s.source_id,
        unit=s.unit,
        synthetic=s.synthetic,
    )


# --------------------------------------------------------------------------------------------
# Reading


def read_xdf(source: str | os.PathLike[str] | BinaryIO) -> tuple[dict[str, str], list[Stream]]:
    """The file header's info fields and the streams of an XDF file, in file order.

    Read with ``pyxdf.load_xdf(..., synchronize_clocks=False, dejitter_timestamps=False)``:
    the timestamps are exactly the ones stored. Numeric samples come back as float64 whatever
    their stored format, string samples as an object array of str. Files from other writers
    (LabRecorder) read too: a channel without a label is named by its index, a missing unit
    is ``""``, a missing ``<synthetic>`` is False. A file object is read from its current
    position and left open.
    """
    import pyxdf  # here, not at the top: writing needs only numpy (pyxdf is the physio extra)

    if isinstance(source, (str, os.PathLike)):
        arg: Any = os.fspath(source)
    else:
        arg = io.BytesIO(source.read())  # pyxdf closes what it reads; the caller's stays open
    raw_streams, header = pyxdf.load_xdf(arg, synchronize_clocks=False, dejitter_timestamps=False)
    return _header_fields(header), [_stream_from(d) for d in raw_streams]


def _text(node: Any, key: str, default: str = "") -> str:
    """``node[key][0]`` of pyxdf's dict-of-lists XML, or ``default``; empty elements are ``""``."""
    if not isinstance(node, dict):
        return default
    values = node.get(key)
    if not values:
        return default
    value = values[0]
    if value is None:
        return ""
    return value if isinstance(value, str) else default


def _header_fields(header: Any) -> dict[str, str]:
    info = header.get("info") if isinstance(header, dict) else None
    if not isinstance(info, dict):
        return {}
    return {key: _text(info, key) for key in info if isinstance(info[key][0], (str, type(None)))}


def _stream_from(d: dict[str, Any]) -> Stream:
    info = d["info"]
    n_ch = int(_text(info, "channel_count", "0"))
    desc = info.get("desc", [None])[0]
    channel_nodes: list[Any] = []
    if isinstance(desc, dict) and desc.get("channels") and isinstance(desc["channels"][0], dict):
        channel_nodes = list(desc["channels"][0].get("channel", []))
    labels = [_text(node, "label") for node in channel_nodes[:n_ch]]
    labels += [""] * (n_ch - len(labels))
    channels = tuple(label or str(k) for k, label in enumerate(labels))
    unit = _text(channel_nodes[0], "unit") if channel_nodes else ""
    synthetic = _text(desc, "synthetic").strip().lower() == "true"

    stamps = np.asarray(d["time_stamps"], dtype=np.float64).reshape(-1)
    series = d["time_series"]
    if _text(info, "channel_format") == "string":
        samples = np.empty((len(stamps), n_ch), dtype=object)
        for k, row in enumerate(series):
            for c in range(n_ch):
                samples[k, c] = str(row[c])
    else:
        samples = np.asarray(series, dtype=np.float64).reshape(len(stamps), n_ch)
    return Stream(
        name=_text(info, "name"),
        type=_text(info, "type"),
        channels=channels,
        nominal_srate=float(_text(info, "nominal_srate", "0") or 0.0),
        timestamps=stamps,
        samples=samples,
        source_id=_text(info, "source_id"),
        unit=unit,
        synthetic=synthetic,
    )
