"""The room registry: a live room's join tokens by role and slot, their expiry, and a closed
room forgotten with its tokens; and the hub's tick statistics."""

from __future__ import annotations

from pathlib import Path

import pytest

from server.config import RoomConfig
from server.hub import Hub
from server.records import Store
from server.registry import UPLOAD_GRACE_S, RoomRegistry
from server.ticker import TICK_WINDOW, Ticker


def test_a_room_s_tokens_name_their_role_and_slot_until_they_expire() -> None:
    reg = RoomRegistry()
    config = RoomConfig(users=2, token_ttl_s=600.0)
    room, tokens, records = reg.create(config, now_s=1000.0, wall_s=50_000.0)
    assert len(records) == 5 and len(set(records)) == 5  # 2 terminals, 2 patients, 1 viewer
    seen = [
        (rec.role, rec.slot)
        for tok in (*tokens.terminals, *tokens.patients, tokens.viewer)
        if (rec := reg.lookup(tok, 50_000.0)) is not None and rec.room_id == room.id
    ]
    assert seen == [
        ("terminal", 0),
        ("terminal", 1),
        ("patient", 0),
        ("patient", 1),
        ("viewer", -1),
    ]
    assert reg.lookup(tokens.viewer, 50_600.0) is not None  # valid to the end of its lifetime
    assert reg.lookup(tokens.viewer, 50_600.5) is None
    assert reg.lookup("not-a-token", 50_000.0) is None
    assert reg.join_tokens(room.id) is tokens
    assert reg.token_records(room.id) == records


def test_a_forgotten_room_takes_its_tokens_with_it() -> None:
    reg = RoomRegistry()
    a, ta, _ = reg.create(RoomConfig(users=1), 1000.0, 50_000.0)
    b, tb, _ = reg.create(RoomConfig(users=1), 1000.0, 50_000.0)
    assert [r.id for r in reg.live()] == [a.id, b.id] and reg.is_live(a)
    reg.forget(a.id)
    assert not reg.is_live(a) and reg.get(a.id) is None and reg.join_tokens(a.id) is None
    assert reg.lookup(ta.terminals[0], 50_000.0) is None
    assert reg.lookup(tb.terminals[0], 50_000.0) is not None
    assert list(reg.summaries()) == [b.id]
    assert reg.summaries()[b.id]["state"] == "lobby"


def test_a_closed_room_s_terminal_tokens_upload_for_the_grace_and_no_longer() -> None:
    reg = RoomRegistry()
    config = RoomConfig(users=2, token_ttl_s=3600.0)
    a, ta, _ = reg.create(config, 1000.0, 50_000.0)
    b, tb, _ = reg.create(config, 1000.0, 50_000.0)
    c, tc, _ = reg.create(RoomConfig(users=1, token_ttl_s=60.0), 1000.0, 50_000.0)
    assert reg.lookup_closed_upload(ta.terminals[0], 50_000.0) is None  # live: not this way
    reg.forget(a.id, closed_at_s=50_100.0)
    reg.forget(b.id)  # taken over by another node: no grace here
    reg.forget(c.id, closed_at_s=50_010.0)
    # Only terminals; not another node's room; never past the token's own expiry (60 s).
    assert reg.lookup_closed_upload(tc.terminals[0], 50_060.0) is not None
    assert reg.lookup_closed_upload(tc.terminals[0], 50_060.5) is None
    assert reg.lookup_closed_upload(ta.patients[0], 50_100.0) is None
    assert reg.lookup_closed_upload(ta.viewer, 50_100.0) is None
    assert reg.lookup_closed_upload(tb.terminals[0], 50_100.0) is None
    # Closed: no hello, no status, but an upload, as the same terminal of the same room.
    assert reg.lookup(ta.terminals[1], 50_100.0) is None
    rec = reg.lookup_closed_upload(ta.terminals[1], 50_100.0 + UPLOAD_GRACE_S)
    assert rec is not None and (rec.room_id, rec.role, rec.slot) == (a.id, "terminal", 1)
    # The grace ends, and what ended is dropped.
    assert reg.lookup_closed_upload(ta.terminals[0], 50_100.5 + UPLOAD_GRACE_S) is None
    assert reg.closed_uploads == {}


def test_tick_lateness_is_reported_over_the_window() -> None:
    ticker = Ticker(lambda _k: None)
    assert ticker.stats() == {"ticks": 0, "window": 0, "p99_ms": None, "max_ms": None}
    for i in range(TICK_WINDOW + 10):
        ticker.lateness.append((i % TICK_WINDOW) / 1e6)  # 0 … 999 µs, the oldest pushed out
    ticker.ticks = TICK_WINDOW + 10
    st = ticker.stats()
    assert (st["ticks"], st["window"]) == (TICK_WINDOW + 10, TICK_WINDOW)
    # Sorted lateness 0…999 µs: the 99th percentile is the 990th value, the max the last.
    assert st["p99_ms"] == pytest.approx(0.990) and st["max_ms"] == pytest.approx(0.999)


@pytest.mark.asyncio
async def test_the_status_tick_figures_carry_the_transport_counters(tmp_path: Path) -> None:
    store = Store(tmp_path / "records.sqlite")
    hub = Hub(store)
    try:
        assert "direct_frames" not in hub.tick_stats()  # no tick yet: nothing to tell
        hub.ticker.lateness.append(0.001)
        hub.transport.direct_frames, hub.transport.queued_frames = 7, 2
        st = hub.tick_stats()
        assert list(st) == [
            "ticks",
            "window",
            "p99_ms",
            "max_ms",
            "direct_frames",
            "direct_writes",
            "queued_frames",
            "gc",
        ]
        assert st["gc"] == {"collections": 0, "last_ms": None, "max_ms": None, "last_freed": None}
        assert (st["direct_frames"], st["direct_writes"], st["queued_frames"]) == (7, 0, 2)
    finally:
        await hub.shutdown()
        store.close()
