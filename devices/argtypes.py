"""Command-line value types shared by ``haptinet agent``, ``haptinet doctor`` and the CLI root.

Each parses one argument and raises :class:`argparse.ArgumentTypeError` with a sentence naming
the bad value, so argparse prints ``argument --x: must be > 0: '-3'`` rather than a traceback.
"""

from __future__ import annotations

import argparse
import math
import os


def _number(text: str) -> float:
    try:
        return float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not a number: {text!r}") from None


def _integer(text: str, what: str = "an integer") -> int:
    try:
        return int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not {what}: {text!r}") from None


def positive_float(text: str) -> float:
    value = _number(text)
    if not value > 0 or not math.isfinite(value):
        raise argparse.ArgumentTypeError(f"must be > 0: {text!r}")
    return value


def non_negative_float(text: str) -> float:
    value = _number(text)
    if not value >= 0 or not math.isfinite(value):
        raise argparse.ArgumentTypeError(f"must be ≥ 0: {text!r}")
    return value


def positive_int(text: str) -> int:
    value = _integer(text)
    if value < 1:
        raise argparse.ArgumentTypeError(f"must be ≥ 1: {text!r}")
    return value


def spin_us(text: str) -> float:
    """A busy-spin before each 1-ms deadline, in µs: less than the period itself."""
    value = _number(text)
    if not 0.0 <= value < 1000.0:
        raise argparse.ArgumentTypeError(f"must be in [0, 1000) µs: {text!r}")
    return value


def cpu_core(text: str) -> int:
    """A core this process may run on (``os.sched_getaffinity``)."""
    value = _integer(text, "a core number")
    if value < 0:
        raise argparse.ArgumentTypeError(f"must be ≥ 0: {text!r}")
    usable = usable_cpus()
    if usable and value not in usable:
        cores = ", ".join(str(c) for c in sorted(usable))
        raise argparse.ArgumentTypeError(f"core {value} is not usable here (usable: {cores})")
    return value


def usable_cpus() -> set[int]:
    try:
        return set(os.sched_getaffinity(0))
    except (AttributeError, OSError):
        return set()
