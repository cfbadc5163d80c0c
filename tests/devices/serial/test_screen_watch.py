"""The emulator's person watching the patient page: frame handling, sans-IO (no socket)."""

from __future__ import annotations

from typing import Any

import pytest

from devices.people.population import sample_group
from devices.serial.board import BoardConfig, EmulatedBoard
from devices.serial.emulator import build_parser, config_from_args
from devices.serial.screen_watch import EXTRAPOLATE_S, HISTORY, ScreenModel, ScreenTarget


def frame(game_t: float, target: float, replicas: list[float], trial: int = 1) -> dict[str, Any]:
    return {
        "type": "frame",
        "t": 1000.0 + game_t,
        "state": "running",
        "trial": trial,
        "game_t": game_t,
        "seconds": 20.0,
        "target_x": target,
        "replicas": replicas,
    }


def between() -> dict[str, Any]:
    return {"type": "frame", "t": 1030.0, "state": "results", "terminals": []}


def watching(slot: int = 1, rest_m: float = 0.0) -> ScreenModel:
    m = ScreenModel(rest_m=rest_m)
    m.feed(0.0, {"type": "welcome", "role": "patient", "slot": slot, "room": "r", "users": 3})
    return m


def test_before_any_frame_the_person_holds_still_and_sees_the_handle() -> None:
    m = watching(rest_m=0.04)
    target = ScreenTarget(m)
    assert (target.position(5.0), target.velocity(5.0)) == (0.04, 0.0)
    assert m.seen.box(5.0) is None


def test_the_target_and_own_box_are_interpolated_at_game_time_on_the_board_clock() -> None:
    m = watching(slot=1)
    # Board time = game time + 2 s (frames received at once); 30 Hz frames.
    m.feed(2.0, frame(0.0, 0.00, [0.5, 0.10, 0.7]))
    m.feed(2.0 + 1 / 30, frame(1 / 30, 0.03, [0.5, 0.13, 0.7]))
    target = ScreenTarget(m)
    # Halfway between the frames, on the board's clock.
    assert target.position(2.0 + 1 / 60) == pytest.approx(0.015)
    assert target.velocity(2.0 + 1 / 60) == pytest.approx(0.9)
    # Slot 1's replica is the person's box, not the mean or a partner's.
    assert m.seen.box(2.0 + 1 / 60) == pytest.approx(0.115)
    # Before the trial's first frame: as first shown.
    assert target.position(1.0) == pytest.approx(0.0)


def test_past_the_newest_frame_motion_is_extrapolated_then_frozen() -> None:
    m = watching()
    m.feed(1.0, frame(0.0, 0.0, [0.0, 0.0, 0.0]))
    m.feed(1.1, frame(0.1, 0.01, [0.0, 0.02, 0.0]))
    target = ScreenTarget(m)
    assert target.position(1.15) == pytest.approx(0.015)  # 0.1 m/s, 50 ms ahead
    assert target.velocity(1.15) == pytest.approx(0.1)
    assert m.seen.box(1.15) == pytest.approx(0.03)
    # A stream that stalls: the scene freezes EXTRAPOLATE_S after the last frame.
    late = 1.1 + EXTRAPOLATE_S + 5.0
    assert target.position(late) == pytest.approx(0.01 + 0.1 * EXTRAPOLATE_S)
    assert target.velocity(late) == 0.0


def test_the_fastest_frame_sets_the_clock_mapping() -> None:
    m = watching()
    m.feed(10.030, frame(0.0, 0.0, [0.0] * 3))  # this one waited 30 ms on the way
    m.feed(10.101, frame(0.1, 0.1, [0.0] * 3))  # this one only 1 ms
    assert m.seen.lag_s == pytest.approx(10.001)
    # So game time 0.05 is board time 10.051, where the target is halfway.
    assert ScreenTarget(m).position(10.051) == pytest.approx(0.05)


def test_repeated_or_out_of_order_frames_change_nothing() -> None:
    m = watching()
    m.feed(1.0, frame(0.0, 0.0, [0.0] * 3))
    m.feed(1.1, frame(0.1, 0.01, [0.0] * 3))
    before = m.seen
    m.feed(1.2, frame(0.05, 0.5, [0.3] * 3))
    m.feed(1.2, frame(0.1, 0.5, [0.3] * 3))
    assert m.seen is before


def test_between_trials_the_person_holds_where_the_target_was() -> None:
    m = watching()
    m.feed(1.0, frame(19.9, 0.07, [0.0, 0.06, 0.0]))
    m.feed(1.1, frame(20.0, 0.08, [0.0, 0.07, 0.0]))
    m.feed(1.2, between())
    target = ScreenTarget(m)
    assert (target.position(1.3), target.velocity(1.3)) == (0.08, 0.0)
    assert m.seen.box(1.3) is None  # the game is off screen: the person looks at the handle
    # A page that lost its connection: the same.
    m.feed(2.0, frame(0.0, 0.02, [0.0] * 3, trial=2))
    m.lost()
    assert (target.position(2.1), m.seen.box(2.1)) == (0.02, None)


