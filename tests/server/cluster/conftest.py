"""The private PostgreSQL the records tests share (test_pg_records*.py), one per test package run.

Started on first use only, so the redis tests beside them start no PostgreSQL.
"""

from __future__ import annotations

import contextlib
import itertools
from collections.abc import Iterator

import pytest

from tests.server.cluster import missing
from tests.server.cluster.services import PostgresService, ServiceUnavailable, postgres_service

_schemas = itertools.count()


@pytest.fixture(scope="package")
def pg() -> Iterator[PostgresService]:
    with contextlib.ExitStack() as stack:
        try:
            srv = stack.enter_context(postgres_service())
        except ServiceUnavailable as e:
            missing(str(e))
        yield srv


@pytest.fixture
def schema() -> str:
    """A fresh PostgreSQL schema per test: one server, no shared tables."""
    return f"t{next(_schemas)}"
