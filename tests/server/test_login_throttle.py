"""Login throttling (server.login_throttle): the policy in virtual time, and the login endpoint
answering 429 with ``Retry-After`` while another address still logs in."""

from __future__ import annotations

from pathlib import Path

import aiohttp
import pytest

from server.login_throttle import Lockout, LoginThrottle, Policy
from tests.server.harness import PASSWORD, USER, running_server

A, B = "10.0.0.1", "10.0.0.2"


def test_free_failures_then_doubling_lockouts_up_to_the_cap() -> None:
    p = Policy(free=4, base_s=1.0, max_s=900.0)
    assert [p.lockout_s(n) for n in range(1, 9)] == [0, 0, 0, 0, 1, 2, 4, 8]
    assert p.lockout_s(20) == 900.0 and p.lockout_s(10_000) == 900.0


def test_a_guesser_at_one_address_is_locked_out_and_the_account_elsewhere_is_not() -> None:
    th = LoginThrottle()
    t = 100.0
    for _ in range(4):
        assert th.retry_after(t, "ana", A) == 0.0
        assert th.failed(t, "ana", A) == []
    # The fifth failure starts a 1-s lockout of ana at A; nothing else is locked.
    assert th.failed(t, "ana", A) == [Lockout("account+address", 1.0)]
    assert th.retry_after(t, "ana", A) == 1.0
    assert th.retry_after(t + 0.25, "ANA", A) == 0.75  # names compare case-folded
    assert th.retry_after(t, "ana", B) == 0.0
    assert th.retry_after(t, "bob", A) == 0.0
    # After it, the next failure doubles it.
    assert th.retry_after(t + 1.0, "ana", A) == 0.0
    assert th.failed(t + 1.0, "ana", A) == [Lockout("account+address", 2.0)]
    # A success (from A, once unlocked) clears ana at A only.
    th.succeeded(t + 3.0, "ana", A)
    assert th.failed(t + 3.0, "ana", A) == []


def test_spraying_many_accounts_from_one_address_locks_the_address() -> None:
    th = LoginThrottle()
    for k in range(20):
        assert th.failed(0.0, f"user{k}", A) == []
    assert th.failed(0.0, "user20", A) == [Lockout("address", 1.0)]
    assert th.retry_after(0.0, "someone-else", A) == 1.0
    assert th.retry_after(0.0, "someone-else", B) == 0.0


def test_guessing_one_account_from_many_addresses_locks_the_account_at_last() -> None:
    th = LoginThrottle()
    for k in range(50):
        assert th.failed(0.0, "ana", f"10.1.0.{k}") == []
    assert th.failed(0.0, "ana", "10.1.1.1") == [Lockout("account", 1.0)]
    assert th.retry_after(0.0, "ana", "10.9.9.9") == 1.0


def test_counters_are_forgotten_after_an_hour_and_bounded_in_number() -> None:
    th = LoginThrottle(account_address=Policy(free=1, forget_s=60.0), max_keys=30)
    th.failed(0.0, "ana", A)
    assert th.failed(30.0, "ana", A) == [Lockout("account+address", 1.0)]
    # 61 s after its last failure the counter starts again: the next failure is a free one.
    assert th.failed(91.1, "ana", A) == []
    for k in range(100):  # a flood of made-up names: 3 counters each, 30 kept
        th.failed(100.0, f"x{k}", B)
    assert len(th) == 30


@pytest.mark.asyncio
async def test_thirty_wrong_passwords_meet_429_before_the_tenth_and_another_address_logs_in(
    tmp_path: Path,
) -> None:
    async with running_server(tmp_path) as srv:
        statuses: list[int] = []
        retry_after: list[str] = []
        async with aiohttp.ClientSession(srv.base) as s:
            for _ in range(30):  # as fast as the client sends them
                r = await s.post("/api/login", json={"username": USER, "password": "guess-1234"})
                statuses.append(r.status)
                if r.status == 429:
                    retry_after.append(r.headers["Retry-After"])
                    assert (await r.json())["retry_after_s"] >= 1
            # Locked for this address even with the right password: the guesser learns nothing.
            r = await s.post("/api/login", json={"username": USER, "password": PASSWORD})
            assert r.status == 429
        assert set(statuses) == {401, 429}
        assert statuses.index(429) < 9, statuses  # 429 before the 10th attempt
        assert all(int(v) >= 1 for v in retry_after)
        # The same therapist at another workstation (another loopback source address).
        other = aiohttp.TCPConnector(local_addr=("127.0.0.2", 0))
        async with aiohttp.ClientSession(srv.base, connector=other) as s2:
            r = await s2.post("/api/login", json={"username": USER, "password": PASSWORD})
            assert r.status == 200, await r.text()
