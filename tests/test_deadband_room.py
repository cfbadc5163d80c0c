"""The perceptual deadband in a room (issue 15): fewer state packets, the same task felt."""

from __future__ import annotations

import pytest

from devices.headless import TrialConfig, run_trial
from game.deadband import DeadbandParams
from game.latency import LinkProfile


@pytest.mark.parametrize("seed", [1, 2])
def test_an_ilmp_room_at_30_ms_sends_a_quarter_of_the_states_and_feels_the_same_force(
    seed: int,
) -> None:
    def run(deadband: DeadbandParams | None) -> dict:
        config = TrialConfig(users=3, predictor="ilmp", link=LinkProfile(delay_ms=30.0),
                             seconds=20.0, seed=seed, deadband=deadband)  # fmt: skip
        return run_trial(config).metrics

    off, on = run(None), run(DeadbandParams.for_predictor("ilmp"))
    assert "deadband" not in off
    assert on["deadband"]["packets_per_s"] < 30.0  # of 100 a second
    assert on["deadband"]["packets_per_s"] > 20.0  # at least one per 50 ms, and more in motion
    assert on["resultant_force_n"] == pytest.approx(off["resultant_force_n"], rel=0.05)
    assert on["position_error_mm"] < 1.0  # the copies still follow
