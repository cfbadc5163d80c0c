"""Backups of the records and their restore (``haptinet backup``, ``haptinet restore``).

SQLite (the default records): the backup is SQLite's online backup API
(``sqlite3.Connection.backup``) from a read-only connection, so it is taken while the server
runs and writes. In WAL mode a reader holds one snapshot for the whole copy and never blocks the
writer (docs/design.md §8), so the copy is the records as of one instant: every trial that had
ended by then, whole, and the trial in progress as far as its log had been flushed (it is
``running`` in the copy; a server started on the restored records reopens its room as after a
crash and records that trial as aborted at its last flush, docs/design.md §8). The copy is
checked (``PRAGMA integrity_check``, the schema version this HaptiNet can open) before it is
moved into place, so a backup that exists is one that restores.

Restore puts a backup in the data directory's place: it refuses while any process has the
records open (a running server would keep writing to the old file's inode), checks the backup as
above, keeps the records it replaces beside it (``haptinet.sqlite.before-restore-<time>``), and
moves the copy in with one rename, so a failure half-way leaves the old records as they were.

PostgreSQL (a cluster's shared records) has its own tools, which this module does not imitate:
``pg_dump --format=custom`` while the cluster runs, and ``pg_restore --clean --if-exists`` into a
stopped cluster's database (docs/deploy.md, "Backups").
"""

from __future__ import annotations

import dataclasses
import datetime as dt
import os
import sqlite3
from dataclasses import dataclass
from pathlib import Path

from server.records import SCHEMA_VERSION

#: The records' file in a data directory (server.app.DB_NAME says the same; that module imports
#: the whole server, which a backup does not need).
DB_NAME = "haptinet.sqlite"


class BackupError(Exception):
    """What went wrong, in a sentence for the operator; nothing was changed."""


@dataclass(frozen=True)
class Summary:
    """What a records file holds, as a backup or restore reports it."""

    path: Path
    bytes: int
    schema_version: int
    trials: int
    finished_trials: int
    patients: int


def _stamp() -> str:
    return dt.datetime.now().strftime("%Y%m%dT%H%M%S")


def default_backup_path(data_dir: Path) -> Path:
    """``<data dir>/backups/haptinet-<local time>.sqlite``."""
    return data_dir / "backups" / f"haptinet-{_stamp()}.sqlite"


def check(path: Path) -> Summary:
    """Open ``path`` read-only and check that this HaptiNet can restore it: an intact SQLite
    file with the records' tables at a schema version up to ours. Raises BackupError."""
    if not path.is_file():
        raise BackupError(f"{path} is not a file")
    try:
        conn = sqlite3.connect(f"file:{path}?mode=ro", uri=True)
    except sqlite3.Error as exc:
        raise BackupError(f"{path} cannot be opened as SQLite: {exc}") from exc
    try:
        try:
            problems = [r[0] for r in conn.execute("PRAGMA integrity_check").fetchall()]
            row = conn.execute("SELECT version FROM schema_version WHERE id = 1").fetchone()
        except sqlite3.DatabaseError as exc:
            raise BackupError(f"{path} is not a HaptiNet records file: {exc}") from exc
        if problems != ["ok"]:
            raise BackupError(f"{path} is damaged: {'; '.join(problems[:5])}")
        if row is None:
            raise BackupError(f"{path} has no schema version: not a HaptiNet records file")
        version = int(row[0])
        if version > SCHEMA_VERSION:
            raise BackupError(
                f"{path} has schema version {version}, newer than this HaptiNet's "
                f"{SCHEMA_VERSION}: restore it with the HaptiNet that wrote it"
            )
        trials = int(conn.execute("SELECT COUNT(*) FROM trials").fetchone()[0])
        finished = int(
            conn.execute("SELECT COUNT(*) FROM trials WHERE status != 'running'").fetchone()[0]
        )
        patients = int(conn.execute("SELECT COUNT(*) FROM patients").fetchone()[0])
    finally:
        conn.close()
    return Summary(path, path.stat().st_size, version, trials, finished, patients)


