"""docs/protocol.md and the code agree: every error code the protocol defines is in the table
with the close code the server sends, the table's examples hold, and each message's row names
its fields, the version-2 ones marked."""

from __future__ import annotations

import dataclasses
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


def _message_rows() -> dict[str, str]:
    text = DOC.read_text()
    section = text[text.index("## Messages") : text.index("## Errors and closing")]
    return dict(re.findall(r"^\| `([a-z_]+)` \| (.+) \|$", section, flags=re.MULTILINE))


@pytest.mark.parametrize("cls", [c for c in p.MESSAGE_TYPES if c is not p.Error])
def test_each_message_row_names_its_fields_and_marks_the_version_2_ones(cls: type) -> None:
    row = _message_rows()[cls.TYPE]
    names = {f.name for f in dataclasses.fields(cls)}
    if cls is p.Partner:  # "slot int + all state fields but e + ts float"
        names = {"slot", "ts", "e"}
    for name in names:
        assert f"`{name}`" in row, (cls.TYPE, name)
    newer = getattr(cls, "SINCE_V2", frozenset())
    if newer:
        v2 = row[row.index("*v2*") :]
        assert all(f"`{name}`" in v2 for name in newer), (cls.TYPE, newer)
    else:
        assert "*v2*" not in row
