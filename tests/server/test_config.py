"""RoomConfig's haptic channel and deadband (docs/design.md §3.3–3.4): defaults, validation that
names the field, and the JSON round trip, including rooms saved before the two settings existed."""

from __future__ import annotations

import orjson
import pytest

from server.config import CHANNELS, ConfigError, RoomConfig


def test_a_room_runs_the_gain_schedule_without_deadband_unless_told_otherwise() -> None:
    cfg = RoomConfig()
    assert (cfg.channel, cfg.deadband) == ("gain", False)
    assert RoomConfig.from_json({}) == cfg
    assert CHANNELS == ("gain", "passivity")


@pytest.mark.parametrize(
    ("data", "message"),
    [
        ({"channel": "magic"}, "channel: expected gain | passivity"),
        ({"channel": "Passivity"}, "channel: expected gain | passivity"),
        ({"channel": ""}, "channel: expected gain | passivity"),
        ({"channel": None}, "channel: expected gain | passivity"),
        ({"channel": ["gain"]}, "channel: expected gain | passivity"),
        ({"deadband": 1}, "deadband: expected true or false"),
        ({"deadband": 0}, "deadband: expected true or false"),
        ({"deadband": "true"}, "deadband: expected true or false"),
        ({"deadband": None}, "deadband: expected true or false"),
    ],
)
def test_a_bad_channel_or_deadband_is_refused_with_the_field_named(
    data: dict[str, object], message: str
) -> None:
    with pytest.raises(ConfigError) as caught:
        RoomConfig.from_json(data)
    assert str(caught.value) == message


def test_the_constructor_checks_them_too() -> None:
    with pytest.raises(ConfigError, match=r"^channel: "):
        RoomConfig(channel="gains")  # type: ignore[arg-type]
    with pytest.raises(ConfigError, match=r"^deadband: "):
        RoomConfig(deadband=1)  # type: ignore[arg-type]


@pytest.mark.parametrize("deadband", [True, False])
@pytest.mark.parametrize("channel", ["passivity", "gain"])
def test_channel_and_deadband_round_trip_through_json(channel: str, deadband: bool) -> None:
    cfg = RoomConfig.from_json(
        {"users": 2, "predictor": "cvmp", "channel": channel, "deadband": deadband}
    )
    assert (cfg.channel, cfg.deadband) == (channel, deadband)
    d = cfg.to_json()
    assert (d["channel"], d["deadband"]) == (channel, deadband)
    again = RoomConfig.from_json(orjson.loads(orjson.dumps(d)))
    assert again == cfg and type(again.deadband) is bool


def test_a_room_saved_before_the_two_settings_loads_with_the_defaults() -> None:
    # A config as the records and the cluster directory hold it for a room created before
    # channel and deadband existed (RoomConfig.to_json of that release: every other field).
    saved = RoomConfig(users=2, predictor="cvmp", latency="100ms", patients=("P01", "")).to_json()
    del saved["channel"], saved["deadband"]
    cfg = RoomConfig.from_json(orjson.loads(orjson.dumps(saved)))
    assert (cfg.users, cfg.predictor, cfg.latency) == (2, "cvmp", "100ms")
    assert (cfg.channel, cfg.deadband) == ("gain", False)
    assert {k: v for k, v in cfg.to_json().items() if k not in ("channel", "deadband")} == saved
