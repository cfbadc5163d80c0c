"""Behind a TLS reverse proxy (``serve --trusted-proxy``): from the named proxy the client's
address, scheme and host are taken from its headers — the session cookie is ``Secure``, the
links are https/wss, the throttle and the audit see the client — and from anyone else the same
headers change nothing."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import aiohttp
import pytest

from tests.server.harness import PASSWORD, USER, running_server

VIA_PROXY = {
    "X-Forwarded-For": "198.51.100.1, 203.0.113.7",  # a client's claim, then what the proxy saw
    "X-Forwarded-Proto": "https",
    "X-Forwarded-Host": "haptinet.clinic.example",
}


async def _login_and_links(base: str, headers: dict[str, str]) -> tuple[Any, dict[str, Any]]:
    jar = aiohttp.CookieJar(unsafe=True)
    async with aiohttp.ClientSession(base, cookie_jar=jar, headers=headers) as s:
        r = await s.post("/api/login", json={"username": USER, "password": PASSWORD})
        assert r.status == 200
        cookie = r.cookies["haptinet_session"]
        # The cookie is Secure: this client (plain http) would not send it back; send it.
        auth = {"Cookie": f"haptinet_session={cookie.value}"}
        r = await s.post("/api/rooms", json={"users": 1, "condition": "solo"}, headers=auth)
        assert r.status == 201, await r.text()
        room = await r.json()
        links = await (await s.get(f"/api/rooms/{room['room']['id']}/links", headers=auth)).json()
        return cookie, {"create": room["links"], "links": links}


async def _addresses(srv: Any) -> list[str]:
    w = srv.hub.writer
    return [e.address for e in (await w.call(w.store.list_audit, None, None, 100))[::-1]]


@pytest.mark.asyncio
async def test_from_the_trusted_proxy_the_client_s_view_is_taken(tmp_path: Path) -> None:
    async with running_server(tmp_path, trusted_proxies=("127.0.0.1",)) as srv:
        cookie, got = await _login_and_links(srv.base, VIA_PROXY)
        assert cookie["secure"]
        host = "haptinet.clinic.example"
        assert got["create"]["agents"][0].startswith(f"haptinet agent --server wss://{host} ")
        assert got["create"]["terminal_ws"] == f"wss://{host}/ws/terminal"
        assert got["links"]["terminals"][0]["command"].startswith(
            f"haptinet agent --server wss://{host} "
        )
        assert got["links"]["patients"][0]["url"].startswith(f"https://{host}/patient?token=")
        # The rightmost address the proxy did not add itself: the one it saw connect.
        assert await _addresses(srv) == ["203.0.113.7", "203.0.113.7"]

        # The throttle counts per client address, not per proxy.
        async with aiohttp.ClientSession(srv.base) as s:
            for client, tries in (("203.0.113.50", 6), ("203.0.113.51", 1)):
                statuses = []
                for _ in range(tries):
                    r = await s.post(
                        "/api/login",
                        json={"username": USER, "password": "not the password"},
                        headers={"X-Forwarded-For": client},
                    )
                    statuses.append(r.status)
                assert statuses[-1] == (429 if tries == 6 else 401), (client, statuses)


@pytest.mark.asyncio
async def test_the_same_headers_from_an_untrusted_peer_change_nothing(tmp_path: Path) -> None:
    async with running_server(tmp_path) as srv:
        cookie, got = await _login_and_links(srv.base, VIA_PROXY)
        assert not cookie["secure"]
        assert got["create"]["terminal_ws"].startswith("ws://127.0.0.1:")
        assert got["links"]["patients"][0]["url"].startswith("http://127.0.0.1:")
        assert await _addresses(srv) == ["127.0.0.1", "127.0.0.1"]
