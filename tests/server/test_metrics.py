"""``GET /metrics``: off without a token, 401 without the right one, and with it the server's
figures in Prometheus' text format — rooms, terminals, what an agent reported, the relay's and
the referee's lateness, the records queue."""

from __future__ import annotations

import asyncio
from pathlib import Path

import aiohttp
import pytest
from prometheus_client.parser import text_string_to_metric_families

from game import protocol as p
from server.lateness import Lateness
from server.metrics import ENV_TOKEN, read_token
from tests.server.harness import create_room, hello, running_server, therapist_session

TOKEN = "scrape-me-please-0123456789"


def _samples(text: str) -> dict[tuple[str, tuple[tuple[str, str], ...]], float]:
    return {
        (s.name, tuple(sorted(s.labels.items()))): s.value
        for fam in text_string_to_metric_families(text)
        for s in fam.samples
    }


@pytest.mark.asyncio
async def test_metrics_are_off_without_a_token(tmp_path: Path) -> None:
    async with running_server(tmp_path) as srv, aiohttp.ClientSession(srv.base) as s:
        r = await s.get("/metrics", headers={"Authorization": f"Bearer {TOKEN}"})
        assert r.status == 404


@pytest.mark.asyncio
async def test_a_scrape_shows_rooms_terminals_and_what_the_agent_reported(tmp_path: Path) -> None:
    async with (
        running_server(tmp_path, metrics_token=TOKEN) as srv,
        therapist_session(srv.base) as s,
    ):
        for auth in ({}, {"Authorization": "Bearer wrong-token-wrong-token"}, {"X": TOKEN}):
            assert (await s.get("/metrics", headers=auth)).status == 401
        room = await create_room(s, users=2, condition="haptic")
        rid = room["room"]["id"]
        ws, welcome = await hello(srv.ws_base, room["tokens"]["terminals"][0])
        assert welcome["type"] == "welcome"
        report = p.Report(1.5, 4.0, 9.0, 3, 35.0, 2.0, 0x4, True)
        await ws.send(p.encode(report).decode())
        for _ in range(100):  # until the server has read it
            status = await (await s.get(f"/api/rooms/{rid}")).json()
            if status["terminals"][0]["report"]:
                break
            await asyncio.sleep(0.02)
        r = await s.get("/metrics", headers={"Authorization": f"Bearer {TOKEN}"})
        assert r.status == 200 and r.headers["Content-Type"].startswith("text/plain")
        got = _samples(await r.text())
        await ws.close()
    key = (("room", rid), ("slot", "0"))
    assert got[("haptinet_rooms", (("state", "lobby"),))] == 1
    assert got[("haptinet_rooms", (("state", "ready"),))] == 0
    assert got[("haptinet_terminals", (("state", "connected"),))] == 1
    assert got[("haptinet_terminals", (("state", "empty"),))] == 1
    lat = "haptinet_agent_loop_lateness_seconds"
    assert got[(lat, tuple(sorted((*key, ("quantile", "0.5")))))] == pytest.approx(1.5e-3)
    assert got[(lat, tuple(sorted((*key, ("quantile", "0.99")))))] == pytest.approx(4.0e-3)
    assert got[(lat, tuple(sorted((*key, ("quantile", "1")))))] == pytest.approx(9.0e-3)
    assert got[("haptinet_agent_late_ticks", key)] == 3
    assert got[("haptinet_agent_link_delay_seconds", key)] == pytest.approx(0.035)
    assert got[("haptinet_agent_safety_flags", key)] == 4
    assert got[("haptinet_agent_motor_enabled", key)] == 1
    # Slot 1 never connected: no report, so none of its agent figures.
    assert not any(name.startswith("haptinet_agent_") and ("slot", "1") in labels
                   for name, labels in got)  # fmt: skip
    assert got[("haptinet_records_queue_depth", ())] >= 0
    assert got[("haptinet_referee_ticks_total", ())] > 0
    inf = got[("haptinet_relay_lateness_seconds_bucket", (("le", "+Inf"),))]
    assert inf == got[("haptinet_relay_lateness_seconds_count", ())]


def test_the_relay_lateness_buckets_are_cumulative_with_inf_last() -> None:
    h = Lateness((0.001, 0.01))
    for late in (-0.002, 0.0005, 0.001, 0.004, 0.5):
        h.observe(late)
    assert h.cumulative() == [(0.001, 3), (0.01, 4), (float("inf"), 5)]
    assert h.count == 5 and h.sum_s == pytest.approx(0.0005 + 0.001 + 0.004 + 0.5)
    with pytest.raises(ValueError):
        Lateness((0.01, 0.001))


def test_the_token_comes_from_a_file_or_the_environment_and_must_be_long(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.delenv(ENV_TOKEN, raising=False)
    assert read_token(None) is None
    f = tmp_path / "token"
    f.write_text(TOKEN + "\n")
    assert read_token(f) == TOKEN
    monkeypatch.setenv(ENV_TOKEN, "from-the-environment-1")
    assert read_token(None) == "from-the-environment-1"
    f.write_text("short\n")
    with pytest.raises(ValueError, match="at least 16"):
        read_token(f)
