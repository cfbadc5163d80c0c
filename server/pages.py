"""The browser pages and their static files (``clients/web/``), and meshcat's bundled viewer.

Pages carry no data: everything a page shows comes through the API or ``/ws/view`` with a
credential, so the files themselves are served to anyone.
"""

from __future__ import annotations

from collections.abc import Awaitable, Callable
from pathlib import Path

from aiohttp import web

WEB_DIR = Path(__file__).resolve().parent.parent / "clients" / "web"

#: Every page: no framing by other sites, no sniffing, scripts only from this server.
SECURITY_HEADERS = {
    "X-Frame-Options": "DENY",
    "X-Content-Type-Options": "nosniff",
    "Referrer-Policy": "no-referrer",
    "Content-Security-Policy": (
        "default-src 'self'; img-src 'self' data: blob:; style-src 'self' 'unsafe-inline'; "
        "script-src 'self' 'unsafe-eval'; connect-src 'self' ws: wss:; frame-ancestors 'none'"
    ),
}


Handler = Callable[[web.Request], Awaitable[web.StreamResponse]]


def _file_handler(filename: str) -> Handler:
    async def handler(request: web.Request) -> web.StreamResponse:
        path = WEB_DIR / filename
        if not path.exists():
            raise web.HTTPNotFound(text=f"{filename} is missing from this installation")
        return web.FileResponse(path, headers={**SECURITY_HEADERS, "Cache-Control": "no-cache"})

    return handler


def meshcat_dist() -> Path | None:
    try:
        import meshcat  # type: ignore[import-untyped]
    except ImportError:
        return None
    path = Path(meshcat.viewer_assets_path()) / "dist"
    return path if path.is_dir() else None


def add_routes(app: web.Application) -> None:
    r = app.router
    r.add_get("/", _file_handler("index.html"))
    r.add_get("/patient", _file_handler("patient.html"))
    r.add_get("/lab", _file_handler("lab.html"))
    r.add_static("/static/", WEB_DIR, show_index=False, follow_symlinks=False)
    dist = meshcat_dist()
    if dist is not None:
        r.add_static("/meshcat/", dist, show_index=False, follow_symlinks=False)
