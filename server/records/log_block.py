"""The trial log's binary block (schema v5): how a batch of 100 Hz state packets is stored.

This module is the one definition of the format; the stores, the room that builds blocks and the
tests all go through it. A block is one row of ``trial_log_blocks`` (``n_rows``, ``data``) and
holds the states one flush handed to the records, in the order they were received:

- ``data`` is ``n_rows × 11`` IEEE-754 float64 values, **little-endian**, row-major: row 0's
  eleven fields, then row 1's, and so on (88 bytes a row, no header, no padding);
- the eleven fields are :class:`~server.records.model.LogRow`'s, in its field order: ``slot,
  seq, t_s, game_t_s, rx_s, x_m, v_m_s, box_x_m, box_v_m_s, force_n, flags`` (:data:`FIELDS`);
- the integer fields (``slot``, ``seq``, ``flags``) are stored as float64 too. Every integer of
  magnitude up to 2^53 is exact in a float64 (its 53-bit significand), so they are read back as
  the same Python ints; a block holding an integer field that is not integral or beyond ±2^53 is
  refused (:func:`validate`), as is a NaN or an infinity anywhere.

Why blocks and not one SQL row per state: the server records ~30 000 states a second at 300
terminals, and a row of 12 columns with its index costs SQLite about 2.7 times what the same
values cost as one BLOB per batch, before the Python work of building, checking and binding each
row. The room builds a block as it receives: one :data:`pack_row` appended to a ``bytearray``
per packet (no object kept per row), handed over as bytes at the flush, checked here in a few
numpy passes and written as one row. Readers decode blocks back into the same ``list[LogRow]``
the one-row-per-state table ``trial_log`` gives (kept for records written before version 5), bit
for bit: -0.0 stays -0.0, subnormals stay subnormal.
"""

from __future__ import annotations

import struct
from collections.abc import Iterable, Sequence

import numpy as np
from numpy.typing import NDArray

from server.records.model import LogRow, RecordsError

#: The fields of a row, in the block's column order (LogRow's own order).
FIELDS: tuple[str, ...] = LogRow._fields
WIDTH = len(FIELDS)
#: Bytes per row: WIDTH float64 values.
ROW_BYTES = 8 * WIDTH
#: The integer fields, stored as float64 (exact up to 2^53 in magnitude).
INT_FIELDS: tuple[str, ...] = ("slot", "seq", "flags")
INT_COLUMNS: tuple[int, ...] = tuple(FIELDS.index(name) for name in INT_FIELDS)
_SLOT = FIELDS.index("slot")
#: The largest integer magnitude a block holds: every integer up to it is exact in float64 (and
#: the wire protocol bounds every number by the same 2^53, game.protocol.MAX_ABS_NUMBER).
MAX_INT = 2**53
_DTYPE = np.dtype("<f8")
_INT_MASK = np.zeros(WIDTH, dtype=bool)
_INT_MASK[list(INT_COLUMNS)] = True


#: One row's bytes: ``pack_row(slot, seq, t_s, game_t_s, rx_s, x_m, v_m_s, box_x_m, box_v_m_s,
#: force_n, flags)``, LogRow's fields in its order. Little-endian whatever the machine; an int is
#: converted to the nearest float64, which is itself for any int up to 2^53 in magnitude. The
#: server's per-packet path (server.trial_run.Trial.observe): a struct pack and a bytearray
#: append cost about half of building a LogRow and appending it to a list, where an
#: ``array('d').extend`` of the eleven values (which converts them one by one) costs twice as much.
pack_row = struct.Struct("<" + "d" * WIDTH).pack


def encode(rows: Iterable[Sequence[int | float]]) -> bytes:
    """Rows of plain int/float values (LogRow order, as validation.row_values returns them) as
    a block. An integer field beyond ±2^53 is refused here: it would round to a float64 that
    :func:`validate` cannot tell from an exact one."""
    out = bytearray()
    for i, row in enumerate(rows):
        for k in INT_COLUMNS:
            value = row[k]
            if not -MAX_INT <= value <= MAX_INT:
                raise RecordsError(_beyond(i, k, value))
        try:
            out += pack_row(*row)
        except (struct.error, OverflowError):  # a float field given as an int beyond float64
            raise RecordsError(f"log row {i} has a value beyond float64's range: {row!r}") from None
    return bytes(out)


def as_array(data: bytes | bytearray | memoryview) -> NDArray[np.float64]:
    """A block as a read-only ``(n_rows, 11)`` float64 array (a view of ``data``, no copy)."""
    if len(data) % ROW_BYTES:
        raise RecordsError(
            f"a log block is whole rows of {WIDTH} float64 values ({ROW_BYTES} bytes a row); "
            f"got {len(data)} bytes"
        )
    return np.frombuffer(data, dtype=_DTYPE).reshape(-1, WIDTH)


def row_count(data: bytes | bytearray | memoryview) -> int:
    return int(as_array(data).shape[0])


def validate(data: bytes | bytearray | memoryview, users: int, trial_id: int) -> int:
    """Check a block for trial ``trial_id`` with ``users`` slots; its number of rows.

    Vectorised (a few numpy passes over the whole block, no Python per row). On the first bad
    value, in row order and then field order, raises RecordsError naming the row and the field:
    a NaN or infinity, an integer field that is not integral or beyond ±2^53, a slot outside
    0..users-1. Nothing of a refused block is written.
    """
    a = as_array(data)
    bad = ~np.isfinite(a)
    ints = a[:, _INT_MASK]
    with np.errstate(invalid="ignore"):  # NaN and inf are already in ``bad``
        bad[:, _INT_MASK] |= (ints != np.trunc(ints)) | (np.abs(ints) > MAX_INT)
        slots = a[:, _SLOT]
        bad[:, _SLOT] |= (slots < 0) | (slots >= users)
    if bad.any():
        i, k = divmod(int(np.argmax(bad)), WIDTH)  # the first True, row-major
        raise RecordsError(_explain(i, k, float(a[i, k]), users, trial_id))
    return int(a.shape[0])


def _explain(i: int, k: int, value: float, users: int, trial_id: int) -> str:
    name = FIELDS[k]
    if not np.isfinite(value):
        why = f"log row {i} {name} must be finite, got {value!r}"
    elif k in INT_COLUMNS and value != np.trunc(value):
        why = f"log row {i} {name} must be an integer, got {value!r}"
    elif k in INT_COLUMNS and abs(value) > MAX_INT:
        why = _beyond(i, k, int(value))
    else:
        why = f"log row {i} has slot {int(value)}, but trial {trial_id} has slots 0–{users - 1}"
    return f"{why}; nothing from this batch was written"


def _beyond(i: int, k: int, value: float | int) -> str:
    return (
        f"log row {i} {FIELDS[k]} must be an integer within ±2^53 (exact in a float64), "
        f"got {value!r}"
    )


def decode(data: bytes | bytearray | memoryview) -> list[LogRow]:
    """A block's rows, as LogRows of Python ints and floats (bit for bit what was encoded)."""
    columns = as_array(data).T
    values: list[list[int] | list[float]] = [
        column.astype(np.int64).tolist() if _INT_MASK[k] else column.tolist()
        for k, column in enumerate(columns)
    ]
    return list(map(LogRow, *values))
