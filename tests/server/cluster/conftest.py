"""The private servers the cluster tests use: a PostgreSQL the records tests share
(test_pg_records*.py), one per test package run, and a Redis per test module (a module may stop,
pause or restart its own).

Each is started on first use only, so the redis tests beside them start no PostgreSQL.
"""

from __future__ import annotations

import contextlib
import itertools
from collections.abc import Iterator

import pytest

from tests.server.cluster import missing
from tests.server.cluster.services import (
    PostgresService,
    RedisService,
    ServiceUnavailable,
    postgres_service,
    redis_service,
)

_schemas = itertools.count()


@pytest.fixture(scope="package")
def pg() -> Iterator[PostgresService]:
    with contextlib.ExitStack() as stack:
        try:
            srv = stack.enter_context(postgres_service())
        except ServiceUnavailable as e:
            missing(str(e))
        yield srv


@pytest.fixture(scope="module")
def redis_srv() -> Iterator[RedisService]:
    with contextlib.ExitStack() as stack:
        try:
            srv = stack.enter_context(redis_service())
        except ServiceUnavailable as e:
            missing(str(e))
        yield srv


@pytest.fixture
def schema() -> str:
    """A fresh PostgreSQL schema per test: one server, no shared tables."""
    return f"t{next(_schemas)}"
