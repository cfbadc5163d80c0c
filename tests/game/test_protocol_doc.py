"""docs/protocol.md's table of error codes and the code agree: every code the protocol defines
is in the table with the close code the server sends, and the table's examples hold."""

from __future__ import annotations

import re
import typing
from pathlib import Path

import pytest

from game import protocol as p

DOC = Path(__file__).resolve().parents[2] / "docs" / "protocol.md"


def _error_table() -> dict[str, tuple[int, str]]:
    text = DOC.read_text()
    section = text[text.index("## Errors and closing") :]
    section = section[: section.index("\n## ", 1)] if "\n## " in section[1:] else section
    rows = re.findall(r"^\| `([a-z_]+)` \| (\d+) \| (.+) \|$", section, flags=re.MULTILINE)
    return {code: (int(close), when) for code, close, when in rows}


def test_every_error_code_is_in_the_table_with_its_close_code() -> None:
    table = _error_table()
    assert set(table) == set(typing.get_args(p.ErrorCode))
    assert {code: close for code, (close, _) in table.items()} == dict(p.CLOSE_CODES)


@pytest.mark.parametrize(
    ("frame", "code"),
    [
        # Not JSON: the literals and an overflowing number (the table's `malformed` row).
        (b'{"type":"ping","id":1,"t0":NaN}', "malformed"),
        (b'{"type":"ping","id":1,"t0":Infinity}', "malformed"),
        (b'{"type":"ping","id":1,"t0":1e400}', "malformed"),
        (b"[1, 2]", "malformed"),
        (b'{"id":1}', "malformed"),
        # JSON, but a field out of its range (the `bad_field` row).
        (b'{"type":"ping","id":1,"t0":1e20}', "bad_field"),
        (b'{"type":"ping","id":1}', "bad_field"),
        (b'{"type":"ping","id":1,"t0":0.0,"extra":1}', "bad_field"),
        (b'{"type":"ping","id":"1","t0":0.0}', "bad_field"),
        (b'{"type":"teleport"}', "unknown_type"),
    ],
)
def test_the_tables_rows_are_what_the_decoder_answers(frame: bytes, code: str) -> None:
    with pytest.raises(p.ProtocolError) as err:
        p.decode(frame)
    assert err.value.code == code
    assert code in _error_table()


def test_a_string_over_the_limit_is_a_bad_field() -> None:
    hello = b'{"type":"hello","protocol":1,"token":"%s"}' % (b"t" * (p.MAX_STRING_CHARS + 1))
    with pytest.raises(p.ProtocolError) as err:
        p.decode(hello)
    assert err.value.code == "bad_field"
