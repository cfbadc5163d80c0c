"""The benchmark commands write the JSON shapes the issues promise (short runs, not timings)."""

from __future__ import annotations

import io
import json
from contextlib import redirect_stdout
from pathlib import Path

from haptinet.cli import main


def run(*argv: str) -> dict:
    buf = io.StringIO()
    with redirect_stdout(buf):
        assert main(list(argv)) == 0
    return json.loads(buf.getvalue())


def test_consistency_rows_and_file(tmp_path: Path):
    out = run(
        "bench", "consistency", "--json", "--groups", "1", "--seconds", "4",
        "--resistances", "10", "--workers", "1", "--out", str(tmp_path),
    )  # fmt: skip
    assert json.loads((tmp_path / "consistency.json").read_text()) == out
    assert (tmp_path / "consistency.png").stat().st_size > 10_000
    rows = out["rows"]
    assert [(r["resistance_n"], r["users"]) for r in rows] == [(10.0, 1), (10.0, 2), (10.0, 3)]
    for r in rows:
        assert {"mean_force_n", "error_vs_target_pct", "error_vs_solo_pct"} <= set(r)
        # Even a 4-s trial renders the 10-N task within a few per cent.
        assert abs(r["mean_force_n"] - 10.0) < 0.5
    assert rows[0]["error_vs_solo_pct"] == 0.0
    assert rows[0]["trials"] == 3 and rows[1]["trials"] == 3 and rows[2]["trials"] == 1


def test_latency_rows_slopes_and_file(tmp_path: Path):
    out = run(
        "bench", "latency", "--json", "--groups", "1", "--seconds", "5",
        "--delays-ms", "0,30", "--workers", "1", "--out", str(tmp_path), "--no-plot",
        "--predictors", "nmp,cvmp,ilmp", "--extra", "100",
    )  # fmt: skip
    assert json.loads((tmp_path / "latency.json").read_text()) == out
    keys = {
        "predictor", "delay_ms", "position_error_mm", "reversal_overshoot_mm",
        "resultant_force_n", "force_ratio", "score",
    }  # fmt: skip
    assert all(keys <= set(r) for r in out["rows"])
    assert [(r["predictor"], r["delay_ms"]) for r in out["rows"]] == [
        ("nmp", 0.0), ("nmp", 30.0), ("cvmp", 0.0), ("cvmp", 30.0), ("ilmp", 0.0), ("ilmp", 30.0)
    ]  # fmt: skip
    assert [(r["predictor"], r["link"]) for r in out["extra_rows"]] == [
        ("nmp", "100ms"), ("cvmp", "100ms"), ("ilmp", "100ms")
    ]  # fmt: skip
    assert set(out["slope_per_10ms"]) == {"nmp", "cvmp", "ilmp"}
    ilmp = [r for r in out["rows"] if r["predictor"] == "ilmp"]
    assert all(r["guard_saturated_rate"] is not None for r in ilmp)
    zero = [r for r in out["rows"] if r["delay_ms"] == 0.0]
    assert all(r["force_ratio"] == 1.0 for r in zero)
    slopes = out["slope_per_10ms"]
    # Without prediction a 30-ms delay makes people push much harder; CVMP takes most of it away.
    assert slopes["nmp"] > 0.1
    assert slopes["cvmp"] < slopes["nmp"] / 2
    nmp30 = next(r for r in out["rows"] if r["predictor"] == "nmp" and r["delay_ms"] == 30.0)
    cvmp30 = next(r for r in out["rows"] if r["predictor"] == "cvmp" and r["delay_ms"] == 30.0)
    assert cvmp30["position_error_mm"] < nmp30["position_error_mm"]
    assert cvmp30["reversal_overshoot_mm"] > nmp30["reversal_overshoot_mm"] == 0.0


def test_sim_refuses_bad_input_with_a_clear_message(capsys):
    import pytest

    for argv, needle in (
        (["sim", "--predictor", "kalman"], "unknown predictor"),
        (["sim", "--condition", "solo", "--users", "2"], "exactly one user"),
        (["sim", "--loss", "2"], "probability"),
    ):
        with pytest.raises(SystemExit) as exc:
            main(argv)
        assert needle in str(exc.value.code) + capsys.readouterr().err
    with pytest.raises(SystemExit):
        main(["sim", "--link", "delay=abc"])
    assert "bad link profile" in capsys.readouterr().err
    with pytest.raises(SystemExit, match="no such model file"):
        main(["sim", "--predictor", "ilmp", "--model", "/nonexistent/model.npz"])
    with pytest.raises(SystemExit, match="no such model file"):
        main(["bench", "latency", "--model", "/nonexistent/model.npz", "--groups", "1"])


def test_channel_rows_and_file(tmp_path: Path):
    out = run(
        "bench", "channel", "--json", "--groups", "1", "--seconds", "4", "--delays", "0,100",
        "--users", "3", "--predictors", "cvmp", "--workers", "1", "--out", str(tmp_path),
    )  # fmt: skip
    assert json.loads((tmp_path / "channel.json").read_text()) == out
    rows = {(r["channel"], r["delay_ms"], r["deadband"]): r for r in out["rows"]}
    assert set(rows) == {
        (c, d, db) for c, d in (("gain", 0.0), ("gain", 100.0), ("passivity", 100.0))
        for db in (False, True)
    }  # fmt: skip
    assert rows[("gain", 0.0, False)]["force_ratio"] == 1.0
    assert rows[("passivity", 100.0, False)]["worst_generated_j"] is not None
    assert rows[("gain", 100.0, False)]["worst_generated_j"] is None
    assert all(r["packets_per_s"] == 100.0 for k, r in rows.items() if not k[2])
    assert all(r["packets_per_s"] < 100.0 for k, r in rows.items() if k[2])
    assert len(out["trials"]) == 6
