"""The physiological recordings' files under the data directory (issue 18; the rows are
server.records.physio's): where a trial's XDF file goes, how it is written (atomically) and
checked, and the summary of its streams the records keep.

``<data dir>/physio/<room id>/trial-<trial id>-terminal-<slot>.xdf``. An upload is streamed to a
temporary file beside that name (never held whole in memory), checked — it starts with ``XDF:``
and :func:`physio.xdf.read_xdf` parses it — then fsynced and renamed over the final name, and
the directory fsynced, so a reader never sees half a file and a crash leaves either the old
file or the new one. Everything here blocks (disk, parsing): the API runs it in a thread.
"""

from __future__ import annotations

import contextlib
import hashlib
import os
import re
from collections.abc import Iterable, Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

from server.backup import fsync_path

if TYPE_CHECKING:
    from physio.xdf import Stream

#: The directory under the data directory that holds the recordings.
PHYSIO_DIR = "physio"
#: The first bytes of every XDF file.
XDF_MAGIC = b"XDF:"
#: The default cap on one upload (a 64-channel amplifier at 2 kHz for a minute is ~30 MiB).
DEFAULT_MAX_BYTES = 256 * 1024 * 1024
_ROOM_ID_RE = re.compile(r"[0-9A-Za-z_-]{1,64}")


class PhysioFileError(Exception):
    """The upload is not a recording the server keeps; ``code`` names why (the API's answer)."""

    def __init__(self, code: str, message: str) -> None:
        super().__init__(message)
        self.code = code


def relative_path(room_id: str, trial_id: int, slot: int) -> str:
    """Where a trial's recording of ``slot`` lives, relative to the data directory."""
    if not _ROOM_ID_RE.fullmatch(room_id):
        raise ValueError(f"not a room id: {room_id!r}")
    return f"{PHYSIO_DIR}/{room_id}/trial-{int(trial_id)}-terminal-{int(slot)}.xdf"


def resolve(data_dir: Path, relative: str) -> Path:
    """``relative`` (a recording's ``path``) under ``data_dir``; ValueError if it leads out of
    the physio directory (a planted row must not make the server read or delete any file)."""
    root = (data_dir / PHYSIO_DIR).resolve()
    target = (data_dir / relative).resolve()
    if root not in target.parents:
        raise ValueError(f"{relative!r} is not under {PHYSIO_DIR}/")
    return target


def temp_path(data_dir: Path, relative: str) -> Path:
    """A new temporary name beside the final one (its directory created)."""
    final = resolve(data_dir, relative)
    final.parent.mkdir(parents=True, exist_ok=True)
    return final.with_name(f".{final.name}.{os.getpid()}.{os.urandom(4).hex()}.part")


def stream_summary(streams: Sequence[Stream]) -> list[dict[str, Any]]:
    """What the records keep of each stream: name, type, channels, nominal_srate, samples,
    first_s, last_s (server clock; None when empty), synthetic."""
    out = []
    for s in streams:
        n = len(s.timestamps)
        out.append(
            {
                "name": s.name,
                "type": s.type,
                "channels": list(s.channels),
                "nominal_srate": float(s.nominal_srate),
                "samples": n,
                "first_s": float(s.timestamps[0]) if n else None,
                "last_s": float(s.timestamps[-1]) if n else None,
                "synthetic": bool(s.synthetic),
            }
        )
    return out


def check_and_place(temp: Path, data_dir: Path, relative: str) -> tuple[str, list[dict[str, Any]]]:
    """Check the uploaded ``temp`` file (XDF magic, parses), then move it into place atomically.
    Returns its SHA-256 and its streams' summary; on PhysioFileError the temporary file is gone
    and nothing was placed."""
    try:
        with temp.open("rb") as f:
            if f.read(len(XDF_MAGIC)) != XDF_MAGIC:
                raise PhysioFileError("not_xdf", "the file is not XDF: it must start with XDF:")
            f.seek(0)
            digest = hashlib.sha256()
            for chunk in iter(lambda: f.read(1 << 20), b""):
                digest.update(chunk)
        streams = parse(temp)
        fsync_path(temp)
        final = resolve(data_dir, relative)
        os.replace(temp, final)
        fsync_path(final.parent)
    except BaseException:
        with contextlib.suppress(OSError):
            temp.unlink()
        raise
    return digest.hexdigest(), stream_summary(streams)


def parse(path: Path) -> list[Stream]:
    """The file's streams, or PhysioFileError("bad_xdf") if it does not parse."""
    from physio.xdf import read_xdf

    try:
        info, streams = read_xdf(path)
    except Exception as exc:  # pyxdf raises whatever a damaged file makes it trip on
        raise PhysioFileError("bad_xdf", f"the XDF file does not parse: {exc}") from exc
    # pyxdf skips chunks it cannot read, so garbage after the magic reads as an empty file;
    # every XDF file starts with its FileHeader, which names the format's version.
    if "version" not in info:
        raise PhysioFileError("bad_xdf", "the XDF file has no file header (no <version>)")
    return streams


def sha256_of(path: Path) -> str | None:
    """The file's SHA-256, or None if it cannot be read."""
    digest = hashlib.sha256()
    try:
        with path.open("rb") as f:
            for chunk in iter(lambda: f.read(1 << 20), b""):
                digest.update(chunk)
    except OSError:
        return None
    return digest.hexdigest()


def remove(data_dir: Path, relatives: Iterable[str]) -> int:
    """Delete recordings (an erased patient's); how many files were removed."""
    n = 0
    for rel in relatives:
        if not rel:
            continue
        try:
            resolve(data_dir, rel).unlink()
            n += 1
        except (OSError, ValueError):
            continue
    return n
