"""The server tests' event loops: the bad-input and safety tests of the sockets run on asyncio's
own loop and on uvloop, the loop ``haptinet serve`` runs by default (server/cli.py); every other
server test on asyncio's."""

from __future__ import annotations

import asyncio
from collections.abc import Callable, Mapping

import pytest
import uvloop

#: Test modules whose every test runs once per event loop.
BOTH_LOOPS = frozenset({"test_sockets.py"})


def pytest_asyncio_loop_factories(
    config: pytest.Config, item: pytest.Item
) -> Mapping[str, Callable[[], asyncio.AbstractEventLoop]]:
    if item.path.name in BOTH_LOOPS:
        return {"asyncio": asyncio.new_event_loop, "uvloop": uvloop.new_event_loop}
    return {"asyncio": asyncio.new_event_loop}
