"""Cluster building blocks (server/cluster) against private redis-server and PostgreSQL.

The services are started by server.cluster.services. Where their binaries or the ``cluster``
extra's Python packages are missing, the tests skip, except under CI=true, where a missing
dependency is a failure (.ci/run installs them).
"""

from __future__ import annotations

import importlib
import os
from typing import NoReturn

import pytest


def missing(what: str) -> NoReturn:
    """Skip for a missing dependency, or fail under CI (where it must have been installed)."""
    if os.environ.get("CI") == "true":
        pytest.fail(f"CI=true and {what}", pytrace=False)
    pytest.skip(what, allow_module_level=True)


def require_modules(*names: str) -> None:
    """At a test module's top: the ``cluster`` extra's packages are importable (else missing)."""
    for name in names:
        try:
            importlib.import_module(name)
        except ImportError as e:
            missing(f"Python package {name!r} is not installed (pip install -e '.[cluster]'): {e}")
