"""Typed keys of the aiohttp application's shared state (aiohttp's ``web.AppKey``)."""

from __future__ import annotations

from pathlib import Path

from aiohttp import web

from server.hub import Hub
from server.login_throttle import LoginThrottle
from server.physio_analysis import ReportCache
from server.records import Store

HUB: web.AppKey[Hub] = web.AppKey("hub", Hub)
STORE: web.AppKey[Store] = web.AppKey("store", Store)
DATA_DIR: web.AppKey[Path] = web.AppKey("data_dir", Path)

#: Failed logins per account and address (server.login_throttle); one per server process.
THROTTLE: web.AppKey[LoginThrottle] = web.AppKey("login_throttle", LoginThrottle)

#: The physiological recordings (issue 18): the reports' cache and the upload locks
#: (server.physio_analysis), and the cap on one uploaded file in bytes.
PHYSIO: web.AppKey[ReportCache] = web.AppKey("physio", ReportCache)
PHYSIO_MAX_BYTES: web.AppKey[int] = web.AppKey("physio_max_bytes", int)
