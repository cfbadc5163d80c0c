"""A patient's trend over sessions (``server.api_records.session_trend``): per room, oldest first,
the means of the patient's own metrics over that session's complete trials."""

from __future__ import annotations

from typing import Any

import pytest

from server.api_records import TREND_METRICS, session_trend


def _trial(room: str, started: float, status: str, user: dict[str, Any], **room_m: Any) -> Any:
    return {
        "room_id": room,
        "started_s": started,
        "status": status,
        "metrics": {"room": room_m, "user": user},
    }


def test_session_means_over_complete_trials_with_nulls_left_out() -> None:
    old = {"score": 40.0, "applied_force_n": 2.0, "sparc": None, "ldlj": None}  # recorded pre-v4
    trials = [
        _trial("monday", 100.0, "complete", old, tracking_mae_cm=3.0),
        _trial("monday", 130.0, "complete", {"score": 60.0, "sparc": -2.0}, tracking_mae_cm=2.0),
        _trial("monday", 160.0, "stopped", {"score": 0.0, "sparc": -9.0}),  # not complete
        _trial("thursday", 400.0, "complete", {"sparc": -1.5, "ldlj": -4.0}, score=80.0),
        _trial("friday", 900.0, "aborted", {}),
    ]
    monday, thursday, friday = session_trend(trials)
    assert [s["room_id"] for s in (monday, thursday, friday)] == ["monday", "thursday", "friday"]
    assert (monday["trials"], monday["complete_trials"], monday["started_s"]) == (3, 2, 100.0)
    assert monday["score"] == pytest.approx(50.0)  # (40 + 60) / 2; the stopped 0 is left out
    assert monday["tracking_mae_cm"] == pytest.approx(2.5)  # the room's, no user value
    assert monday["applied_force_n"] == pytest.approx(2.0)
    assert monday["sparc"] == pytest.approx(-2.0)  # the pre-v4 NULL is not a zero
    assert monday["ldlj"] is None and monday["path_length_ratio"] is None
    assert thursday["score"] == pytest.approx(80.0)  # the room's score when the user has none
    assert (thursday["sparc"], thursday["ldlj"]) == (pytest.approx(-1.5), pytest.approx(-4.0))
    assert friday["complete_trials"] == 0
    assert all(friday[k] is None for k in TREND_METRICS)
