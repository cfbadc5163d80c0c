"""Therapist passwords and unguessable tokens (stdlib only).

Passwords are stored as ``scrypt$<n>$<r>$<p>$<salt b64>$<hash b64>``: the cost parameters travel
with each hash, so raising the default later does not lock out anyone hashed under the old one.
Room join tokens and login session tokens are random; the records store only their SHA-256, so a
leaked database file does not let anyone into a room or a therapist's session.
"""

from __future__ import annotations

import base64
import binascii
import hashlib
import hmac
import secrets

MIN_PASSWORD_CHARS = 8
# An upper bound keeps a hostile login form from making us hash megabytes per attempt.
MAX_PASSWORD_CHARS = 1024

_SCHEME = "scrypt"
_SALT_BYTES = 16
_HASH_BYTES = 32
# Bounds on parameters read back from a stored hash: a corrupted or planted record must not make
# verify_password allocate gigabytes or spin for minutes.
_MAX_N = 2**20
_MAX_R = 32
_MAX_P = 16
# hashlib.scrypt takes maxmem as a C int.
_INT_MAX = 2**31 - 1


def _maxmem(n: int, r: int, p: int) -> int:
    """Memory ceiling for one scrypt call: OpenSSL needs 128·r·(n + p + 2) bytes; allow double."""
    return min(2 * 128 * r * (n + p + 2), _INT_MAX)


def _check_params(n: int, r: int, p: int) -> None:
    if n < 2 or n & (n - 1) or n > _MAX_N:
        raise ValueError(f"scrypt n must be a power of two between 2 and {_MAX_N}, got {n}")
    if not 1 <= r <= _MAX_R:
        raise ValueError(f"scrypt r must be between 1 and {_MAX_R}, got {r}")
    if not 1 <= p <= _MAX_P:
        raise ValueError(f"scrypt p must be between 1 and {_MAX_P}, got {p}")


def _scrypt(password: str, salt: bytes, n: int, r: int, p: int, dklen: int) -> bytes:
    return hashlib.scrypt(
        password.encode("utf-8"), salt=salt, n=n, r=r, p=p, maxmem=_maxmem(n, r, p), dklen=dklen
    )


def _b64(data: bytes) -> str:
    return base64.b64encode(data).decode("ascii")


def hash_password(password: str, *, n: int = 2**15, r: int = 8, p: int = 1) -> str:
    """Hash ``password`` with scrypt and a fresh 16-byte salt, for storing in the records.

    Raises ValueError for a password shorter than 8 or longer than 1024 characters, or for
    scrypt parameters out of range.
    """
    if not isinstance(password, str):
        raise TypeError("password must be a string")
    if len(password) < MIN_PASSWORD_CHARS:
        raise ValueError(f"password must be at least {MIN_PASSWORD_CHARS} characters")
    if len(password) > MAX_PASSWORD_CHARS:
        raise ValueError(f"password must be at most {MAX_PASSWORD_CHARS} characters")
    _check_params(n, r, p)
    salt = secrets.token_bytes(_SALT_BYTES)
    digest = _scrypt(password, salt, n, r, p, _HASH_BYTES)
    return f"{_SCHEME}${n}${r}${p}${_b64(salt)}${_b64(digest)}"


def _parse_int(text: str) -> int:
    # int() alone would accept " 8", "+8" and "8_0"; a stored hash we wrote has plain digits only.
    if not text.isascii() or not text.isdigit():
        raise ValueError(f"not a plain decimal: {text!r}")
    return int(text)


def verify_password(password: str, stored: str) -> bool:
    """True if ``password`` matches ``stored`` (from hash_password); False for anything else.

    Never raises: a malformed or unsupported ``stored`` is simply not a match, so a damaged
    record cannot turn a login attempt into a server error.
    """
    if not isinstance(password, str) or not isinstance(stored, str):
        return False
    # No minimum here: if the policy is raised later, older, shorter passwords must still verify.
    if len(password) > MAX_PASSWORD_CHARS:
        return False
    parts = stored.split("$")
    if len(parts) != 6 or parts[0] != _SCHEME:
        return False
    try:
        n, r, p = (_parse_int(part) for part in parts[1:4])
        _check_params(n, r, p)
        salt = base64.b64decode(parts[4], validate=True)
        expected = base64.b64decode(parts[5], validate=True)
        # Our hashes are 32 bytes; the bound stops a planted record asking for a huge output.
        if not salt or not 16 <= len(expected) <= 128:
            return False
        actual = _scrypt(password, salt, n, r, p, len(expected))
    except (ValueError, binascii.Error, MemoryError, OverflowError):
        return False
    return hmac.compare_digest(actual, expected)


def new_token() -> str:
    """A fresh unguessable token (256 random bits, URL-safe) for a room join or a login session.

    Never starts with "-": a token is pasted into command lines (``--token …``), where a leading
    dash would be read as an option.
    """
    while True:
        token = secrets.token_urlsafe(32)
        if not token.startswith("-"):
            return token


def token_hash(token: str) -> str:
    """SHA-256 hex of ``token``: what the records store and look up instead of the token itself.

    A plain hash is enough here (no salt, no stretching) because tokens carry 256 random bits;
    it has to be deterministic so a presented token can be looked up.
    """
    return hashlib.sha256(token.encode("utf-8")).hexdigest()
