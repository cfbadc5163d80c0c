"""The trial session: Gymnasium-style reset(seed)/step(), and the one per-tick order."""

from __future__ import annotations

import pytest

from devices.headless import HeadlessRig, TrialConfig, build_rig
from devices.simulated_robot import SimulatedRobot
from devices.terminal import PlanPair, Terminal
from devices.trial_session import Rig, TrialSession
from game.latency import Link, LinkProfile
from game.params import WorldParams
from game.state import TerminalState


def headless_session(config: TrialConfig) -> TrialSession[HeadlessRig]:
    return TrialSession(lambda seed: build_rig(config, seed))


def trace(session: TrialSession[HeadlessRig], seed: int | None, ticks: int = 300) -> list[object]:
    rig = session.reset(seed)
    out: list[object] = []
    for k in range(ticks):
        published = session.step(k * 0.001)
        out.append((tuple(published), tuple(r.x_m for r in rig.robots)))
    return out


def test_reset_with_a_seed_replays_the_trial_and_another_seed_does_not() -> None:
    config = TrialConfig(users=2, seconds=2.0, seed=4, link=LinkProfile(delay_ms=20.0))
    session = headless_session(config)
    a = trace(session, 11)
    b = trace(session, 11)  # a fresh rig: nothing of the first run remains
    c = trace(session, 12)
    assert a == b
    assert a != c
    # No seed: the plan's own root seed.
    assert trace(session, None) == trace(session, config.seed)


def test_step_before_reset_is_refused_and_each_terminal_needs_its_plant() -> None:
    config = TrialConfig(users=2, seconds=2.0)
    with pytest.raises(RuntimeError, match="not been reset"):
        headless_session(config).step(0.0)
    rig = build_rig(config)
    with pytest.raises(ValueError, match="2 terminals need 2 plants"):
        TrialSession(lambda _s: Rig(rig.terminals, rig.plants[:1])).reset()


class LoggedTerminal(Terminal):
    def __init__(self, log: list[tuple[str, int, float]], *a: object, **kw: object) -> None:
        super().__init__(*a, **kw)  # type: ignore[arg-type]
        self.log = log

    def receive(self, packet: TerminalState, t_s: float, plans: PlanPair | None = None) -> None:
        self.log.append(("receive", self.index, t_s))
        super().receive(packet, t_s, plans)

    def step(self, t_s: float) -> TerminalState | None:
        self.log.append(("step", self.index, t_s))
        return super().step(t_s)


class LoggedPlant:
    def __init__(self, log: list[tuple[str, int, float]], index: int, term: Terminal) -> None:
        self.log, self.index, self.term = log, index, term
        self.boxes: list[float] = []

    def advance(self, t_game_s: float, box_x_m: float) -> None:
        self.log.append(("advance", self.index, t_game_s))
        self.boxes.append(box_x_m)
        assert box_x_m == self.term.world.x_m  # the box the terminal has just stepped


def test_each_tick_delivers_then_steps_each_terminal_then_moves_its_world() -> None:
    log: list[tuple[str, int, float]] = []
    world = WorldParams()
    terms = [LoggedTerminal(log, i, 2, SimulatedRobot(i), world) for i in range(2)]
    plants = [LoggedPlant(log, i, terms[i]) for i in range(2)]
    links = {(i, j): Link[TerminalState](LinkProfile(), seed=i) for i, j in ((0, 1), (1, 0))}
    session = TrialSession(lambda _s: Rig(list(terms), list(plants), dict(links)))
    session.reset()
    dt = 0.001
    for k in range(3):
        session.step(k * dt)
    # Both publish on tick 0 (every 10 ms); a 0-ms link hands the packet over on the next tick,
    # before anyone steps; each terminal's world moves right after its own step.
    assert log == [
        ("step", 0, 0.0),
        ("advance", 0, 0.0),
        ("step", 1, 0.0),
        ("advance", 1, 0.0),
        ("receive", 1, dt),
        ("receive", 0, dt),
        ("step", 0, dt),
        ("advance", 0, dt),
        ("step", 1, dt),
        ("advance", 1, dt),
        ("step", 0, 2 * dt),
        ("advance", 0, 2 * dt),
        ("step", 1, 2 * dt),
        ("advance", 1, 2 * dt),
    ]
    assert [len(p.boxes) for p in plants] == [3, 3]


def test_a_session_without_links_takes_its_packets_from_outside() -> None:
    log: list[tuple[str, int, float]] = []
    term = LoggedTerminal(log, 0, 2, SimulatedRobot(0), WorldParams())
    session = TrialSession.of(Rig([term], [LoggedPlant(log, 0, term)]))
    published = session.step(0.0)
    assert published[0] is not None and published[0].seq == 1
    session.deliver(0, TerminalState(1, 1, 0.0, 0.05, 0.0, 0.0, 0.0, 0.0), 0.001)
    session.step(0.001)
    assert log[2:] == [("receive", 0, 0.001), ("step", 0, 0.001), ("advance", 0, 0.001)]
    assert term.delay_s[0] == pytest.approx(0.001)
