"""The passivity layer in a room (issue 15): with the paper's gains at 100 and 150 ms one-way,
10 ms jitter and 5 % loss, a perturbed room of relaxed arms settles (with the ILMP: stays
bounded, see below) where the same gains unprotected limit-cycle; and with people in the loop
the books show no port delivering more than it was given beyond a prediction error."""

from __future__ import annotations

import pytest

from devices.headless import TrialConfig, run_trial
from game.latency import LinkProfile
from tests.perturbed_room import perturbed_room

LOSSY = {d: LinkProfile(delay_ms=d, jitter_ms=10.0, loss=0.05) for d in (100.0, 150.0)}


@pytest.mark.parametrize("delay_ms", [100.0, 150.0])
@pytest.mark.parametrize("predictor", ["nmp", "cvmp", "ilmp"])
def test_relaxed_arms_settle_under_the_passivity_layer(predictor: str, delay_ms: float) -> None:
    # With the ILMP a residual stays: its box model predicts partners who follow the target,
    # which relaxed arms do not, and the replica sync (eq. 3, on the gain schedule) acts on that
    # prediction. It stays bounded, well under the perturbation; NMP and CVMP come to rest.
    settled = 0.15 if predictor == "ilmp" else 0.05
    for seed in range(20):
        users = 2 + seed % 2
        early, late, worst = perturbed_room(
            users, predictor, LOSSY[delay_ms], "passivity", seed, seconds=6.0
        )
        assert early > 0.01, seed  # the perturbation did move things
        assert late < settled * early, (seed, early, late)
        assert worst < 1e-6, (seed, worst)


def test_the_same_gains_unprotected_limit_cycle() -> None:
    # What the layer is for: CVMP at the paper's gains and 100 ms, nothing in between.
    early, late, _ = perturbed_room(2, "cvmp", LOSSY[100.0], "none", 0, seconds=6.0)
    assert late > 0.5 * early and late > 1.0  # metres per second, and not dying out


@pytest.mark.parametrize("delay_ms", [100.0, 150.0])
@pytest.mark.parametrize("predictor", ["nmp", "cvmp", "ilmp"])
def test_with_people_in_the_loop_no_port_delivers_more_than_it_was_given(
    predictor: str, delay_ms: float
) -> None:
    # The people put energy in (they are not passive); the observer's books say whether the
    # channel added any of its own: the worst overdraw stays a rounding-sized prediction error.
    link = LinkProfile(delay_ms=delay_ms, jitter_ms=10.0, loss=0.05)
    config = TrialConfig(users=3, predictor=predictor, link=link, seconds=10.0, seed=5,
                         channel="passivity")  # fmt: skip
    p = run_trial(config).metrics["passivity"]
    assert p["delivered_j"] > 1.0  # the partners' terms did act
    assert p["worst_generated_j"] < 0.01 * p["delivered_j"], p
