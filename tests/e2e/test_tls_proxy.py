"""The deployment guide's TLS proxy, run: deploy/nginx-haptinet.conf with a self-signed
certificate in front of ``haptinet serve --trusted-proxy 127.0.0.1`` (docs/deploy.md).

Over https:// the session cookie is ``Secure`` and the links the server hands out are https://
and wss:// on the proxy's address; a device agent over wss:// refuses the certificate until it is
given it (``--ca-file``: verification is never turned off), then plays a trial through the
proxy; the dashboard in Chromium logs in over https:// and is pushed its rooms over wss://.
Everything listens on loopback; nginx runs as a child of the test, in its temporary directory.
"""

from __future__ import annotations

import os
import shutil
import socket
import ssl
import subprocess
import sys
import time
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

import aiohttp
import pytest

from harness.launch import BENCH_PASSWORD, BENCH_USER, ServerProcess
from tests.e2e.cluster import load_log, wait_exit

ROOT = Path(__file__).resolve().parents[2]
CONF = ROOT / "deploy" / "nginx-haptinet.conf"
NGINX = shutil.which("nginx") or "/usr/sbin/nginx"


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port: int = s.getsockname()[1]
        return port


def self_signed(tmp: Path) -> tuple[Path, Path]:
    """A certificate for localhost and 127.0.0.1, its own authority, and its key."""
    cert, key = tmp / "cert.pem", tmp / "key.pem"
    subprocess.run(
        ["openssl", "req", "-x509", "-newkey", "rsa:2048", "-nodes", "-days", "2",
         "-keyout", str(key), "-out", str(cert), "-subj", "/CN=localhost",
         "-addext", "subjectAltName=DNS:localhost,IP:127.0.0.1"],
        check=True, capture_output=True,
    )  # fmt: skip
    return cert, key


@contextmanager
def nginx(tmp: Path, cert: Path, key: Path, upstream_port: int) -> Iterator[int]:
    """The guide's server block, its placeholders set for this test, in a minimal nginx.conf;
    yields the https port once it accepts connections."""
    if not Path(NGINX).exists():
        pytest.fail("no nginx (make test installs it: scripts/system-packages)")
    port = _free_port()
    site = CONF.read_text()
    for old, new in (
        ("listen 443 ssl;", f"listen 127.0.0.1:{port} ssl;"),
        ("haptinet.clinic.example", "localhost"),
        ("/etc/haptinet/tls/fullchain.pem", str(cert)),
        ("/etc/haptinet/tls/privkey.pem", str(key)),
        ("http://127.0.0.1:8080", f"http://127.0.0.1:{upstream_port}"),
    ):
        assert old in site, f"{CONF.name} no longer has {old!r}: update this test with it"
        site = site.replace(old, new)
    prefix = tmp / "nginx"
    prefix.mkdir()
    (prefix / "site.conf").write_text(site)
    (prefix / "nginx.conf").write_text(
        f"daemon off;\npid {prefix}/nginx.pid;\nerror_log {prefix}/error.log info;\n"
        "worker_processes 1;\nevents { worker_connections 256; }\n"
        f"http {{\n  access_log {prefix}/access.log;\n"
        + "".join(f"  {k}_temp_path {prefix}/{k};\n"
                  for k in ("client_body", "proxy", "fastcgi", "uwsgi", "scgi"))
        + f"  include {prefix}/site.conf;\n}}\n"
    )  # fmt: skip
    proc = subprocess.Popen(
        [NGINX, "-p", str(prefix), "-c", str(prefix / "nginx.conf"), "-e", str(prefix / "err")],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.PIPE,
    )
    try:
        deadline = time.monotonic() + 10.0
        while True:
            try:
                with socket.create_connection(("127.0.0.1", port), timeout=0.5):
                    break
            except OSError:
                if proc.poll() is not None or time.monotonic() > deadline:
                    err = proc.stderr.read().decode() if proc.stderr else ""
                    pytest.fail(f"nginx did not start: {err}{(prefix / 'error.log').read_text()}")
                time.sleep(0.05)
        yield port
    finally:
        proc.terminate()
        try:
            proc.wait(10)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait(5)


def _agent(wss: str, token: str, log_dir: Path, *extra: str) -> subprocess.Popen[bytes]:
    return subprocess.Popen(
        [sys.executable, "-m", "haptinet", "agent", "--server", wss, f"--token={token}",
         "--device", "sim:seed=3,member=0", "--realtime", "off", "--exit-after-trials", "1",
         "--give-up-after", "20", "--log-dir", str(log_dir), *extra],
        stderr=subprocess.PIPE,
        env=dict(os.environ, PYTHONUNBUFFERED="1"),
    )  # fmt: skip


