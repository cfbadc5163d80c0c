"""Start the server and device agents as separate processes (benchmarks, end-to-end tests),
and log in to such a server as the bench therapist.

Everything binds loopback; every process is bounded in time by its caller.
"""

from __future__ import annotations

import asyncio
import os
import secrets
import socket
import subprocess
import sys
import time
from collections.abc import Sequence
from pathlib import Path
from typing import IO

import aiohttp

from server import auth
from server.app import open_records

BENCH_USER = "bench"
#: The bench login's password: drawn afresh by each process that imports this module and set on
#: the account by every :class:`ServerProcess` it starts, so no password written in the tree
#: opens a data directory a benchmark or test once used. Only the process that started the
#: server knows it, and that is the one that logs in.
BENCH_PASSWORD = secrets.token_urlsafe(18)


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port: int = s.getsockname()[1]
        return port


class ServerProcess:
    """``haptinet serve`` in its own process on a free loopback port, with a bench login
    (:data:`BENCH_USER`, :data:`BENCH_PASSWORD`; also ``.user`` and ``.password``)."""

    def __init__(
        self,
        data_dir: Path,
        records: str | None = None,
        extra_args: Sequence[str] = (),
        port: int | None = None,
    ) -> None:
        """``port``: listen there (a server restarted where its clients knew it); default a
        free one."""
        self.user, self.password = BENCH_USER, BENCH_PASSWORD
        hashed = auth.hash_password(self.password, n=2**12)
        store = open_records(data_dir, records)
        try:
            # A data directory (or shared records) from an earlier run has the account with that
            # run's password: this run's replaces it.
            if store.therapist(self.user) is None:
                store.add_therapist(self.user, hashed, time.time())
            else:
                store.set_password(self.user, hashed)
        finally:
            store.close()
        self.port = port if port is not None else _free_port()
        self.base = f"http://127.0.0.1:{self.port}"
        self.ws_base = f"ws://127.0.0.1:{self.port}"
        self.proc = subprocess.Popen(
            [
                sys.executable,
                "-m",
                "haptinet",
                "serve",
                "--port",
                str(self.port),
                "--data-dir",
                str(data_dir),
                *(["--records", records] if records else []),
                *extra_args,
            ],
            stdout=subprocess.DEVNULL,
        )

    async def wait_ready(self, timeout_s: float = 20.0) -> None:
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            if self.proc.poll() is not None:
                raise RuntimeError("the server process exited at start-up")
            try:
                _r, w = await asyncio.open_connection("127.0.0.1", self.port)
                w.close()
                return
            except OSError:
                await asyncio.sleep(0.1)
        raise RuntimeError("the server did not start listening in time")

    def wait_ready_sync(self, timeout_s: float = 20.0) -> None:
        """:meth:`wait_ready` for code that already runs inside an event loop (Playwright's
        sync API does) or has none."""
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            if self.proc.poll() is not None:
                raise RuntimeError("the server process exited at start-up")
            try:
                with socket.create_connection(("127.0.0.1", self.port), timeout=0.5):
                    return
            except OSError:
                time.sleep(0.1)
        raise RuntimeError("the server did not start listening in time")

    def cpu_s(self) -> float:
        try:
            with open(f"/proc/{self.proc.pid}/stat") as f:
                fields = f.read().rsplit(")", 1)[1].split()
            return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")
        except OSError:
            return float("nan")

    def rss_bytes(self) -> int:
        """The server process's resident memory now (``VmRSS``; 0 once it is gone)."""
        try:
            with open(f"/proc/{self.proc.pid}/status") as f:
                for line in f:
                    if line.startswith("VmRSS:"):
                        return int(line.split()[1]) * 1024
        except OSError:
            pass
        return 0

    def stop(self) -> None:
        if self.proc.poll() is None:
            self.proc.terminate()
            try:
                self.proc.wait(10)
            except subprocess.TimeoutExpired:
                self.proc.kill()


async def bench_session(base: str) -> aiohttp.ClientSession:
    """An HTTP session on ``base`` (a :class:`ServerProcess`'s ``.base``) logged in as
    :data:`BENCH_USER`; the caller closes it. Raises ``RuntimeError`` with the server's answer
    when the login is refused."""
    # The session cookie is set for 127.0.0.1, an IP address: aiohttp's default jar drops those.
    s = aiohttp.ClientSession(base, cookie_jar=aiohttp.CookieJar(unsafe=True))
    r = await s.post("/api/login", json={"username": BENCH_USER, "password": BENCH_PASSWORD})
    if r.status != 200:
        await s.close()
        raise RuntimeError(f"bench login failed: {await r.text()}")
    return s


def start_agent(
    ws_base: str,
    token: str,
    device: str = "sim",
    log_dir: Path | None = None,
    spin_us: int = 0,
    exit_after_trials: int | None = None,
    quiet: bool = True,
    stderr: int | IO[bytes] | None = subprocess.DEVNULL,
    cpu: int | None = None,
    more_servers: Sequence[str] = (),
    extra_args: Sequence[str] = (),
) -> subprocess.Popen[bytes]:
    """``haptinet agent`` as a child process (``cpu``: pin its loop to that core;
    ``more_servers``: the other nodes of a cluster, tried in turn after ``ws_base``;
    ``extra_args``: more of its options, e.g. ``--physio``)."""
    cmd = [
        sys.executable,
        "-m",
        "haptinet",
        "agent",
        "--server",
        ws_base,
        *(arg for url in more_servers for arg in ("--server", url)),
        f"--token={token}",
        "--device",
        device,
        "--spin-us",
        str(spin_us),
    ]
    if log_dir is not None:
        cmd += ["--log-dir", str(log_dir)]
    if exit_after_trials is not None:
        cmd += ["--exit-after-trials", str(exit_after_trials)]
    if quiet:
        cmd.append("--quiet")
    if cpu is not None:
        cmd += ["--cpu", str(cpu)]
    cmd += list(extra_args)
    return subprocess.Popen(cmd, stderr=stderr, env=dict(os.environ, PYTHONUNBUFFERED="1"))
