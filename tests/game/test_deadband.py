"""The perceptual deadband on the state stream (game.deadband)."""

from __future__ import annotations

import pytest

from game.deadband import DeadbandParams, PerceptualDeadband
from game.params import WorldParams
from game.state import TerminalState


def _s(t: float, x: float = 0.0, v: float = 0.0, bx: float = 0.0, bv: float = 0.0,
       f: float = 0.0, flags: int = 0) -> TerminalState:  # fmt: skip
    return TerminalState(0, 1, t, x, v, bx, bv, f, flags)


def test_a_steady_motion_is_sent_once_per_interval() -> None:
    db = PerceptualDeadband()
    sent = []
    for k in range(100):  # 1 s of constant velocity: what the receiver extrapolates exactly
        t = k * 0.01
        if db.decide(_s(t, x=0.1 * t, v=0.1, bx=0.1 * t, bv=0.1, f=2.0)):
            sent.append(round(t, 3))
    assert sent == [round(0.05 * i, 3) for i in range(20)]  # the first, then every 50 ms
    assert (db.offered, db.sent) == (100, 20)


@pytest.mark.parametrize("tick_s", [0.001 - 1e-5, 0.001, 0.001 + 1e-5])
def test_a_slewed_clock_keeps_the_interval_at_its_fifth_publication(tick_s: float) -> None:
    # The agent's loop slews its game clock by up to 10 µs a 1-ms tick toward a new clock
    # estimate: publications every 10 ticks are then 9.99 or 10.01 ms apart on that clock. A
    # still hand must still be sent every fifth one, never a sixth (60 ms: past the interval).
    db = PerceptualDeadband()
    sent = [k for k in range(100) if db.decide(_s(k * 10 * tick_s))]
    assert sent == list(range(0, 100, 5))


def test_what_a_partner_would_feel_is_sent_at_once() -> None:
    w = WorldParams()
    db = PerceptualDeadband(DeadbandParams(k=0.1, floor_n=0.3), w)
    assert db.decide(_s(0.0, f=2.0))
    # Threshold here: 0.1·2 N + 0.3 N = 0.5 N of force through a coupling.
    just_under = 0.49 / w.k_vc_n_per_m
    assert not db.decide(_s(0.01, x=just_under, f=2.0))
    assert db.decide(_s(0.02, x=0.51 / w.k_vc_n_per_m, f=2.0))  # the proxy copy would be off
    assert not db.decide(_s(0.03, x=0.51 / w.k_vc_n_per_m, v=0.0, bv=0.49 / w.b_sync_n_s_per_m,
                            f=2.0))  # fmt: skip
    assert db.decide(_s(0.04, x=0.51 / w.k_vc_n_per_m, bv=0.51 / w.b_sync_n_s_per_m, f=2.0))
    assert db.decide(_s(0.05, x=0.51 / w.k_vc_n_per_m, bv=0.51 / w.b_sync_n_s_per_m, f=2.6))
    # A changed safety flag (e.g. STOP, stale) is never held back.
    assert db.decide(_s(0.06, x=0.51 / w.k_vc_n_per_m, bv=0.51 / w.b_sync_n_s_per_m, f=2.6,
                        flags=1))  # fmt: skip


def test_the_threshold_grows_with_the_force_weber() -> None:
    w = WorldParams()
    light, heavy = PerceptualDeadband(world=w), PerceptualDeadband(world=w)
    light.decide(_s(0.0, f=1.0))
    heavy.decide(_s(0.0, f=20.0))
    dx = 0.8 / w.k_vc_n_per_m  # 0.8 N through the coupling
    assert light.decide(_s(0.01, x=dx, f=1.0))  # > 0.1·1 + 0.3
    assert not heavy.decide(_s(0.01, x=dx, f=20.0))  # < 0.1·20 + 0.3


def test_an_ilmp_room_leaves_out_more_than_a_room_whose_receivers_extrapolate_lines() -> None:
    w = WorldParams()
    ilmp, line = (PerceptualDeadband(DeadbandParams.for_predictor(p), w) for p in ("ilmp", "cvmp"))
    assert line.params == DeadbandParams.for_predictor("nmp") == DeadbandParams()
    for db in (ilmp, line):
        db.decide(_s(0.0, f=2.0))
    dx = 1.0 / w.k_vc_n_per_m  # 1 N through the coupling, at 2 N of hand force
    assert line.decide(_s(0.01, x=dx, f=2.0))  # > 0.1·2 + 0.3
    assert not ilmp.decide(_s(0.01, x=dx, f=2.0))  # < 0.25·2 + 1.5
    # Both keep the maximum interval: a still hand is sent every 50 ms either way.
    assert [k for k in range(2, 12) if ilmp.decide(_s(k * 0.01, x=dx, f=2.0))] == [5, 10]


@pytest.mark.parametrize(
    "kw", [{"k": 1.0}, {"k": -0.1}, {"floor_n": -1.0}, {"max_interval_s": 0.0},
           {"max_interval_s": 0.2}],
)  # fmt: skip
def test_unusable_settings_are_refused(kw: dict[str, float]) -> None:
    with pytest.raises(ValueError):
        DeadbandParams(**kw)
