"""Cluster building blocks (server/cluster) against private redis-server and PostgreSQL.

The services are started by tests.server.cluster.services. Their binaries come from
``scripts/system-packages`` and the Python packages from the ``cluster`` extra, both of which
``make test`` installs; a missing one fails the tests with the command that installs it (the
suite never skips what it cannot run).
"""

from __future__ import annotations

import contextlib
import importlib
from collections.abc import Iterator
from typing import TYPE_CHECKING, NoReturn

import pytest

if TYPE_CHECKING:
    from tests.server.cluster.services import PostgresService, RedisService


def missing(what: str) -> NoReturn:
    """A missing dependency fails the test, saying how to install it."""
    pytest.fail(f"{what} (`make test` installs it: scripts/system-packages)", pytrace=False)


def require_modules(*names: str) -> None:
    """At a test module's top: the ``cluster`` extra's packages are importable (else missing)."""
    for name in names:
        try:
            importlib.import_module(name)
        except ImportError as e:
            missing(f"Python package {name!r} is not installed (pip install -e '.[cluster]'): {e}")


@contextlib.contextmanager
def redis_and_postgres() -> Iterator[tuple[RedisService, PostgresService]]:
    """A private Redis and PostgreSQL for one test module (a cluster's two shared services),
    or the run stops with the command that installs what is missing."""
    from tests.server.cluster.services import (
        ServiceUnavailable,
        postgres_service,
        redis_service,
    )

    with contextlib.ExitStack() as stack:
        try:
            r = stack.enter_context(redis_service())
            pg = stack.enter_context(postgres_service())
        except ServiceUnavailable as e:
            missing(str(e))
        yield r, pg
