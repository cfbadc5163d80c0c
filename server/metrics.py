"""``GET /metrics``: the server's health in Prometheus' text format, for a clinic's monitoring.

Off unless a token is configured (``haptinet serve --metrics-token-file PATH``, or the
``HAPTINET_METRICS_TOKEN`` environment variable): the scraper sends it as
``Authorization: Bearer <token>``; without the right one the answer is 401, with no token
configured 404. Nothing here names a patient: rooms by id, terminals by slot.

Everything is read from the hub when scraped (a collector, no bookkeeping in the hot path but the
relay's lateness buckets, server.lateness): rooms by state; connections, terminals present and
dropped; the relay's lateness against the emulated due time (a histogram); the referee tick's
lateness (p99 and max over its 10-s window); the records thread's queue depth; room crashes;
per terminal the packets received, reconnects, and what its agent last reported — loop lateness
p50/p99/max, late ticks, link delay, safety flags, motors enabled.
"""

from __future__ import annotations

import hmac
import os
from collections.abc import Iterator
from pathlib import Path
from typing import Final

from aiohttp import web
from prometheus_client import CollectorRegistry, generate_latest
from prometheus_client.core import (
    CounterMetricFamily,
    GaugeMetricFamily,
    HistogramMetricFamily,
    Metric,
)
from prometheus_client.registry import Collector

from server.api_base import fail
from server.hub import Hub
from server.room import Room, RoomState

ENV_TOKEN: Final = "HAPTINET_METRICS_TOKEN"
METRICS_TOKEN: web.AppKey[str] = web.AppKey("metrics_token", str)
REGISTRY: web.AppKey[CollectorRegistry] = web.AppKey("metrics_registry", CollectorRegistry)
CONTENT_TYPE: Final = "text/plain; version=0.0.4; charset=utf-8"


def read_token(path: Path | None) -> str | None:
    """The configured token: the file's first line, else the environment's; None: off.
    Raises ValueError for an empty or too short one (a guessable token guards nothing)."""
    token = path.read_text().strip() if path is not None else os.environ.get(ENV_TOKEN)
    if token is None:
        return None
    if len(token) < 16:
        raise ValueError("the metrics token must be at least 16 characters")
    return token


