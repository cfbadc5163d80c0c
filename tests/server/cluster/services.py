"""Private, throw-away redis-server and PostgreSQL instances on loopback.

For the cluster tests and the scale-out end-to-end test (nothing in the production packages
imports it): each context manager starts its own server from the system's binaries on 127.0.0.1
and a free port, with its files in a fresh temp directory, no persistence to speak of, and
removes everything when the block ends. Nothing here touches a system-wide instance or its
files, and only the processes started here are stopped.

PostgreSQL refuses to run as root (``initdb`` and ``postgres`` both exit), and CI runs as root:
then both are run as an unprivileged system user (``postgres`` if it exists, which Debian's
packages create, else ``nobody``) through ``subprocess``'s ``user=``/``group=``, with the temp
directory handed to that user. Clients connect over TCP with trust authentication, which
``pg_hba.conf`` grants on loopback (and the local socket) only.

Only the standard library is used, so the module imports without the ``cluster`` extra.
"""

from __future__ import annotations

import contextlib
import os
import pwd
import shutil
import signal
import socket
import subprocess
import tempfile
import time
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

LOOPBACK = "127.0.0.1"
#: How long a server may take to accept connections before the start counts as failed.
START_TIMEOUT_S = 30.0
#: The superuser that ``initdb`` creates; tests connect as it.
PG_USER = "haptinet"


class ServiceUnavailable(RuntimeError):
    """The binaries for a service are not installed (the tests fail, saying how to install them)."""


class ServiceError(RuntimeError):
    """A service was found but did not start; the message has the tail of its log."""


