"""Behind a TLS reverse proxy: the client's address, scheme and host from the proxy's headers.

Only a proxy the operator named (``haptinet serve --trusted-proxy 127.0.0.1``) is believed:
from any other peer the headers are ignored, since anyone can send them. From a trusted one the
request is seen as the client made it — ``X-Forwarded-For``'s rightmost address that is not a
trusted proxy (the one the nearest proxy saw; addresses further left are the client's own claim),
``X-Forwarded-Proto`` (``https`` makes the session cookie ``Secure`` and the agents' links
``wss://``), ``X-Forwarded-Host``. The login throttle and the audit log then see the client's
address, not the proxy's (docs/deploy.md).
"""

from __future__ import annotations

import ipaddress
from collections.abc import Awaitable, Callable, Iterable

from aiohttp import web
from aiohttp.typedefs import Middleware

Handler = Callable[[web.Request], Awaitable[web.StreamResponse]]


def _address(text: str) -> str | None:
    try:
        return str(ipaddress.ip_address(text.strip()))
    except ValueError:
        return None


def proxy_middleware(trusted: Iterable[str]) -> Middleware:
    """The middleware for these proxy addresses (IPv4 or IPv6, as the proxy connects)."""
    proxies = frozenset(a for a in (_address(t) for t in trusted) if a is not None)

    @web.middleware
    async def from_proxy(request: web.Request, handler: Handler) -> web.StreamResponse:
        peer = _address(request.remote or "")
        if peer is None or peer not in proxies:
            return await handler(request)
        client = peer
        for hop in reversed(request.headers.get("X-Forwarded-For", "").split(",")):
            addr = _address(hop)
            if addr is None:
                break  # a malformed hop: stop believing the list here
            client = addr
            if addr not in proxies:
                break
        proto = request.headers.get("X-Forwarded-Proto", "").strip().lower()
        host = request.headers.get("X-Forwarded-Host", "").split(",")[0].strip()
        clone = request.clone(
            remote=client,
            scheme=proto if proto in ("http", "https") else request.scheme,
            host=host or request.host,
        )
        return await handler(clone)

    return from_proxy
