"""The aiohttp application: the factory, startup/shutdown, and ``haptinet serve``.

>>> app = make_app(Path(":memory:"))  # doctest: +SKIP
"""

from __future__ import annotations

import asyncio
import logging
import signal
from collections.abc import AsyncIterator, Sequence
from pathlib import Path
from typing import TYPE_CHECKING

from aiohttp import web

from server import api, api_physio, lab_view, metrics, pages, sockets
from server.audit import audit_middleware
from server.hub import Hub
from server.keys import DATA_DIR, HUB, PHYSIO, PHYSIO_MAX_BYTES, STORE, THROTTLE
from server.login_throttle import LoginThrottle
from server.physio_analysis import ReportCache
from server.physio_files import DEFAULT_MAX_BYTES
from server.proxy import proxy_middleware
from server.records import Store
from server.request_log import request_id_middleware

if TYPE_CHECKING:
    from server.cluster.node import ClusterConfig

log = logging.getLogger("haptinet.server")

DEFAULT_HOST = "127.0.0.1"
DEFAULT_PORT = 8080
DB_NAME = "haptinet.sqlite"


def open_store(data_dir: Path) -> Store:
    data_dir.mkdir(parents=True, exist_ok=True)
    return Store(data_dir / DB_NAME)


def open_records(data_dir: Path, records: str | None = None) -> Store:
    """SQLite under ``data_dir`` by default; a ``postgresql://…`` DSN for a cluster's shared
    records (the PostgreSQL driver is imported only then)."""
    if records and records.startswith(("postgresql://", "postgres://")):
        from server.cluster.pg_records import PgStore

        return PgStore(records)
    return open_store(data_dir)


def make_app(
    data_dir: Path,
    store: Store | None = None,
    cluster: ClusterConfig | None = None,
    records: str | None = None,
    metrics_token: str | None = None,
    trusted_proxies: Sequence[str] = (),
    physio_max_bytes: int = DEFAULT_MAX_BYTES,
) -> web.Application:
    """The whole server as an aiohttp application (tests run it on an ephemeral port).

    ``physio_max_bytes`` caps one uploaded physiological recording (``POST
    /api/terminal/physio``: 413 beyond).

    With ``cluster`` the server is one node of several: rooms are listed and join tokens
    resolved through Redis (``server.cluster``), and ``records`` is usually a shared PostgreSQL.
    """
    # The proxy's view first (the client's address and scheme), then the audit that records it.
    # The request's id outermost, so that every line logged about the request names it.
    middlewares = [request_id_middleware, proxy_middleware(trusted_proxies), audit_middleware]
    app = web.Application(client_max_size=api.MAX_BODY_BYTES, middlewares=middlewares)
    app[DATA_DIR] = data_dir
    st = store if store is not None else open_records(data_dir, records)
    app[STORE] = st
    hub = Hub(st)
    app[HUB] = hub
    app[THROTTLE] = LoginThrottle()
    app[PHYSIO] = ReportCache()
    app[PHYSIO_MAX_BYTES] = physio_max_bytes
    api.add_routes(app)
    api_physio.add_routes(app)
    metrics.install(app, hub, metrics_token)
    app.router.add_get("/ws/terminal", sockets.terminal_socket)
    app.router.add_get("/ws/view", sockets.view_socket)
    pages.add_routes(app)
    lab_view.add_routes(app)

    async def lifecycle(app: web.Application) -> AsyncIterator[None]:
        if cluster is None:
            # A lone server's records are its own: the rooms it had open are reopened before it
            # listens. (In a cluster, a dead node's rooms are adopted by a live node instead.)
            await hub.reopen_rooms()
        hub.start()
        node = None
        if cluster is not None:
            from server.cluster.node import ClusterNode

            node = ClusterNode(cluster)
            # The dashboards hear the directory's events, so not live until subscribed.
            hub.dashboards.node_id = cluster.node_id
            hub.dashboards.live = False
            await node.start(
                hub.dashboards.publish, hub.dashboards.set_live, hub.adopt_room, hub.release_room
            )
            hub.cluster = node
        yield
        await hub.shutdown()
        if node is not None:
            await node.stop()
        st.close()

    app.cleanup_ctx.append(lifecycle)
    return app


async def serve(
    data_dir: Path,
    host: str = DEFAULT_HOST,
    port: int = DEFAULT_PORT,
    ready: asyncio.Event | None = None,
    cluster: ClusterConfig | None = None,
    records: str | None = None,
    metrics_token: str | None = None,
    trusted_proxies: Sequence[str] = (),
) -> None:
    """Run until SIGINT/SIGTERM; on the way out every terminal gets STOP, then a closed socket."""
    app = make_app(
        data_dir,
        cluster=cluster,
        records=records,
        metrics_token=metrics_token,
        trusted_proxies=trusted_proxies,
    )
    runner = web.AppRunner(app, handle_signals=False, shutdown_timeout=2.0)
    await runner.setup()
    site = web.TCPSite(runner, host, port)
    await site.start()
    log.info("HaptiNet server on http://%s:%d (data in %s)", host, port, data_dir)
    stop = asyncio.Event()
    loop = asyncio.get_running_loop()
    for sig in (signal.SIGINT, signal.SIGTERM):
        loop.add_signal_handler(sig, stop.set)
    if ready is not None:
        ready.set()
    try:
        await stop.wait()
    finally:
        await runner.cleanup()
