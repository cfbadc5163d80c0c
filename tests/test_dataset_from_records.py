"""``haptinet dataset --from-records``: recorded trials as the ILMP's dataset format."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from game.trial_plan import trial_trajectory
from haptinet.cli import main as haptinet_main
from haptinet.recording import record_from_rows
from predictors.dataset import TARGET_LOOKAHEAD, load_dataset, read_manifest
from predictors.features import SERIES, trial_samples, user_spec
from server.records import LogRow, Store

T0 = 1000.0
SECONDS = 3.0
#: Each terminal ticks on its own clock: its packets' game times are off the 10-ms grid.
PHASE_S = (0.003, 0.007)
#: Per slot, each series is a line a + b·t in game time (linear interpolation is exact on it).
LINES = {
    "x_m": ((0.01, 0.05), (-0.02, 0.04)),
    "v_m_s": ((0.05, 0.0), (0.04, 0.0)),
    "box_x_m": ((0.0, 0.03), (0.001, 0.03)),
    "box_v_m_s": ((0.03, 0.0), (0.03, 0.0)),
    "force_n": ((1.0, 2.0), (-1.5, 0.5)),
}
LOST = 57  # slot 1 lost its 57th packet on the way to the server


def rows() -> list[LogRow]:
    out = []
    for k in range(300):
        for u in (0, 1):
            if u == 1 and k == LOST:
                continue
            g = k * 0.01 + PHASE_S[u]
            vals = {name: lines[u][0] + lines[u][1] * g for name, lines in LINES.items()}
            out.append(LogRow(u, k + 1, T0 + g, g, T0 + g + 0.002, **vals, flags=0))
    return out


def test_rows_are_resampled_onto_one_grid_with_the_trials_target() -> None:
    rec = record_from_rows(rows(), 2, "multisine", 5, SECONDS, {"trial_id": 1})
    # Slot 1 starts at 7 ms, so the first grid time both have reached is 10 ms; slot 0 ends at
    # 2993 ms, so the last is 2990 ms: 299 samples.
    assert rec.t_s[0] == pytest.approx(0.01) and rec.t_s[-1] == pytest.approx(2.99)
    assert len(rec.t_s) == 299 and rec.users == 2
    np.testing.assert_allclose(np.diff(rec.t_s), 0.01, atol=1e-12)
    row_names = dict(zip(SERIES, LINES, strict=True))
    for name in SERIES:
        for u in (0, 1):
            a, b = LINES[row_names[name]][u]
            np.testing.assert_allclose(rec.series[name][:, u], a + b * rec.t_s, atol=1e-12)
    target = trial_trajectory("multisine", 5, SECONDS)
    assert len(rec.target_x_m) == 299 + TARGET_LOOKAHEAD
    expected = [target.position(0.01 + 0.01 * k) for k in range(299 + TARGET_LOOKAHEAD)]
    np.testing.assert_allclose(rec.target_x_m, expected, atol=1e-12)
    assert rec.meta["max_gap_s"] == pytest.approx(0.02)  # the lost packet
    assert rec.meta["t_start_s"] == pytest.approx(0.01) and rec.meta["trial_id"] == 1


def test_users_without_overlapping_packets_are_refused() -> None:
    early = [r for r in rows() if r.slot == 0 and r.game_t_s < 1.0]
    late = [r for r in rows() if r.slot == 1 and r.game_t_s > 2.0]
    with pytest.raises(ValueError, match="overlap"):
        record_from_rows(early + late, 2, "multisine", 5, SECONDS, {})


def make_store(path: Path) -> list[int]:
    store = Store(path)
    try:
        store.add_room("r1", "room", {"users": 2}, None, T0)
        ids = []
        for n, status in ((1, "complete"), (2, "stopped"), (3, "complete")):
            tr = store.start_trial(
                "r1", n, "haptic", 10.0, "ilmp", "30ms", 2, SECONDS, "multisine", 5, T0, []
            )
            store.append_log(tr.id, rows())
            store.finish_trial(tr.id, T0 + 4, status, {}, [{}, {}])
            ids.append(tr.id)
        return ids
    finally:
        store.close()


def test_the_command_writes_a_dataset_train_reads(tmp_path: Path) -> None:
    db = tmp_path / "haptinet.sqlite"
    ids = make_store(db)
    out = tmp_path / "ds"
    assert haptinet_main(["dataset", "--from-records", str(db), "--out", str(out)]) == 0
    manifest = read_manifest(out)
    # By default every complete trial: the stopped one is left out.
    assert [e["trial_id"] for e in manifest["trials"]] == [ids[0], ids[2]]
    assert manifest["recipe"]["trials"] == [ids[0], ids[2]]
    records = load_dataset(out)  # checks every file against the manifest's hash
    assert [r.series["proxy_x_m"].shape for r in records] == [(299, 2)] * 2
    assert records[0].meta["link"] == "30ms" and records[0].meta["predictor"] == "ilmp"
    # The ILMP's training samples come out of it (as ``haptinet train`` builds them).
    x, y = trial_samples(user_spec(), records[0].user(1), records[0].target_x_m)
    assert len(x) == len(y) > 0
    # Chosen trials, by id, in the order given.
    out2 = tmp_path / "ds2"
    argv = ["dataset", "--from-records", str(db), "--trials", f"{ids[1]},{ids[0]}", "--out"]
    assert haptinet_main([*argv, str(out2)]) == 0
    entries = json.loads((out2 / "manifest.json").read_text())["trials"]
    assert [(e["trial_id"], e["status"]) for e in entries] == [
        (ids[1], "stopped"),
        (ids[0], "complete"),
    ]
    with pytest.raises(SystemExit, match="no trial 999"):
        haptinet_main([*argv[:3], "--trials", "999", "--out", str(tmp_path / "ds3")])
