"""Cluster building blocks (server/cluster) against private redis-server and PostgreSQL.

The services are started by tests.server.cluster.services. Their binaries come from
``scripts/system-packages`` and the Python packages from the ``cluster`` extra, both of which
``make test`` installs; a missing one fails the tests with the command that installs it (the
suite never skips what it cannot run).
"""

from __future__ import annotations

import importlib
from typing import NoReturn

import pytest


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
