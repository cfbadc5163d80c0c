"""Checks on what callers hand the records, before any SQL runs.

Each check returns the value as the database should bind it, or raises RecordsError with a
message that names the field and the rule. The database's own constraints are only the backstop.
"""

from __future__ import annotations

import math
import numbers
import re
from collections.abc import Mapping

from server.records.model import FrameRow, LogRow, RecordsError

USERNAME_RE = re.compile(r"[A-Za-z0-9_.-]{1,64}")
USERNAME_RULE = "1–64 characters, each a letter, digit, '_', '.' or '-'"
# At least one digit: a code is a number a clinic hands out, and a run-together name such as
# "JaneDoe" passes every other rule.
PATIENT_CODE_RE = re.compile(r"(?=[^0-9]*[0-9])[A-Za-z0-9][A-Za-z0-9_-]{1,31}")
PATIENT_CODE_RULE = (
    "a pseudonymous code (never a name) of 2–32 characters: letters, digits, '_' or '-', "
    "starting with a letter or digit and holding at least one digit, e.g. P-017"
)
# Refusing anything but a SHA-256 hex digest stops a raw token from being stored by mistake.
TOKEN_HASH_RE = re.compile(r"[0-9a-f]{64}")
MAX_ID_CHARS = 128
MAX_TEXT_CHARS = 4000
MAX_METRIC_NAME_CHARS = 64
# Keys trial_metrics() puts in each user dict itself.
RESERVED_USER_METRICS = frozenset({"slot", "patient"})

# Which LogRow / FrameRow fields are integers; the rest are finite floats.
LOG_INT_FIELDS = frozenset({"slot", "seq", "flags"})
FRAME_INT_FIELDS = frozenset({"caught", "dropped"})
_ROW_TYPES: dict[type, tuple[type, ...]] = {
    LogRow: (int, int, float, float, float, float, float, float, float, float, int),
    FrameRow: (float, float, float, int, int),
}


def as_int(value: object, what: str) -> int:
    if type(value) is int:  # the common case, without the ABC machinery (every row)
        return value
    # bool is an int subclass, but True as a slot number is a bug, not a value.
    if isinstance(value, bool) or not isinstance(value, numbers.Integral):
        raise RecordsError(f"{what} must be an integer, got {value!r}")
    return int(value)


def as_real(value: object, what: str) -> float:
    if type(value) is float and math.isfinite(value):  # the common case, as for as_int
        return value
    if isinstance(value, bool) or not isinstance(value, numbers.Real):
        raise RecordsError(f"{what} must be a number, got {value!r}")
    x = float(value)
    # SQLite stores NaN as NULL, so a NaN would silently become a missing value.
    if not math.isfinite(x):
        raise RecordsError(f"{what} must be finite, got {x!r}")
    return x


def as_flag(value: object, what: str) -> int:
    """A yes/no setting as the records store it: 1 or 0. Only a real bool: 1 or "yes" is a bug."""
    if not isinstance(value, bool):
        raise RecordsError(f"{what} must be true or false, got {value!r}")
    return int(value)


def as_text(value: object, what: str, max_chars: int, *, empty_ok: bool = False) -> str:
    if not isinstance(value, str):
        raise RecordsError(f"{what} must be a string, got {value!r}")
    if not value and not empty_ok:
        raise RecordsError(f"{what} must not be empty")
    if len(value) > max_chars:
        raise RecordsError(f"{what} must be at most {max_chars} characters, got {len(value)}")
    return value


def username(value: object) -> str:
    if not isinstance(value, str) or not USERNAME_RE.fullmatch(value):
        raise RecordsError(f"username {value!r} is not valid: it must be {USERNAME_RULE}")
    return value


def metric_value(value: object, what: str) -> float | None:
    if value is None:
        return None
    if isinstance(value, bool) or not isinstance(value, numbers.Real):
        raise RecordsError(f"{what} must be a number or None, got {value!r}")
    x = float(value)
    # A NaN metric (e.g. effort over a zero baseline) means "not available": store it as NULL,
    # which reads back as None, rather than refusing the whole trial's results.
    return None if math.isnan(x) else x


def patient_code(code: object) -> str:
    if not isinstance(code, str) or not PATIENT_CODE_RE.fullmatch(code):
        raise RecordsError(f"patient code {code!r} is not valid: it must be {PATIENT_CODE_RULE}")
    return code


def token_hash(value: object) -> str:
    if not isinstance(value, str) or not TOKEN_HASH_RE.fullmatch(value):
        raise RecordsError(
            "token_hash must be a lowercase SHA-256 hex digest (server.auth.token_hash); "
            "the records never store a token itself"
        )
    return value


def row_values(
    row: object, kind: type[LogRow] | type[FrameRow], ints: frozenset[str], index: int
) -> tuple[int | float, ...]:
    """Check one LogRow/FrameRow and return its values as plain int/float for binding.

    Converting here (not relying on the driver) accepts numpy scalars, and catches a NaN, which
    SQLite would store as NULL, with a message that says which row and field.
    """
    fields = kind._fields
    if not isinstance(row, tuple) or len(row) != len(fields):
        raise RecordsError(f"row {index} is not a {kind.__name__}: {row!r}")
    # The common case, rows built from validated packets or ticks: exact int/float types and
    # finite floats (x − x is 0.0 for a finite x, NaN for NaN and ±inf). One pass, no messages
    # built; the records thread does this for every referee frame and holds the GIL while it
    # does. (The server's log rows skip it: they come as one block, checked by numpy.)
    types = _ROW_TYPES[kind]
    if all(
        type(v) is int if t is int else (type(v) is float and v - v == 0.0)
        for v, t in zip(row, types, strict=True)
    ):
        return tuple(row)
    return tuple(
        (as_int if name in ints else as_real)(value, f"row {index} {name}")
        for name, value in zip(fields, row, strict=True)
    )


def metric_rows(
    trial_id: int, slot: int, metrics: Mapping[str, float | int | None], what: str
) -> list[tuple[int, int, str, float | None]]:
    if not isinstance(metrics, Mapping):
        raise RecordsError(f"{what}s must be a mapping of name to value, got {metrics!r}")
    rows = []
    for name, value in metrics.items():
        as_text(name, f"{what} name", MAX_METRIC_NAME_CHARS)
        if slot >= 0 and name in RESERVED_USER_METRICS:
            raise RecordsError(f"{what} name {name!r} is reserved")
        rows.append((trial_id, slot, name, metric_value(value, f"{what} {name!r}")))
    return rows
