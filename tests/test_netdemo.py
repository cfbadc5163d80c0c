"""``haptinet demo``'s rooms and lines: fewer agents keep the experiment, lines stay honest."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import pytest

from haptinet import netdemo
from haptinet.capacity import Tally, Window


def test_three_agents_get_the_papers_three_intercity_links() -> None:
    config = netdemo.room_config(3, seconds=20.0, trials=0, seed=1)
    assert config.users == 3 and config.predictor == "ilmp" and config.condition == "haptic"
    assert config.pair_latency == (
        (0, 1, "intercity-ab"),
        (0, 2, "intercity-ac"),
        (1, 2, "intercity-bc"),
    )
    # A 34.5, A–C 40.1, B–C 43.8 ms: each terminal's report is the mean over its two partners.
    assert netdemo.emulated_delays_ms(config) == pytest.approx(
        [(34.5 + 40.1) / 2, (34.5 + 43.8) / 2, (40.1 + 43.8) / 2]
    )


def test_two_agents_keep_the_predictor_and_the_a_b_link() -> None:
    config = netdemo.room_config(2, seconds=10.0, trials=4, seed=7)
    assert config.users == 2 and config.predictor == "ilmp" and config.condition == "haptic"
    assert config.pair_latency == ((0, 1, "intercity-ab"),)
    assert (config.seconds, config.trials, config.seed, config.autostart) == (10.0, 4, 7, True)
    assert netdemo.emulated_delays_ms(config) == pytest.approx([34.5, 34.5])


def _result() -> dict[str, Any]:
    return {
        "trial": 4,
        "status": "complete",
        "room": {"score": 50.0, "caught": 3, "dropped": 3, "tracking_mae_cm": 2.5,
                 "resultant_force_n": 9.0},
        "users": [
            {"applied_force_n": 4.0, "link_delay_ms": 41.0, "loop_p99_ms": 12.0},
            {"applied_force_n": 5.0, "link_delay_ms": None, "loop_p99_ms": 0.4},
        ],
    }  # fmt: skip


def test_the_trial_line_puts_the_late_share_beside_the_lateness() -> None:
    late, fine = Tally(), Tally()
    late.add(Window(150, 12.0, 41.0, 34.5), True)
    late.add(Window(50, 0.8, 40.0, 34.5), False)
    fine.add(Window(0, 0.4, None, 34.5), False)
    line = netdemo._result_line(_result(), [late, fine])
    assert "loop p99 12.00 ms, late  10   0 %" in line  # 200 of 2000 ticks
    assert "behind in 1 window(s): not a valid measurement" in line
    assert "link 41.0   —  ms" in line


def test_a_trial_that_kept_up_claims_nothing_and_unjudged_terminals_show_a_dash() -> None:
    fine = Tally()
    fine.add(Window(3, 0.5, 36.0, 34.5), False)
    line = netdemo._result_line(_result(), [fine, Tally()])
    assert "late   0   — %" in line
    assert "not a valid measurement" not in line


@pytest.mark.parametrize("agents", [1, 4])
def test_an_agent_count_the_demo_cannot_run_is_refused_before_anything_starts(
    agents: int, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    assert netdemo.run_network_demo(port=1, data_dir=tmp_path / "d", agents=agents) == 2
    assert "--agents must be 2 or 3" in capsys.readouterr().err
    assert not (tmp_path / "d").exists()