class HubCollector(Collector):
    """The hub's figures, read at each scrape."""

    def __init__(self, hub: Hub) -> None:
        self.hub = hub

    def collect(self) -> Iterator[Metric]:
        hub = self.hub
        now = hub.now()
        rooms = list(hub.registry.live())
        by_state = GaugeMetricFamily("haptinet_rooms", "Live rooms by state", labels=["state"])
        for state in RoomState:
            by_state.add_metric([state.value], sum(r.state is state for r in rooms))
        yield by_state
        yield GaugeMetricFamily(
            "haptinet_connections", "Open WebSocket connections", value=hub.connection_count()
        )
        terms = GaugeMetricFamily(
            "haptinet_terminals",
            "Terminal slots of live rooms: connected, dropped (gone mid-session, its slot held "
            "open for a reconnect) or empty",
            labels=["state"],
        )
        slots = [s for r in rooms for s in r.slots]
        dropped = sum(1 for s in slots if not s.present and s.dropped_at_s is not None)
        connected = sum(1 for s in slots if s.present)
        terms.add_metric(["connected"], connected)
        terms.add_metric(["dropped"], dropped)
        terms.add_metric(["empty"], len(slots) - connected - dropped)
        yield terms

        late = hub.relay_timers.lateness
        relay = HistogramMetricFamily(
            "haptinet_relay_lateness_seconds",
            "How late the relay handed out packets against their emulated due time: the delay "
            "this server adds to a link",
        )
        relay.add_metric(
            [], [(_le(b), float(n)) for b, n in late.cumulative()], sum_value=late.sum_s
        )
        yield relay
        tick = hub.ticker.stats()
        ticks = GaugeMetricFamily(
            "haptinet_referee_tick_lateness_seconds",
            "Lateness of the 100 Hz referee tick over its last 10 s",
            labels=["quantile"],
        )
        if tick["window"]:
            ticks.add_metric(["0.99"], tick["p99_ms"] / 1e3)
            ticks.add_metric(["1"], tick["max_ms"] / 1e3)
        yield ticks
        yield CounterMetricFamily(
            "haptinet_referee_ticks", "Referee ticks since the start", value=tick["ticks"]
        )
        yield GaugeMetricFamily(
            "haptinet_records_queue_depth",
            "Jobs waiting for the records thread (trial logs, rooms, queries)",
            value=hub.writer.queue_depth,
        )
        yield CounterMetricFamily(
            "haptinet_room_crashes", "Rooms closed by an internal error", value=hub.crash_count()
        )
        yield from self._terminals(rooms, now)

    def _terminals(self, rooms: list[Room], now_s: float) -> Iterator[Metric]:
        labels = ["room", "slot"]
        packets = CounterMetricFamily(
            "haptinet_terminal_packets", "States received from the terminal", labels=labels
        )
        reconnects = CounterMetricFamily(
            "haptinet_terminal_reconnects", "Times the terminal connected again", labels=labels
        )
        loop = GaugeMetricFamily(
            "haptinet_agent_loop_lateness_seconds",
            "The agent's 1 kHz loop lateness over its last report window",
            labels=[*labels, "quantile"],
        )
        late_ticks = GaugeMetricFamily(
            "haptinet_agent_late_ticks",
            "Ticks over 1 ms late in the agent's last report window",
            labels=labels,
        )
        link = GaugeMetricFamily(
            "haptinet_agent_link_delay_seconds",
            "Mean age of partners' packets on arrival at the agent",
            labels=labels,
        )
        flags = GaugeMetricFamily(
            "haptinet_agent_safety_flags",
            "The agent's safety flags (devices.safety.Flag bits; 0: none)",
            labels=labels,
        )
        enabled = GaugeMetricFamily(
            "haptinet_agent_motor_enabled",
            "1 while the terminal's motors are enabled",
            labels=labels,
        )
        age = GaugeMetricFamily(
            "haptinet_agent_report_age_seconds",
            "Seconds since the agent's last report",
            labels=labels,
        )
        for room in rooms:
            for s in room.slots:
                key = [room.id, str(s.index)]
                packets.add_metric(key, s.packets)
                reconnects.add_metric(key, s.reconnects)
                r = s.report
                if not r:
                    continue
                for q, name in (
                    ("0.5", "loop_p50_ms"),
                    ("0.99", "loop_p99_ms"),
                    ("1", "loop_max_ms"),
                ):
                    loop.add_metric([*key, q], r[name] / 1e3)
                late_ticks.add_metric(key, r["late_ticks"])
                if r["link_delay_ms"] is not None:
                    link.add_metric(key, r["link_delay_ms"] / 1e3)
                flags.add_metric(key, r["flags"])
                enabled.add_metric(key, 1.0 if r["enabled"] else 0.0)
                age.add_metric(key, max(0.0, now_s - r["t_s"]))
        yield from (packets, reconnects, loop, late_ticks, link, flags, enabled, age)


def _le(bound: float) -> str:
    return "+Inf" if bound == float("inf") else repr(bound)


def install(app: web.Application, hub: Hub, token: str | None) -> None:
    """Register ``/metrics`` on ``app`` for ``hub`` (404 while ``token`` is None)."""
    if token is not None:
        app[METRICS_TOKEN] = token
        registry = CollectorRegistry()
        registry.register(HubCollector(hub))
        app[REGISTRY] = registry
    app.router.add_get("/metrics", metrics)


async def metrics(request: web.Request) -> web.Response:
    token = request.app.get(METRICS_TOKEN)
    if token is None:
        fail(web.HTTPNotFound, "metrics are off: start the server with --metrics-token-file")
    header = request.headers.get("Authorization", "")
    given = header[7:] if header.startswith("Bearer ") else ""
    if not hmac.compare_digest(given.encode(), token.encode()):
        fail(web.HTTPUnauthorized, "send the metrics token as Authorization: Bearer <token>")
    body = generate_latest(request.app[REGISTRY])
    return web.Response(body=body, headers={"Content-Type": CONTENT_TYPE})
