"""Login throttling: growing delays, then a temporary lockout, per account and client address.

Sans-IO: every call takes the time (``now_s``, any monotonic clock) as an argument, so the
policy is tested in virtual time (tests/server/test_login_throttle.py) and the login handler
(``server.api.login``) only asks and reports.

Three counters, each with its own policy (docs/design.md §7, "login throttling"):

* **account + address** — the one a password guesser trips: a few free failures, then a lockout
  that doubles with each further failure (1 s, 2 s, 4 s, ... up to 15 min). It only blocks that
  address for that account, so a therapist at another workstation still logs in while someone
  hammers their account from elsewhere.
* **address** (all accounts) — one client trying many accounts (user-name spraying): more free
  failures, the same growth.
* **account** (all addresses) — a guesser spreading over many addresses: many more free
  failures before it locks the account itself everywhere, for a while. This is the one that can
  lock out the real user; its threshold is high for that reason.

While a counter is locked its attempts are answered 429 with ``Retry-After`` before the password
is checked (no scrypt work for the flood) and are not counted (a flood does not lengthen its own
lockout without limit). A success clears that account + address counter only. A counter with no
failure for ``forget_s`` starts again; at most ``max_keys`` counters are kept (the oldest go), so
a flood of made-up user names cannot grow the server's memory.
"""

from __future__ import annotations

import math
from collections import OrderedDict
from dataclasses import dataclass
from typing import Final, Literal

Scope = Literal["account+address", "address", "account"]


@dataclass(frozen=True, slots=True)
class Policy:
    """One counter's rule: ``free`` failures, then lockouts of ``base_s``·2^(k−1) for the k-th
    failure past them, at most ``max_s``; forgotten ``forget_s`` after its last failure."""

    free: int
    base_s: float = 1.0
    max_s: float = 900.0
    forget_s: float = 3600.0

    def lockout_s(self, failures: int) -> float:
        """How long ``failures`` failures in a row lock the counter (0: not locked)."""
        extra = failures - self.free
        if extra <= 0:
            return 0.0
        # 2**extra overflows float for a counter that somehow reached ~1000; cap the exponent.
        return min(self.max_s, self.base_s * 2.0 ** min(extra - 1, 64))


#: The defaults (docs/design.md §7): a guesser at one address is held to about 4 tries and then
#: one per doubling delay; a sprayer to 20 accounts' worth; the account itself locks only after 50.
ACCOUNT_ADDRESS: Final = Policy(free=4)
ADDRESS: Final = Policy(free=20)
ACCOUNT: Final = Policy(free=50)
MAX_KEYS: Final = 100_000


@dataclass(slots=True)
class _Counter:
    failures: int = 0
    last_s: float = -math.inf
    locked_until_s: float = -math.inf


@dataclass(frozen=True, slots=True)
class Lockout:
    """A lockout that a failure started: which counter, for how long (for the audit log)."""

    scope: Scope
    seconds: float


class LoginThrottle:
    """The three counters of the module's docstring. Account names are compared case-folded."""

    def __init__(
        self,
        account_address: Policy = ACCOUNT_ADDRESS,
        address: Policy = ADDRESS,
        account: Policy = ACCOUNT,
        max_keys: int = MAX_KEYS,
    ) -> None:
        if max_keys < 1:
            raise ValueError("max_keys must be at least 1")
        self._policies: dict[Scope, Policy] = {
            "account+address": account_address,
            "address": address,
            "account": account,
        }
        self._max_keys = max_keys
        # Least recently failed first: the order pruning goes in.
        self._counters: OrderedDict[tuple[Scope, str], _Counter] = OrderedDict()

    def __len__(self) -> int:
        return len(self._counters)

    @staticmethod
    def _keys(account: str, address: str) -> tuple[tuple[Scope, str], ...]:
        name = account.casefold()
        # "\0" cannot be in an address or a user name read from JSON text we accept as a name.
        return (
            ("account+address", f"{name}\0{address}"),
            ("address", address),
            ("account", name),
        )

    def _live(self, key: tuple[Scope, str], now_s: float) -> _Counter | None:
        c = self._counters.get(key)
        if c is not None and now_s - c.last_s > self._policies[key[0]].forget_s:
            del self._counters[key]
            return None
        return c

    def retry_after(self, now_s: float, account: str, address: str) -> float:
        """Seconds until an attempt for ``account`` from ``address`` may be checked; 0: now."""
        wait = 0.0
        for key in self._keys(account, address):
            c = self._live(key, now_s)
            if c is not None:
                wait = max(wait, c.locked_until_s - now_s)
        return wait

    def failed(self, now_s: float, account: str, address: str) -> list[Lockout]:
        """A wrong password (or an unknown account) was checked: count it on every counter and
        return the lockouts it started."""
        started: list[Lockout] = []
        for key in self._keys(account, address):
            c = self._live(key, now_s)
            if c is None:
                c = self._counters[key] = _Counter()
            c.failures += 1
            c.last_s = now_s
            self._counters.move_to_end(key)
            seconds = self._policies[key[0]].lockout_s(c.failures)
            if seconds > 0.0:
                c.locked_until_s = now_s + seconds
                started.append(Lockout(key[0], seconds))
        while len(self._counters) > self._max_keys:
            self._counters.popitem(last=False)
        return started

    def succeeded(self, now_s: float, account: str, address: str) -> None:
        """The right password: this account at this address starts again. The address's and the
        account's own counters stand (a guesser who also knows one password is still slowed)."""
        del now_s  # part of the interface: every call takes the time
        self._counters.pop(self._keys(account, address)[0], None)

    def prune(self, now_s: float) -> None:
        """Drop the counters forgotten by now (the server calls it now and then)."""
        for key in list(self._counters):
            self._live(key, now_s)
