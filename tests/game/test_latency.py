"""The link emulator: exact constant delay, ordered jitter, loss, profile parsing."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from game.latency import PROFILES, Link, LinkProfile, parse_profile


def _run_ticks(link: Link[int], n_packets: int, send_every: int = 10) -> dict[int, int]:
    """Send packet k on tick k·send_every, deliver on every 1 ms tick: {packet: delivery tick}."""
    delivered: dict[int, int] = {}
    last_tick = n_packets * send_every + 2000
    for tick in range(last_tick):
        t = tick * 0.001
        if tick % send_every == 0 and tick // send_every < n_packets:
            link.send(t, tick // send_every)
        for k in link.deliver(t):
            assert k not in delivered  # each item once
            delivered[k] = tick
    return delivered


@pytest.mark.parametrize("delay_ms", [0, 10, 30, 50, 100])
def test_constant_delay_is_exact_on_the_tick_grid(delay_ms: int) -> None:
    link: Link[int] = Link(PROFILES[f"{delay_ms}ms"], seed=0)
    got = _run_ticks(link, 500)
    assert len(got) == 500
    assert {tick - 10 * k for k, tick in got.items()} == {delay_ms}
    assert link.sent == link.delivered == 500 and link.lost == 0


def test_fractional_delay_arrives_on_the_next_tick() -> None:
    link: Link[int] = Link(LinkProfile(delay_ms=34.5), seed=0)
    got = _run_ticks(link, 100)
    assert {tick - 10 * k for k, tick in got.items()} == {35}


def test_nothing_is_delivered_early() -> None:
    link: Link[str] = Link(LinkProfile(delay_ms=20.0), seed=0)
    link.send(1.0, "x")
    assert link.deliver(1.0195) == []
    assert link.in_flight == 1
    assert link.deliver(1.020) == ["x"]
    assert link.deliver(5.0) == []


@pytest.mark.parametrize("jitter_ms", [1.0, 2.0, 3.0])
def test_jitter_keeps_order_and_has_the_given_sd(jitter_ms: float) -> None:
    n = 10_000
    link: Link[int] = Link(LinkProfile(delay_ms=40.0, jitter_ms=jitter_ms), seed=1)
    sends = np.arange(n) * 0.01
    for k, t in enumerate(sends):
        link.send(float(t), k)
    delays_ms = (np.array(link.arrival_times()) - sends) * 1e3
    assert np.all(delays_ms >= 0.0)
    assert np.std(delays_ms) == pytest.approx(jitter_ms, rel=0.2)
    assert np.mean(delays_ms) == pytest.approx(40.0, abs=0.2)
    out = link.deliver(1e9)
    assert out == list(range(n))  # in send order


def test_reorder_flag_lets_packets_overtake() -> None:
    def order(reorder: bool) -> list[int]:
        link: Link[int] = Link(LinkProfile(delay_ms=30, jitter_ms=10, reorder=reorder), seed=2)
        for k in range(2000):
            link.send(k * 0.01, k)
        return link.deliver(1e9)

    assert order(False) == list(range(2000))
    shuffled = order(True)
    assert sorted(shuffled) == list(range(2000)) and shuffled != list(range(2000))


def test_total_delay_is_never_negative() -> None:
    link: Link[int] = Link(LinkProfile(delay_ms=1.0, jitter_ms=5.0, reorder=True), seed=3)
    got: list[tuple[int, int]] = []
    for tick in range(51_000):
        if tick % 10 == 0 and tick < 50_000:
            link.send(tick * 0.001, tick // 10)
        got += [(tick, k) for k in link.deliver(tick * 0.001)]
    assert len(got) == 5000
    assert all(tick >= 10 * k for tick, k in got)  # never before it was sent
    # Near-zero delays do occur: the draw is truncated at zero, not shifted away from it.
    assert min(tick - 10 * k for tick, k in got) <= 1


@pytest.mark.parametrize("loss", [0.0, 0.02, 0.1, 0.5, 1.0])
def test_loss_rate(loss: float) -> None:
    n = 10_000
    link: Link[int] = Link(LinkProfile(delay_ms=10.0, loss=loss), seed=4)
    for k in range(n):
        link.send(k * 0.01, k)
    delivered = link.deliver(1e9)
    assert link.sent == n
    assert link.lost + link.delivered == n == link.lost + len(delivered)
    sd = np.sqrt(loss * (1 - loss) / n)
    assert link.lost / n == pytest.approx(loss, abs=4 * sd + 1e-12)
    assert delivered == sorted(delivered)


def test_seeded_determinism() -> None:
    profile = parse_profile("delay=30,jitter=3,loss=0.05")

    def arrivals(seed: int) -> list[float]:
        link: Link[int] = Link(profile, seed=seed)
        for k in range(1000):
            link.send(k * 0.01, k)
        return link.arrival_times()

    assert arrivals(5) == arrivals(5)
    assert arrivals(5) != arrivals(6)


def test_intercity_profiles_have_the_papers_means() -> None:
    for name, mean_ms in (("intercity-ab", 34.5), ("intercity-ac", 40.1), ("intercity-bc", 43.8)):
        profile = PROFILES[name]
        assert profile.delay_ms == mean_ms and profile.name == name
        assert 1.0 <= profile.jitter_ms <= 5.0 and not profile.reorder
        link: Link[int] = Link(profile, seed=0)
        for k in range(10_000):
            link.send(k * 0.01, k)
        delays_ms = (np.array(link.arrival_times()) - np.arange(10_000) * 0.01) * 1e3
        assert np.mean(delays_ms) == pytest.approx(mean_ms, abs=0.2)


@pytest.mark.parametrize(
    ("text", "expected"),
    [
        ("30", LinkProfile(delay_ms=30.0, name="30ms")),
        ("30ms", PROFILES["30ms"]),
        (" 12.5 ms ", LinkProfile(delay_ms=12.5, name="12.5ms")),
        ("0", PROFILES["0ms"]),
        ("intercity-ab", PROFILES["intercity-ab"]),
        ("delay=30,jitter=2,loss=0.01", LinkProfile(30.0, 2.0, 0.01)),
        ("delay=30ms, jitter=2ms, reorder=true, name=lab", LinkProfile(30, 2, 0, True, "lab")),
    ],
)
def test_parse_profile(text: str, expected: LinkProfile) -> None:
    assert parse_profile(text) == expected


@pytest.mark.parametrize(
    "profile",
    [*PROFILES.values(), LinkProfile(12.25, 1.5, 0.003, True, "my link"), LinkProfile(0.1)],
)
def test_parse_profile_round_trips(profile: LinkProfile) -> None:
    assert parse_profile(profile.to_text()) == profile
    if profile.name in PROFILES:
        assert parse_profile(profile.name) == profile


@pytest.mark.parametrize(
    "text",
    [
        "-5",
        "abc",
        "loss=2",
        "",
        "   ",
        "30s",
        "delay=x",
        "delay=nan",
        "delay=inf",
        "jitter=-1",
        "loss=-0.1",
        "delay=30,delay=40",
        "reorder=maybe",
        "colour=blue",
        "delay=30,,loss=0.1",
        "=3",
    ],
)
def test_parse_profile_rejects_junk(text: str) -> None:
    with pytest.raises(ValueError, match="link profile"):
        parse_profile(text)


def test_profile_validates_on_construction() -> None:
    with pytest.raises(ValueError):
        LinkProfile(delay_ms=-1.0)
    with pytest.raises(ValueError):
        LinkProfile(loss=1.5)
    with pytest.raises(ValueError):
        LinkProfile(name="a,b")


@settings(max_examples=40, deadline=None)
@given(
    delay_ms=st.floats(0.0, 120.0),
    jitter_ms=st.floats(0.0, 20.0),
    loss=st.floats(0.0, 0.5),
    gaps_ms=st.lists(st.integers(0, 30), min_size=1, max_size=60),
    seed=st.integers(0, 2**32 - 1),
)
def test_in_order_link_delivers_each_kept_item_once_in_order(
    delay_ms: float, jitter_ms: float, loss: float, gaps_ms: list[int], seed: int
) -> None:
    link: Link[int] = Link(LinkProfile(delay_ms, jitter_ms, loss), seed=seed)
    tick, out = 0, []
    for k, gap in enumerate(gaps_ms):
        for _ in range(gap):  # deliver on every tick in between sends
            out += link.deliver(tick * 0.001)
            tick += 1
        link.send(tick * 0.001, k)
    for _ in range(1000):
        out += link.deliver(tick * 0.001)
        tick += 1
    assert out == sorted(set(out))
    assert len(out) == link.delivered == link.sent - link.lost
