"""Passwords hash with scrypt and a salt, verify in constant time, and never raise on bad input."""

from __future__ import annotations

import base64
import hashlib
import re
from collections.abc import Callable

import pytest

from server.auth import hash_password, new_token, token_hash, verify_password

FAST_N = 2**10  # the default 2**15 takes ~0.1 s per hash; one test below uses it


def test_round_trip_and_wrong_password() -> None:
    stored = hash_password("correct horse", n=FAST_N)
    assert verify_password("correct horse", stored)
    assert not verify_password("correct horsf", stored)
    assert not verify_password("", stored)


def test_default_cost_round_trip() -> None:
    stored = hash_password("battery staple")
    assert stored.startswith("scrypt$32768$8$1$")
    assert verify_password("battery staple", stored)
    assert not verify_password("battery stapler", stored)


def test_format_carries_parameters_and_a_16_byte_salt() -> None:
    scheme, n, r, p, salt, digest = hash_password("correct horse", n=FAST_N, r=4, p=2).split("$")
    assert (scheme, n, r, p) == ("scrypt", "1024", "4", "2")
    assert len(base64.b64decode(salt, validate=True)) == 16
    assert len(base64.b64decode(digest, validate=True)) >= 16


def test_same_password_hashes_differently() -> None:
    a = hash_password("correct horse", n=FAST_N)
    b = hash_password("correct horse", n=FAST_N)
    assert a != b
    assert a.split("$")[4] != b.split("$")[4]  # the salts differ
    assert verify_password("correct horse", a) and verify_password("correct horse", b)


def test_verifies_a_hash_built_independently() -> None:
    # Built here with hashlib directly, so the check does not lean on hash_password.
    salt = bytes(range(16))
    digest = hashlib.scrypt(b"pa55word!", salt=salt, n=16, r=1, p=1, dklen=32)
    stored = "$".join(
        [
            "scrypt",
            "16",
            "1",
            "1",
            base64.b64encode(salt).decode(),
            base64.b64encode(digest).decode(),
        ]
    )
    assert verify_password("pa55word!", stored)
    assert not verify_password("pa55word?", stored)


def _good() -> str:
    return hash_password("correct horse", n=FAST_N)


@pytest.mark.parametrize(
    "mangle",
    [
        lambda s: "",
        lambda s: "scrypt",
        lambda s: s.replace("scrypt", "bcrypt", 1),
        lambda s: s + "$extra",
        lambda s: s.rsplit("$", 1)[0],
        lambda s: s.replace("$1024$", "$1000$", 1),  # n not a power of two
        lambda s: s.replace("$1024$", "$1073741824$", 1),  # n far too large to honour
        lambda s: s.replace("$1024$", "$-1024$", 1),
        lambda s: s.replace("$8$", "$0$", 1),
        lambda s: s.replace("$8$", "$x$", 1),
        lambda s: "$".join([*s.split("$")[:4], "!!!notbase64", s.split("$")[5]]),
        lambda s: "$".join([*s.split("$")[:5], ""]),
        lambda s: "$".join([*s.split("$")[:5], base64.b64encode(b"\0" * 32).decode()]),
    ],
)
def test_malformed_or_tampered_stored_hash_is_false(mangle: Callable[[str], str]) -> None:
    assert verify_password("correct horse", mangle(_good())) is False


def test_non_string_inputs_are_false() -> None:
    stored = _good()
    assert verify_password(None, stored) is False  # type: ignore[arg-type]
    assert verify_password("correct horse", None) is False  # type: ignore[arg-type]


def test_short_and_oversize_passwords_are_refused() -> None:
    with pytest.raises(ValueError, match="at least 8 characters"):
        hash_password("1234567", n=FAST_N)
    with pytest.raises(ValueError, match="at most 1024"):
        hash_password("x" * 1025, n=FAST_N)
    assert verify_password("x" * 1025, _good()) is False
    hash_password("12345678", n=FAST_N)  # exactly 8 is enough


def test_bad_cost_parameters_are_refused() -> None:
    with pytest.raises(ValueError, match="power of two"):
        hash_password("correct horse", n=1000)


def test_token_hash_is_deterministic_sha256_and_not_the_token() -> None:
    token = new_token()
    h = token_hash(token)
    assert h == token_hash(token)
    assert h != token
    assert re.fullmatch(r"[0-9a-f]{64}", h)
    assert token_hash("abc") == "ba7816bf8f01cfea414140de5dae2223b00361a396177a9cb410ff61f20015ad"
    assert token_hash(new_token()) != h


def test_new_tokens_are_url_safe_and_distinct() -> None:
    tokens = {new_token() for _ in range(100)}
    assert len(tokens) == 100
    for token in tokens:
        assert re.fullmatch(r"[A-Za-z0-9_-]{43,}", token)


def test_tokens_never_start_with_a_dash_so_they_paste_into_command_lines() -> None:
    tokens = [new_token() for _ in range(3000)]
    assert not [t for t in tokens if t.startswith("-")]
    assert len(set(tokens)) == len(tokens)