def fsync_path(path: Path) -> None:
    """Flush a file, or a directory's entries (a rename into it), to the disk."""
    fd = os.open(path, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


def backup(db: Path, out: Path) -> Summary:
    """Copy the records file ``db`` to ``out`` (a new file) while a server may be writing it.
    Raises BackupError (and leaves no ``out``) on any failure."""
    if not db.is_file():
        raise BackupError(f"no records at {db}: give the server's --data-dir")
    if out.exists():
        raise BackupError(f"{out} exists already: a backup never overwrites a file")
    out.parent.mkdir(parents=True, exist_ok=True)
    partial = out.with_name(out.name + ".partial")
    try:
        src = sqlite3.connect(f"file:{db}?mode=ro", uri=True, timeout=30.0)
        try:
            dst = sqlite3.connect(partial)
            try:
                # pages=-1: the whole file in one step, i.e. under one read snapshot (WAL).
                src.backup(dst, pages=-1)
                dst.execute("PRAGMA journal_mode=DELETE")  # one self-contained file
            finally:
                dst.close()
        finally:
            src.close()
        fsync_path(partial)
        summary = check(partial)
        partial.rename(out)
    except (sqlite3.Error, OSError) as exc:
        partial.unlink(missing_ok=True)
        raise BackupError(f"backup of {db} failed: {exc}") from exc
    except BackupError:
        partial.unlink(missing_ok=True)
        raise
    fsync_path(out.parent)
    return dataclasses.replace(summary, path=out)


def holders(path: Path) -> list[int]:
    """PIDs of the processes that have ``path`` (or its -wal/-shm) open, from Linux's /proc;
    [] where /proc is not there to ask."""
    names = {str(path.resolve()) + suffix for suffix in ("", "-wal", "-shm")}
    found: list[int] = []
    proc = Path("/proc")
    if not proc.is_dir():
        return found
    for entry in proc.iterdir():
        if not entry.name.isdigit() or int(entry.name) == os.getpid():
            continue
        try:
            fds = list((entry / "fd").iterdir())
        except OSError:
            continue  # gone, or not ours to look at
        for fd in fds:
            try:
                if os.readlink(fd) in names:
                    found.append(int(entry.name))
                    break
            except OSError:
                continue
    return sorted(found)


def restore(backup_file: Path, data_dir: Path) -> tuple[Summary, Path | None]:
    """Put ``backup_file`` in place as ``data_dir``'s records. Returns the restored records'
    summary and where the records it replaced were kept (None if there were none)."""
    summary = check(backup_file)
    data_dir.mkdir(parents=True, exist_ok=True)
    db = data_dir / DB_NAME
    busy = holders(db)
    if busy:
        raise BackupError(
            f"{db} is open in process {', '.join(map(str, busy))}: stop the server "
            "(and anything else using the records) before restoring"
        )
    incoming = data_dir / f"{DB_NAME}.restoring"
    kept: Path | None = None
    try:
        incoming.write_bytes(backup_file.read_bytes())
        fsync_path(incoming)
        if db.exists():
            kept = data_dir / f"{DB_NAME}.before-restore-{_stamp()}"
            db.rename(kept)
        for suffix in ("-wal", "-shm"):
            # A closed database's leftovers; with the main file moved they belong to nothing.
            stale = data_dir / f"{DB_NAME}{suffix}"
            if stale.exists() and kept is not None:
                stale.rename(kept.with_name(kept.name + suffix))
            elif stale.exists():
                stale.unlink()  # no main file to go with: SQLite must not replay it onto ours
        incoming.rename(db)
        fsync_path(data_dir)
    except OSError as exc:
        incoming.unlink(missing_ok=True)
        if kept is not None and not db.exists():
            kept.rename(db)
        raise BackupError(f"restoring {backup_file} into {data_dir} failed: {exc}") from exc
    return dataclasses.replace(summary, path=db), kept
