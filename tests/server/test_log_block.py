"""The trial log's binary block (server.records.log_block): its bytes, its round trip and its
checks, without a database (the stores' side is in tests/server/test_records.py)."""

from __future__ import annotations

import math
import struct
import sys

import pytest
from hypothesis import given
from hypothesis import strategies as st

from server.records import LogRow, RecordsError
from server.records import log_block as lb

LIMIT = 2**53
_ints = st.integers(-LIMIT, LIMIT)
# Every finite float64, subnormals and -0.0 included (hypothesis draws the extremes often).
_floats = st.floats(allow_nan=False, allow_infinity=False, allow_subnormal=True)
_rows = st.builds(LogRow, _ints, _ints, *[_floats] * 8, _ints)


def _bits(rows: list[LogRow]) -> list[tuple[object, ...]]:
    """Each value with its type, floats by their bytes: equal only if bit for bit."""
    return [
        tuple((type(x), struct.pack("<d", x) if type(x) is float else x) for x in row)
        for row in rows
    ]


def _row(k: int = 0, **changes: float) -> LogRow:
    row = LogRow(
        k % 3, k, 1e9 + k / 100, k / 100, 1e9 + k / 100 + 0.03, 0.1, -0.2, 0.3, 0.0, 1.5, 1
    )
    return row._replace(**changes)


@given(st.lists(_rows, max_size=40))
def test_rows_round_trip_bit_for_bit(rows: list[LogRow]) -> None:
    block = lb.encode(rows)
    assert len(block) == 88 * len(rows) == lb.ROW_BYTES * lb.row_count(block)
    assert _bits(lb.decode(block)) == _bits(rows)


def test_extreme_values_round_trip_and_read_back_as_python_ints_and_floats() -> None:
    tiny = 5e-324  # the smallest subnormal
    rows = [
        LogRow(0, LIMIT, sys.float_info.max, -sys.float_info.max, -0.0, tiny, -tiny, 2.2e-308,
               sys.float_info.min, 1 / 3, 0),
        LogRow(2, -LIMIT, 0.0, -0.0, math.pi, -math.e, 1e300, -1e-300, 0.1, 0.2, LIMIT - 1),
    ]  # fmt: skip
    back = lb.decode(lb.encode(rows))
    assert _bits(back) == _bits(rows)
    assert [type(x) for x in back[0]] == [int, int, *[float] * 8, int]
    assert math.copysign(1.0, back[0].rx_s) == -1.0 and back[0].x_m == tiny


def test_the_bytes_are_little_endian_float64_in_log_row_field_order() -> None:
    row = LogRow(2, 7, 1.5, 2.5, 3.5, 4.5, 5.5, 6.5, 7.5, 8.5, 9)
    assert lb.encode([row, row._replace(seq=8)]) == struct.pack("<22d", *row, *row._replace(seq=8))
    assert LogRow._fields == lb.FIELDS and lb.INT_COLUMNS == (0, 1, 10)


def test_a_packed_row_takes_ints_exactly_and_is_a_block_of_one_row() -> None:
    # The room packs each state as it comes, ints as the protocol decoded them.
    packed = lb.pack_row(2, LIMIT, 1.5, 2.5, 3.5, 4.5, 5.5, 6.5, 7.5, 8.5, LIMIT - 1)
    (row,) = lb.decode(packed)
    assert (row.seq, row.flags) == (LIMIT, LIMIT - 1) and type(row.seq) is int
    assert packed == lb.encode([row])


def test_an_int_that_float64_would_round_is_refused_when_encoding() -> None:
    # 2^53 + 1 rounds to 2^53 as a float64: validate could not tell, so encode refuses it.
    with pytest.raises(RecordsError, match=r"log row 1 seq must be an integer within ±2\^53"):
        lb.encode([_row(0), _row(1, seq=LIMIT + 1)])
    with pytest.raises(RecordsError, match=r"log row 0 flags .* got -9007199254740993"):
        lb.encode([_row(0, flags=-LIMIT - 1)])
    with pytest.raises(RecordsError, match="log row 0 has a value beyond float64's range"):
        lb.encode([_row(0, t_s=10**400)])


def _block(rows: list[LogRow]) -> bytes:
    """Rows as raw float64, past encode's checks: what a buggy or hostile writer could send."""
    return struct.pack(f"<{11 * len(rows)}d", *(float(x) for row in rows for x in row))


@pytest.mark.parametrize(
    ("bad", "message"),
    [
        ({"x_m": math.nan}, "log row 3 x_m must be finite, got nan"),
        ({"force_n": -math.inf}, "log row 3 force_n must be finite, got -inf"),
        ({"seq": math.inf}, "log row 3 seq must be finite, got inf"),
        ({"seq": 3.5}, "log row 3 seq must be an integer, got 3.5"),
        ({"flags": 1e-300}, "log row 3 flags must be an integer, got 1e-300"),
        ({"slot": 0.5}, "log row 3 slot must be an integer, got 0.5"),
        ({"seq": 2.0**54}, r"log row 3 seq .* within ±2\^53 .*, got 18014398509481984"),
        ({"slot": 3}, "log row 3 has slot 3, but trial 7 has slots 0–2"),
        ({"slot": -1}, "log row 3 has slot -1, but trial 7 has slots 0–2"),
    ],
)
def test_a_bad_value_is_refused_naming_its_row_and_field(
    bad: dict[str, float], message: str
) -> None:
    rows = [_row(k) for k in range(6)]
    rows[3] = rows[3]._replace(**bad)
    with pytest.raises(RecordsError, match=message + "; nothing from this batch was written"):
        lb.validate(_block(rows), 3, 7)


def test_the_first_bad_value_in_row_then_field_order_is_the_one_named() -> None:
    rows = [_row(k) for k in range(6)]
    rows[4] = rows[4]._replace(slot=9, x_m=math.nan)
    rows[5] = rows[5]._replace(t_s=math.nan)
    with pytest.raises(RecordsError, match="log row 4 has slot 9"):
        lb.validate(_block(rows), 3, 7)
    rows[2] = rows[2]._replace(flags=0.25)
    with pytest.raises(RecordsError, match="log row 2 flags must be an integer"):
        lb.validate(_block(rows), 3, 7)


def test_a_good_block_passes_with_its_row_count_and_the_integer_bounds_are_inclusive() -> None:
    rows = [_row(k) for k in range(4)]
    rows[1] = rows[1]._replace(seq=LIMIT, flags=-LIMIT)
    assert lb.validate(_block(rows), 3, 7) == 4
    assert lb.validate(b"", 1, 7) == 0
    assert lb.validate(_block([_row(0)]), 1, 7) == 1  # one user: slot 0 only


def test_a_block_that_is_not_whole_rows_is_refused() -> None:
    with pytest.raises(RecordsError, match=r"88 bytes a row.*got 95 bytes"):
        lb.validate(_block([_row(0)]) + b"1234567", 3, 7)
    with pytest.raises(RecordsError, match="got 8 bytes"):
        lb.decode(b"\x00" * 8)
