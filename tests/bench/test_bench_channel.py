"""``haptinet bench channel``'s design and arithmetic (the trials themselves are headless runs)."""

from __future__ import annotations

import argparse

import pytest

from bench.channel import jobs, run, summarise
from game.deadband import DeadbandParams
from predictors.ilmp import ILMPOptions


def _args(**kw: object) -> argparse.Namespace:
    base = dict(
        seed=1515, groups=2, seconds=5.0, delays="0,100", jitter_ms=10.0, loss=0.05,
        users="3,6", channels="gain,passivity", predictors="cvmp,ilmp", resistance=10.0,
        deadbands="off,on", deadband_k=None, deadband_floor=None, deadband_interval_ms=None,
        ilmp_bridge_ms=None,
    )  # fmt: skip
    base.update(kw)
    return argparse.Namespace(**base)


def test_the_reference_is_the_papers_condition_and_only_long_links_are_lossy() -> None:
    js = jobs(_args())
    # Per room size, group, predictor, deadband: the 0-ms trial (gain, clean) + 2 channels at
    # 100 ms.
    assert len(js) == 2 * 2 * 2 * 2 * (1 + 2)
    assert sum(j.deadband for j in js) == len(js) // 2
    ref = [j for j in js if j.delay_ms == 0.0]
    assert {j.channel for j in ref} == {"gain"}
    assert all(j.jitter_ms == 0.0 and j.loss == 0.0 for j in ref)
    assert all(j.jitter_ms == 10.0 and j.loss == 0.05 for j in js if j.delay_ms > 0)
    assert {len(j.people) for j in js} == {3, 6}
    # The same people face every condition of their group.
    g0 = [j for j in js if j.users == 3 and j.group == 0]
    assert len(g0) == 2 * 2 * 3
    assert len({j.people for j in g0}) == 1


def test_a_sweep_without_0_ms_still_runs_the_reference_and_takes_the_thresholds() -> None:
    js = jobs(_args(delays="30", channels="passivity", deadbands="on", deadband_floor=1e9,
                    ilmp_bridge_ms=150.0))  # fmt: skip
    # Per room size, group and predictor: the 0-ms reference (gain, no deadband) + the cell asked.
    assert len(js) == 2 * 2 * 2 * 2
    ref = [j for j in js if j.delay_ms == 0.0]
    assert len(ref) == len(js) // 2
    assert all(j.channel == "gain" and not j.deadband for j in ref)
    asked = [j for j in js if j.delay_ms == 30.0]
    assert all(j.channel == "passivity" and j.deadband for j in asked)
    # A threshold given replaces the room's for every predictor; the others stay the room's.
    assert {(j.predictor, j.deadband_params) for j in asked} == {
        ("cvmp", DeadbandParams(0.1, 1e9, 0.05)),
        ("ilmp", DeadbandParams(0.25, 1e9, 0.05)),
    }
    # The ILMP's bridge goes to every trial, the reference's too (one predictor, one setting).
    assert {j.ilmp_options for j in js} == {ILMPOptions(bridge_gap_s=0.15)}
    assert {j.ilmp_options for j in jobs(_args())} == {None}  # as shipped
    # Asking for 0 ms as well does not run the reference twice.
    assert len(jobs(_args(delays="0,30", channels="gain", deadbands="off"))) == 2 * 2 * 2 * 2


def test_a_threshold_out_of_range_is_refused_before_any_trial(capsys) -> None:
    assert run(_args(deadband_interval_ms=150.0, json=False, workers=1)) == 2
    assert "max_interval_s must be in (0, 0.1]" in capsys.readouterr().err


def _t(
    group: int, channel: str, delay: float, force: float, max_f: float = 20.0, db: bool = False
) -> dict:
    return {
        "group": group, "users": 3, "channel": channel, "predictor": "cvmp", "delay_ms": delay,
        "deadband": db, "packets_per_s": 30.0 if db else 100.0,
        "resultant_force_n": force, "copy_error_mm": 1.0, "replica_spread_mm": 0.5,
        "max_energy_j": 0.4, "max_rendered_force_n": max_f,
        "worst_generated_j": 0.002 if channel == "passivity" else None,
        "passivity_active": 0.1 if channel == "passivity" else None, "score": 90.0,
    }  # fmt: skip


def test_force_ratios_are_against_the_same_groups_0_ms_trial() -> None:
    trials = [
        _t(0, "gain", 0.0, 10.0), _t(1, "gain", 0.0, 8.0),
        _t(0, "gain", 100.0, 20.0), _t(1, "gain", 100.0, 12.0),
        _t(0, "passivity", 100.0, 11.0), _t(1, "passivity", 100.0, 8.8, max_f=60.0),
        # With the deadband, at 0 ms too: still against the 0-ms trial *without* it.
        _t(0, "gain", 0.0, 9.0, db=True), _t(1, "gain", 0.0, 8.0, db=True),
    ]  # fmt: skip
    rows = {(r["channel"], r["delay_ms"]): r for r in summarise(trials) if not r["deadband"]}
    with_db = [r for r in summarise(trials) if r["deadband"]]
    assert len(with_db) == 1 and with_db[0]["force_ratio"] == pytest.approx((0.9 + 1.0) / 2)
    assert with_db[0]["packets_per_s"] == 30.0 and rows[("gain", 0.0)]["packets_per_s"] == 100.0
    assert rows[("gain", 0.0)]["force_ratio"] == 1.0
    assert rows[("gain", 100.0)]["force_ratio"] == pytest.approx((2.0 + 1.5) / 2)
    assert rows[("passivity", 100.0)]["force_ratio"] == pytest.approx(1.1)
    assert rows[("passivity", 100.0)]["saturated_trials"] == 1
    assert rows[("passivity", 100.0)]["worst_generated_j"] == 0.002
    assert rows[("gain", 100.0)]["worst_generated_j"] is None