def free_port() -> int:
    """A TCP port free on loopback right now (the OS picks it; a race with others is possible,
    so the starters below retry on a port that turned out to be taken)."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind((LOOPBACK, 0))
        return int(s.getsockname()[1])


def _log_tail(path: Path, lines: int = 20) -> str:
    try:
        return "\n".join(path.read_text(errors="replace").splitlines()[-lines:])
    except OSError:
        return "(no log)"


def _stop(proc: subprocess.Popen[bytes], first: signal.Signals, timeout_s: float = 15.0) -> None:
    """Stop one process we started: ``first`` (a clean shutdown), then SIGKILL if it hangs."""
    if proc.poll() is not None:
        return
    proc.send_signal(first)
    try:
        proc.wait(timeout=timeout_s)
    except subprocess.TimeoutExpired:
        proc.kill()
        proc.wait(timeout=timeout_s)


# --- redis --------------------------------------------------------------------------------------


def redis_server_binary() -> str | None:
    """The redis-server executable (``HAPTINET_REDIS_SERVER`` or PATH), or None."""
    configured = os.environ.get("HAPTINET_REDIS_SERVER")
    return shutil.which(configured) if configured else shutil.which("redis-server")


@dataclass(frozen=True)
class RedisService:
    host: str
    port: int
    dir: Path

    @property
    def url(self) -> str:
        return f"redis://{self.host}:{self.port}/0"


def _redis_ping(port: int) -> bool:
    try:
        with socket.create_connection((LOOPBACK, port), timeout=0.5) as s:
            s.sendall(b"PING\r\n")
            return s.recv(64).startswith(b"+PONG")
    except OSError:
        return False


@contextlib.contextmanager
def redis_service(port: int | None = None) -> Iterator[RedisService]:
    """A private redis-server on 127.0.0.1 (no RDB snapshots, no AOF), stopped at the end.

    ``port``: listen there (a test restarting Redis under its clients gives the old one's port;
    a port that turns out to be taken fails the start rather than moving elsewhere)."""
    binary = redis_server_binary()
    if binary is None:
        raise ServiceUnavailable(
            "redis-server is not installed (Debian: apt-get install redis-server)"
        )
    tmp = Path(tempfile.mkdtemp(prefix="haptinet-redis-"))
    log = tmp / "redis.log"
    proc: subprocess.Popen[bytes] | None = None
    try:
        for _attempt in range(3 if port is None else 1):
            listen = free_port() if port is None else port
            with log.open("ab") as out:
                proc = subprocess.Popen(
                    [
                        binary,
                        "--bind",
                        LOOPBACK,
                        "--port",
                        str(listen),
                        # No persistence: the directory is throw-away, and snapshots would only
                        # cost time (and write dump.rdb wherever the dir points).
                        "--save",
                        "",
                        "--appendonly",
                        "no",
                        "--dir",
                        str(tmp),
                        "--daemonize",
                        "no",
                        "--protected-mode",
                        "yes",
                    ],
                    stdout=out,
                    stderr=subprocess.STDOUT,
                    stdin=subprocess.DEVNULL,
                    start_new_session=True,  # a Ctrl-C meant for pytest does not race our stop
                )
            deadline = time.monotonic() + START_TIMEOUT_S
            while proc.poll() is None and time.monotonic() < deadline:
                if _redis_ping(listen):
                    break
                time.sleep(0.05)
            if proc.poll() is None and _redis_ping(listen):
                break
            _stop(proc, signal.SIGTERM)
            proc = None
        if proc is None:
            raise ServiceError(f"redis-server did not start:\n{_log_tail(log)}")
        yield RedisService(LOOPBACK, listen, tmp)
    finally:
        if proc is not None:
            _stop(proc, signal.SIGTERM)  # SIGTERM is redis' clean shutdown
        shutil.rmtree(tmp, ignore_errors=True)


# --- postgresql ---------------------------------------------------------------------------------


def postgres_bindir() -> Path | None:
    """The directory with ``initdb`` and ``postgres``: ``HAPTINET_PG_BINDIR``, else the newest
    ``/usr/lib/postgresql/<major>/bin`` (Debian keeps the server binaries off PATH), else PATH."""
    candidates: list[Path] = []
    env = os.environ.get("HAPTINET_PG_BINDIR")
    if env:
        candidates.append(Path(env))
    versions = []
    for d in Path("/usr/lib/postgresql").glob("*/bin"):
        with contextlib.suppress(ValueError):
            versions.append((int(d.parent.name), d))
    candidates += [d for _, d in sorted(versions, reverse=True)]
    found = shutil.which("initdb")
    if found:
        candidates.append(Path(found).resolve().parent)
    for d in candidates:
        if all((d / name).is_file() for name in ("initdb", "postgres", "pg_isready", "createdb")):
            return d
    return None


@dataclass(frozen=True)
class PostgresService:
    host: str
    port: int
    user: str
    dbname: str
    socket_dir: Path
    data_dir: Path

    @property
    def dsn(self) -> str:
        """A libpq connection URI (trust auth on loopback: no password)."""
        return f"postgresql://{self.user}@{self.host}:{self.port}/{self.dbname}"


def _server_user() -> tuple[int, int] | None:
    """(uid, gid) to run PostgreSQL as, or None to run as ourselves (when not root)."""
    if os.geteuid() != 0:
        return None
    for name in ("postgres", "nobody"):
        try:
            pw = pwd.getpwnam(name)
        except KeyError:
            continue
        return pw.pw_uid, pw.pw_gid
    raise ServiceUnavailable(
        "running as root and neither a 'postgres' nor a 'nobody' user exists to run PostgreSQL as "
        "(PostgreSQL refuses to run as root); create one, e.g. useradd --system postgres"
    )


def _chown_tree(path: Path, ids: tuple[int, int] | None) -> None:
    if ids is None:
        return
    uid, gid = ids
    os.chown(path, uid, gid)
    for root, dirs, files in os.walk(path):
        for name in [*dirs, *files]:
            os.chown(os.path.join(root, name), uid, gid)


@contextlib.contextmanager
def postgres_service(dbname: str = "haptinet") -> Iterator[PostgresService]:
    """A private PostgreSQL cluster on 127.0.0.1 with one empty database, removed at the end.

    Durability is switched off (``fsync``, ``full_page_writes``, ``synchronous_commit``): the
    cluster lives for one test run, and this keeps start-up and commits fast.
    """
    bindir = postgres_bindir()
    if bindir is None:
        raise ServiceUnavailable(
            "PostgreSQL server binaries (initdb, postgres) not found; Debian: apt-get install "
            "postgresql, or set HAPTINET_PG_BINDIR"
        )
    ids = _server_user()
    uid, gid = ids if ids is not None else (None, None)
    # [] drops root's supplementary groups, which the server would otherwise keep.
    groups: list[int] | None = [] if ids is not None else None
    tmp = Path(tempfile.mkdtemp(prefix="haptinet-pg-"))
    data = tmp / "data"
    log = tmp / "postgres.log"
    env = {**os.environ, "LC_ALL": "C", "LANG": "C"}
    env.pop("PGDATA", None)
    proc: subprocess.Popen[bytes] | None = None
    try:
        log.touch()
        _chown_tree(tmp, ids)
        done = subprocess.run(
            [
                str(bindir / "initdb"),
                "-D",
                str(data),
                "--username",
                PG_USER,
                # Trust, but pg_hba.conf lists only the local socket and loopback addresses,
                # and the server listens on 127.0.0.1 only.
                "--auth",
                "trust",
                "--encoding",
                "UTF8",
                "--locale",
                "C",
                "--no-sync",
                "--no-instructions",
            ],
            env=env,
            cwd=tmp,  # the server user may not be able to read our working directory
            capture_output=True,
            stdin=subprocess.DEVNULL,
            check=False,
            user=uid,
            group=gid,
            extra_groups=groups,
        )
        if done.returncode != 0:
            raise ServiceError(
                f"initdb failed ({done.returncode}):\n{done.stderr.decode(errors='replace')}"
            )
        port = 0
        for _attempt in range(3):
            port = free_port()
            with log.open("ab") as out:
                proc = subprocess.Popen(
                    [
                        str(bindir / "postgres"),
                        "-D",
                        str(data),
                        "-k",
                        str(tmp),
                        "-h",
                        LOOPBACK,
                        "-p",
                        str(port),
                        "-c",
                        "fsync=off",
                        "-c",
                        "full_page_writes=off",
                        "-c",
                        "synchronous_commit=off",
                        "-c",
                        "max_connections=40",
                        "-c",
                        "shared_buffers=16MB",
                    ],
                    env=env,
                    cwd=tmp,
                    stdout=out,
                    stderr=subprocess.STDOUT,
                    stdin=subprocess.DEVNULL,
                    start_new_session=True,
                    user=uid,
                    group=gid,
                    extra_groups=groups,
                )
            if _wait_postgres(proc, bindir, port, env):
                break
            _stop(proc, signal.SIGINT)
            proc = None
        if proc is None:
            raise ServiceError(f"postgres did not start:\n{_log_tail(log)}")
        made = subprocess.run(
            [str(bindir / "createdb"), "-h", LOOPBACK, "-p", str(port), "-U", PG_USER, dbname],
            env=env,
            capture_output=True,
            stdin=subprocess.DEVNULL,
            check=False,
        )
        if made.returncode != 0:
            raise ServiceError(f"createdb failed:\n{made.stderr.decode(errors='replace')}")
        yield PostgresService(LOOPBACK, port, PG_USER, dbname, tmp, data)
    finally:
        if proc is not None:
            _stop(proc, signal.SIGINT)  # SIGINT is PostgreSQL's "fast" shutdown
        shutil.rmtree(tmp, ignore_errors=True)


def _wait_postgres(
    proc: subprocess.Popen[bytes], bindir: Path, port: int, env: dict[str, str]
) -> bool:
    deadline = time.monotonic() + START_TIMEOUT_S
    while proc.poll() is None and time.monotonic() < deadline:
        ready = subprocess.run(
            [str(bindir / "pg_isready"), "-q", "-h", LOOPBACK, "-p", str(port), "-U", PG_USER],
            env=env,
            stdin=subprocess.DEVNULL,
            capture_output=True,
            check=False,
        )
        if ready.returncode == 0:
            return True
        time.sleep(0.1)
    return False