@pytest.mark.asyncio
async def test_through_the_guides_tls_proxy_an_agent_plays_over_wss(tmp_path: Path) -> None:
    cert, key = self_signed(tmp_path)
    srv = ServerProcess(tmp_path / "server", extra_args=["--trusted-proxy", "127.0.0.1"])
    try:
        await srv.wait_ready()
        with nginx(tmp_path, cert, key, srv.port) as port:
            base = f"https://localhost:{port}"
            tls = ssl.create_default_context(cafile=str(cert))
            jar = aiohttp.CookieJar()
            conn = aiohttp.TCPConnector(ssl=tls)
            async with aiohttp.ClientSession(base, cookie_jar=jar, connector=conn) as s:
                r = await s.post(
                    "/api/login", json={"username": BENCH_USER, "password": BENCH_PASSWORD}
                )
                assert r.status == 200, await r.text()
                cookie = r.cookies["haptinet_session"]
                assert cookie["secure"] and cookie["httponly"], cookie.output()
                room_cfg = {"users": 1, "condition": "solo", "seconds": 3.0, "countdown_s": 0.5,
                            "trials": 1, "autostart": True}  # fmt: skip
                r = await s.post("/api/rooms", json=room_cfg)
                assert r.status == 201, await r.text()
                room = await r.json()
                wss = f"wss://localhost:{port}"
                assert room["links"]["terminal_ws"] == f"{wss}/ws/terminal"
                token = room["tokens"]["terminals"][0]
                assert (
                    room["links"]["agents"][0] == f"haptinet agent --server {wss} --token {token}"
                )
                links = await (await s.get(f"/api/rooms/{room['room']['id']}/links")).json()
                assert links["patients"][0]["url"].startswith(f"{base}/patient?token=")

                # Without the certificate: refused, said, motors never on (exit 2 at once).
                untrusting = _agent(wss, token, tmp_path / "untrusting")
                codes = await wait_exit([untrusting], 30.0)
                err = untrusting.stderr.read().decode() if untrusting.stderr else ""
                assert codes == [2], err
                assert "TLS certificate is not trusted" in err and "--ca-file" in err, err
                # With it: the trial is played through the proxy and recorded.
                trusting = _agent(wss, token, tmp_path / "agent", "--ca-file", str(cert))
                codes = await wait_exit([trusting], 60.0)
                err = trusting.stderr.read().decode() if trusting.stderr else ""
                assert codes == [0], err
                trials = await (await s.get(f"/api/rooms/{room['room']['id']}/trials")).json()
                assert [t["status"] for t in trials["trials"]] == ["complete"], (trials, err)
            log = load_log(tmp_path / "agent")
            assert len(log["t_game_s"]) > 2000  # ~3 s of 1 kHz ticks logged
            # All of it went through nginx (its access log), the terminal's socket too.
            access = (tmp_path / "nginx" / "access.log").read_text()
            assert "POST /api/login" in access and "GET /ws/terminal" in access
    finally:
        srv.stop()


def test_the_dashboard_over_https_in_chromium(tmp_path: Path) -> None:
    from playwright.sync_api import sync_playwright

    from tests.web.conftest import CHROMIUM, CHROMIUM_FLAGS

    cert, key = self_signed(tmp_path)
    srv = ServerProcess(tmp_path / "server", extra_args=["--trusted-proxy", "127.0.0.1"])
    try:
        srv.wait_ready_sync()
        with nginx(tmp_path, cert, key, srv.port) as port, sync_playwright() as pw:
            browser = pw.chromium.launch(executable_path=str(CHROMIUM), args=CHROMIUM_FLAGS)
            # The self-signed certificate is not in Chromium's store: this context accepts it,
            # as a clinic's machines accept their own authority.
            context = browser.new_context(ignore_https_errors=True)
            page = context.new_page()
            errors: list[str] = []
            page.on("pageerror", lambda e: errors.append(str(e)))
            page.goto(f"https://localhost:{port}/")
            page.fill("#login-user", BENCH_USER)
            page.fill("#login-pass", BENCH_PASSWORD)
            page.click("#login-button")
            page.wait_for_selector("#home-view:not([hidden])")
            # The push stream is up over wss:// through the proxy (a page that could not open
            # it would say "Live updates paused" and poll).
            page.wait_for_selector("#rooms-feed[data-live=yes]", state="attached", timeout=10_000)
            cookies = {c["name"]: c for c in context.cookies()}
            assert cookies["haptinet_session"]["secure"] is True
            # A room created now is pushed to the page over wss:// (/ws/dashboard).
            result: Any = page.evaluate(
                """async () => {
                    const r = await fetch('/api/rooms', {method: 'POST',
                        headers: {'Content-Type': 'application/json'},
                        body: JSON.stringify({users: 1, condition: 'solo', name: 'over tls'})});
                    return r.status;
                }"""
            )
            assert result == 201
            page.wait_for_selector("text=over tls", timeout=10_000)
            assert page.get_attribute("#rooms-feed", "data-live") == "yes"
            browser.close()
        assert not errors, errors
    finally:
        srv.stop()
