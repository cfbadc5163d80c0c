"""``haptinet backup`` taken while a trial runs and is written, and ``haptinet restore``: every
trial that had ended reads back whole from the restored records, the running one as far as it
was flushed; a damaged or foreign file is refused, and so is a restore under a running server."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

from game import protocol as p
from haptinet.cli import main as haptinet_main
from server import backup
from server.config import RoomConfig
from server.hub import Hub
from server.records import Store
from server.room import Room


def _feed(room: Room, start: float, n: int) -> float:
    """``n`` states of both slots 10 ms apart from ``start``, the room ticked after each."""
    t = start
    for k in range(n):
        t = start + 0.01 * (k + 1)
        for slot in (0, 1):
            room.on_state(slot, p.State(k, t, 0.01 * slot, 0.0, 0.0, 0.0, 1.5, 0), t)
        room.tick(t)
    return t


@pytest.mark.asyncio
async def test_a_backup_taken_mid_trial_restores_every_ended_trial(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    data = tmp_path / "server"
    data.mkdir()
    store = Store(data / backup.DB_NAME)
    hub = Hub(store)
    try:
        store.add_patient("P07", None, "", 0.0)
        store.add_patient("P08", None, "", 0.0)
        config = RoomConfig(
            users=2, countdown_s=0.0, seconds=2.0, predictor="cvmp", patients=("P07", "P08")
        )
        room, _ = hub.create_room(config, None)
        now = hub.now()
        room.on_join(0, 1, now)
        room.on_join(1, 2, now)
        for _ in range(2):  # two trials run to their end
            room.start_trial(now)
            hub.drain(room)
            now = _feed(room, now, 210) + 0.5
            hub.drain(room)
        room.start_trial(now)  # the third runs while the backup is taken: 1.5 s of 2
        hub.drain(room)
        now = _feed(room, now, 150)
        hub.drain(room)
        await hub.flush_records()
        [mid] = [t for t in store.list_trials(room_id=room.id) if t.status == "running"]
        saved_mid = store.trial_log(mid.id)
        assert saved_mid  # its first second is in the records
        out = tmp_path / "offsite" / "b.sqlite"
        assert haptinet_main(["backup", "--data-dir", str(data), "--out", str(out)]) == 0
        said = capsys.readouterr().out
        assert f"backed up to {out}" in said and "3 trials (2 ended)" in said, said
        ended = [t for t in store.list_trials(room_id=room.id) if t.status != "running"]
        expected = {t.id: (store.trial_metrics(t.id), store.trial_log(t.id)) for t in ended}
        # The server writes on after the backup (the third trial to its end); the backup is
        # the instant it was taken.
        _feed(room, now, 60)
        hub.drain(room)
        await hub.flush_records()
        logged_live = len(store.trial_log(mid.id))
    finally:
        await hub.shutdown()
        store.close()
    assert len(expected) == 2 and all(len(log) >= 2 * 190 for _, log in expected.values())

    fresh = tmp_path / "restored"
    assert haptinet_main(["restore", str(out), "--data-dir", str(fresh)]) == 0
    assert "3 trials (2 ended), 2 patients" in capsys.readouterr().out
    restored = Store(fresh / backup.DB_NAME)
    try:
        trials = restored.list_trials(room_id=room.id)
        assert {t.id for t in trials if t.status != "running"} == set(expected)
        for tid, (metrics, log) in expected.items():
            assert restored.trial_metrics(tid) == metrics
            assert restored.trial_log(tid) == log
        assert [t.id for t in trials if t.status == "running"] == [mid.id]
        # The running trial as far as it was saved when the backup was taken, not the rows
        # written after it.
        assert restored.trial_log(mid.id) == saved_mid and len(saved_mid) < logged_live
        assert [pt.code for pt in restored.list_patients()] == ["P07", "P08"]
    finally:
        restored.close()


def test_a_restore_keeps_the_records_it_replaces(tmp_path: Path) -> None:
    a, b = tmp_path / "a", tmp_path / "b"
    for d, code in ((a, "P-A1"), (b, "P-B1")):
        d.mkdir()
        s = Store(d / backup.DB_NAME)
        s.add_patient(code, None, "", 0.0)
        s.close()
    bak = backup.backup(a / backup.DB_NAME, tmp_path / "a.sqlite").path
    summary, kept = backup.restore(bak, b)
    assert kept is not None and kept.name.startswith("haptinet.sqlite.before-restore-")
    assert summary.patients == 1
    for path, code in ((b / backup.DB_NAME, "P-A1"), (kept, "P-B1")):
        s = Store(path)
        assert [pt.code for pt in s.list_patients()] == [code]
        s.close()


def test_damaged_foreign_and_newer_files_are_refused_and_nothing_changes(tmp_path: Path) -> None:
    good = tmp_path / "data"
    good.mkdir()
    Store(good / backup.DB_NAME).close()
    before = (good / backup.DB_NAME).read_bytes()
    not_sqlite = tmp_path / "notes.txt"
    not_sqlite.write_text("minutes of the meeting\n" * 100)
    foreign = tmp_path / "other.sqlite"
    import sqlite3

    c = sqlite3.connect(foreign)
    c.execute("CREATE TABLE t (x)")
    c.commit()
    c.close()
    newer = tmp_path / "newer.sqlite"
    newer.write_bytes(before)
    c = sqlite3.connect(newer)
    c.execute("UPDATE schema_version SET version = version + 1")
    c.commit()
    c.close()
    for path, why in (
        (not_sqlite, "not a HaptiNet records file"),
        (foreign, "not a HaptiNet records file"),
        (newer, "newer than this HaptiNet"),
        (tmp_path / "missing.sqlite", "is not a file"),
    ):
        with pytest.raises(backup.BackupError, match=why):
            backup.restore(path, good)
    assert (good / backup.DB_NAME).read_bytes() == before
    assert sorted(x.name for x in good.iterdir()) == [backup.DB_NAME]
    # A backup never overwrites.
    with pytest.raises(backup.BackupError, match="exists already"):
        backup.backup(good / backup.DB_NAME, not_sqlite)


def test_a_restore_under_a_process_that_has_the_records_open_is_refused(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    data = tmp_path / "data"
    data.mkdir()
    Store(data / backup.DB_NAME).close()
    bak = backup.backup(data / backup.DB_NAME, tmp_path / "b.sqlite").path
    holder = subprocess.Popen(
        [sys.executable, "-c",
         "import sqlite3, sys; c = sqlite3.connect(sys.argv[1]); c.execute('SELECT 1');"
         " print('open', flush=True); sys.stdin.read()", str(data / backup.DB_NAME)],
        stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True,
    )  # fmt: skip
    try:
        assert holder.stdout is not None and holder.stdout.readline() == "open\n"
        assert haptinet_main(["restore", str(bak), "--data-dir", str(data)]) == 1
        err = capsys.readouterr().err
        assert f"is open in process {holder.pid}" in err and "nothing changed" in err, err
    finally:
        holder.communicate("")
    assert haptinet_main(["restore", str(bak), "--data-dir", str(data)]) == 0