def test_a_new_trial_starts_a_new_history_and_clock_mapping() -> None:
    m = watching()
    m.feed(1.0, frame(5.0, 0.05, [0.0] * 3))
    m.feed(1.1, frame(5.1, 0.06, [0.0] * 3))
    m.feed(30.0, frame(-1.0, -0.02, [0.0] * 3, trial=2))  # the next trial's countdown
    assert m.seen.trial == 2 and m.seen.game_ts == (-1.0,)
    assert m.seen.lag_s == pytest.approx(31.0)
    assert ScreenTarget(m).position(30.5) == pytest.approx(-0.02)


def test_history_is_bounded_and_a_frame_without_this_slot_holds_the_box() -> None:
    m = watching(slot=2)
    for k in range(HISTORY + 10):
        m.feed(1.0 + k / 30, frame(k / 30, 0.001 * k, [0.0, 0.0, 0.002 * k]))
    assert len(m.seen.game_ts) == len(m.seen.targets) == len(m.seen.boxes) == HISTORY
    last = 1.0 + (HISTORY + 9) / 30
    m.feed(last + 1 / 30, frame((HISTORY + 10) / 30, 0.05, [0.0]))  # only slot 0's replica
    assert m.seen.boxes[-1] == m.seen.boxes[-2] == pytest.approx(0.002 * (HISTORY + 9))


def test_malformed_frames_are_not_a_trial() -> None:
    m = watching()
    bad = frame(0.0, 0.0, [0.0] * 3)
    bad["target_x"] = float("nan")
    m.feed(1.0, bad)
    assert m.seen.trial is None
    m.feed(1.0, {**frame(0.0, 0.0, [0.0] * 3), "trial": True})
    assert m.seen.trial is None
    m.feed(1.0, {"type": "event", "kind": "catch"})
    assert (m.frames, m.trial_frames) == (2, 0)
    m.feed(1.1, frame(0.1, 0.0, [0.0] * 3))
    assert (m.frames, m.trial_frames) == (3, 1)


def test_the_board_person_follows_the_screen_target() -> None:
    """An emulated board whose person watches a screen with the target 5 cm away moves the
    handle toward it (the motor off: the arm alone moves the carriage)."""
    m = watching(slot=0)
    args = build_parser().parse_args(["--person", "healthy", "--seed", "4"])
    cfg = config_from_args(args, m)
    assert cfg.person == sample_group(4, size=1, kind="healthy")[0]
    board = EmulatedBoard(cfg)
    still = EmulatedBoard(config_from_args(args))
    for k in range(1, 1501):
        t = k * 0.001
        # The screen shows a target resting 5 cm to +x, and the box where the handle is.
        if k % 33 == 0:
            m.feed(t, frame(t, 0.05, [board.robot.x_m, 0.0, 0.0]))
        board.seen_box_m = m.seen.box(t)
        board.advance(t)
        still.advance(t)
    assert board.robot.x_m > 0.03, board.robot.x_m
    assert abs(still.robot.x_m) < 0.01, still.robot.x_m


def test_watch_options_are_checked() -> None:
    from devices.serial.emulator import main

    for argv in (
        ["--watch", "ws://127.0.0.1:1/ws/view"],
        ["--watch", "ws://127.0.0.1:1/ws/view", "--watch-token", "t"],
        ["--person", "healthy", "--watch", "http://x/ws/view", "--watch-token", "t"],
    ):
        with pytest.raises(SystemExit) as exc:
            main(argv)
        assert exc.value.code == 2, argv
    assert BoardConfig().target is None


def test_how_late_the_frames_came_after_the_fastest_is_summed_over_the_trial() -> None:
    m = watching(slot=1)
    assert m.late_mean_s == 0.0  # no trial frame yet
    # Game time 0, 1/30, 2/30, 3/30 arriving 2.0 s, +0.010, +0.040 and +0.000 after board time
    # game + 2 s: the first and the last travelled fastest.
    for k, late in enumerate((0.0, 0.010, 0.040, 0.0)):
        m.feed(2.0 + k / 30 + late, frame(k / 30, 0.01 * k, [0.5, 0.1, 0.7]))
    assert m.late_max_s == pytest.approx(0.040)
    assert m.late_mean_s == pytest.approx(0.050 / 4)
    # Of the four latenesses 0, 0.010, 0.040, 0: the median is 0.010 (the third smallest of
    # 0, 0, 0.010, 0.040 at index 2), the 0.9 quantile the largest.
    assert m.late_quantile_s(0.5) == pytest.approx(0.010)
    assert m.late_quantile_s(0.9) == pytest.approx(0.040)
    # A frame that came faster than any before resets the clock estimate: it is 0 late, and the
    # ones before are not re-counted.
    m.feed(2.0 + 4 / 30 - 0.005, frame(4 / 30, 0.04, [0.5, 0.1, 0.7]))
    assert m.late_mean_s == pytest.approx(0.050 / 5)
