"""The server's garbage-collection policy (server.gc_policy, design §6.7): nothing kept per tick
is visible to the collector, a room's finished trials are freed, and the scheduled collections
run on the server's clock."""

from __future__ import annotations

import gc
import weakref
from collections.abc import Iterator
from pathlib import Path

import pymunk
import pytest

from game import protocol as p
from server.config import RoomConfig
from server.gc_policy import Collections
from server.hub import Hub
from server.records import Store
from server.room import Room


@pytest.fixture
def collector_off() -> Iterator[None]:
    """Counts of tracked objects are only meaningful while the collector does not run."""
    was = gc.isenabled()
    gc.collect()
    gc.disable()
    try:
        yield
    finally:
        if was:
            gc.enable()


def _room(seconds: float = 30.0) -> Room:
    room = Room(
        "r1",
        RoomConfig(users=3, countdown_s=0.0, seconds=seconds, rest_s=0.5, predictor="cvmp"),
        now_s=1000.0,
    )
    for i in range(3):
        room.on_join(i, 100 + i, 1000.0)
    return room


def _play(room: Room, t: float, ticks: int, seq: int = 0) -> tuple[float, int]:
    """``ticks`` of 10 ms, each with a state from every terminal (what the load test sends)."""
    for _ in range(ticks):
        t += 0.01
        room.tick(t)
        for i in range(3):
            seq += 1
            room.on_state(i, p.State(seq, t, 0.01, 0.0, 0.01, 0.0, 1.0, 0), t)
        room.outbox.clear()
        room.records.clear()
    return t, seq


def test_a_running_trial_keeps_no_collector_tracked_object_per_tick(collector_off: None) -> None:
    room = _room()
    room.start_trial(1000.0)
    t, seq = _play(room, 1000.0, 100)  # past the first items and allocations
    before = len(gc.get_objects())
    _play(room, t, 1000, seq)
    grown = len(gc.get_objects()) - before
    # 1000 ticks with 3000 states relayed and logged. One object per tick (a tuple per frame,
    # as the referee once kept) would be ≥ 1000; the catch field's falling items (a body and a
    # shape each, a few a second) and the collector's not-yet-untracked tuples are what remains.
    assert room.trial is not None and room.trial.referees[0].frame_count >= 1100
    assert grown < 400, grown


def test_a_rooms_finished_trials_are_freed_by_one_collection(collector_off: None) -> None:
    room = _room(seconds=2.0)
    t, seq = 1000.0, 0

    def trial() -> None:
        nonlocal t, seq
        room.start_trial(t)
        t, seq = _play(room, t, 220, seq)  # 2 s of trial, then its end
        assert room.trial is None

    trial()
    trial()
    gc.collect()
    base = len(gc.get_objects())
    for _ in range(5):
        trial()
    leftover = gc.collect()
    after = len(gc.get_objects())
    # Each trial leaves its pymunk space behind as cyclic garbage (tens of objects), and one
    # collection frees all of it: five more trials keep nothing.
    assert leftover >= 5 * 20, leftover
    assert after - base < 50, (base, after)


def test_scheduled_collections_run_once_a_period_and_free_cycles() -> None:
    c = Collections(period_s=30.0)
    assert not c.run_if_due(100.0)  # the first call starts the schedule
    assert not c.run_if_due(129.9)
    space = pymunk.Space()  # pymunk's spaces are cyclic: only the collector frees them
    space.on_collision(1, 2, begin=lambda *_: None)
    ref = weakref.ref(space)
    del space
    assert ref() is not None
    assert c.run_if_due(130.0)
    assert ref() is None
    stats = c.stats()
    assert stats["collections"] == 1 and stats["last_freed"] > 0
    assert stats["last_ms"] is not None and stats["last_ms"] == stats["max_ms"] >= 0
    assert not c.run_if_due(159.9) and c.run_if_due(160.0) and c.count == 2


@pytest.mark.asyncio
async def test_the_hub_collects_in_the_first_tick_slice_and_reports_it(tmp_path: Path) -> None:
    store = Store(tmp_path / "records.sqlite")
    hub = Hub(store)
    try:
        hub.collections = Collections(period_s=0.0)
        hub._tick(0)  # starts the schedule
        for k in range(1, hub.ticker.slices):
            hub._tick(k)
        assert hub.collections.count == 0  # only slice 0 collects
        hub._tick(0)
        assert hub.collections.count == 1
        hub.ticker.lateness.append(0.001)  # /api/status tells tick figures once there are ticks
        assert hub.tick_stats()["gc"]["collections"] == 1
    finally:
        await hub.shutdown()
        store.close()
