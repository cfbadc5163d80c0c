"""The 3D lab view: meshcat's viewer driven over our own WebSocket (placeholder, being built)."""

from __future__ import annotations

from aiohttp import web


def add_routes(app: web.Application) -> None:
    """Register ``/ws/lab``."""
