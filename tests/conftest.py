"""How `make test` runs the suite: in two passes, so that it takes minutes, not a quarter hour.

Most of the suite's wall time is tests that wait on real time — trials that run for their
seconds, servers and agents that start, browsers that draw — so two of them can share the
machine's two cores with little lost. But the tests whose servers, agents, emulators and real-time
loops are in their own processes measure those loops (in ticks and messages, and they hold with a
CPU hog per core; docs/design.md §9): beside a second such test, or a browser, the loops starve
and their figures leave the headless band. So:

1. ``pytest -n 2 --dist loadgroup -m "not live"``: the browser tests one at a time on one
   pytest-xdist worker (group ``web``), every other module whole (its module-scoped fixtures
   built once) on whichever worker is free;
2. ``pytest -m live``: the tests marked ``live`` below, one at a time with nothing beside them,
   as they always ran.

By hand, ``pytest`` alone runs everything one at a time, as before; the marks change nothing.
"""

from __future__ import annotations

from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent

#: Test files (or directories, ending in "/") whose tests are ``live``.
LIVE = (
    "tests/e2e/",
    "tests/server/cluster/",
    "tests/devices/test_doctor.py",
    "tests/devices/agent/test_agent_process.py",
    "tests/devices/agent/test_realtime.py",
    "tests/devices/agent/test_physio_link.py",
    "tests/devices/serial/test_driver.py",
    "tests/devices/serial/test_driver_in_loop.py",
    "tests/devices/serial/test_device_cli.py",
    "tests/devices/serial/test_emulator.py",
    "tests/bench/test_soak.py",
    "tests/bench/test_loadtest.py",
    "tests/bench/test_bench_loop.py",
    "tests/bench/test_bench_device.py",
    "tests/physio/test_capture.py",
    "tests/physio/test_emulate.py",
)


def is_live(rel: str) -> bool:
    """Whether the test file at ``rel`` (its path from the repository's root) is ``live``."""
    return any(rel == p or (p.endswith("/") and rel.startswith(p)) for p in LIVE)


def pytest_configure(config: pytest.Config) -> None:
    config.addinivalue_line(
        "markers", "live: runs its own server, agents or real-time loops (tests/conftest.py)"
    )


@pytest.hookimpl(tryfirst=True)  # before ``-m`` deselects by these marks
def pytest_collection_modifyitems(config: pytest.Config, items: list[pytest.Item]) -> None:
    for item in items:
        rel = item.path.resolve().relative_to(ROOT).as_posix()
        if is_live(rel):
            item.add_marker(pytest.mark.live)
        else:
            group = "web" if rel.startswith("tests/web/") else rel
            item.add_marker(pytest.mark.xdist_group(group))
