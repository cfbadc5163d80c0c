"""The room's relay on its own: 0-ms links hand frames straight out, delayed links hold them for
their profile's delay, and a frame for a slot that is not connected is dropped."""

from __future__ import annotations

from dataclasses import dataclass

import pytest

from server.config import RoomConfig
from server.relay import RELAY_BATCH_S, Relay


@dataclass
class _Slot:
    key: int | None
    protocol: int = 2


def test_zero_delay_links_hand_frames_straight_to_connected_partners() -> None:
    relay = Relay(RoomConfig(users=3, latency="0ms"))
    slots = [_Slot(10), _Slot(None), _Slot(12)]
    out: list[tuple[int, bytes]] = []
    relay.forward(0, b"from-0", 5.0, slots, out)
    # Slot 1 is away and slot 0 is the sender: only slot 2's connection gets it, at once.
    assert out == [(12, b"from-0")]
    assert relay.next_due() is None  # nothing is ever held, so no relay timer is ever needed


def test_a_delayed_link_holds_a_frame_for_its_delay() -> None:
    relay = Relay(RoomConfig(users=2, latency="30ms"))
    slots = [_Slot(10), _Slot(11)]
    out: list[tuple[int, bytes]] = []
    relay.forward(1, b"from-1", 5.0, slots, out)
    assert out == []
    due = relay.next_due()
    assert due == pytest.approx(5.030)
    relay.poll(5.030 - 3 * RELAY_BATCH_S, slots, out)
    assert out == []  # not yet due, even within a batch
    relay.poll(5.030 - RELAY_BATCH_S / 2, slots, out)
    assert out == [(10, b"from-1")]  # due within the batch: handed out with it
    assert relay.next_due() is None


def test_a_held_frame_for_a_slot_that_went_away_is_dropped() -> None:
    relay = Relay(RoomConfig(users=2, latency="30ms"))
    slots = [_Slot(10), _Slot(11)]
    out: list[tuple[int, bytes]] = []
    relay.forward(1, b"late", 5.0, slots, out)
    slots[0].key = None
    relay.poll(6.0, slots, out)
    assert out == [] and relay.next_due() is None


def test_links_are_seeded_per_room_and_pair() -> None:
    cfg = RoomConfig(users=2, latency="delay=30,jitter=8,loss=0")

    def arrivals(link_seed: int) -> list[float]:
        relay = Relay(cfg, link_seed)
        slots = [_Slot(10), _Slot(11)]
        times = []
        for k in range(20):
            relay.forward(0, b"x", float(k), slots, [])
            due = relay.next_due()
            assert due is not None
            times.append(due - k)
            relay.poll(k + 1.0, slots, [])
        return times

    assert arrivals(1) == arrivals(1)  # the same room seed: the same jitter draws
    assert arrivals(1) != arrivals(2)  # another room: other draws
    assert len(set(arrivals(1))) > 1  # the jitter does vary the delay


@pytest.mark.parametrize("latency", ["0ms", "30ms"])
def test_each_partner_gets_the_encoding_its_connection_speaks(latency: str) -> None:
    relay = Relay(RoomConfig(users=3, latency=latency))
    slots = [_Slot(10), _Slot(11, protocol=1), _Slot(12, protocol=2)]
    out: list[tuple[int, bytes]] = []
    relay.forward(0, b"v2", 5.0, slots, out, frame_v1=b"v1")
    relay.poll(6.0, slots, out)
    assert sorted(out) == [(11, b"v1"), (12, b"v2")]


def test_a_held_frame_is_encoded_for_the_connection_it_reaches() -> None:
    # Slot 1 comes back on a version-1 connection while the frame is in the link.
    relay = Relay(RoomConfig(users=2, latency="30ms"))
    slots = [_Slot(10), _Slot(11)]
    out: list[tuple[int, bytes]] = []
    relay.forward(0, b"v2", 5.0, slots, out, frame_v1=b"v1")
    slots[1] = _Slot(21, protocol=1)
    relay.poll(6.0, slots, out)
    assert out == [(21, b"v1")]
