"""One trial stepped tick by tick, the one place the per-tick order is written.

Each tick, for every terminal of the session: partner packets due now are delivered → the
terminal steps (read the device, predict the partners, step the local box, render the force) and
its published state goes out → the world outside its loop moves one tick (a simulated person's
arm pushes and the robot's plant moves; a real robot's physics happens by itself).

Gymnasium-style: :meth:`TrialSession.reset` builds the trial's rig for a seed, :meth:`step` runs
one tick at the game time it is given (sans-IO: time is an argument, nothing here waits or
prints). The headless runner resets a session of n terminals linked by in-process link emulators
and steps it in virtual time; the device agent's loop makes a session of its one terminal, whose
packets come from the network (:meth:`deliver`) and whose states the loop sends.

Why it lives in ``devices/``: it steps :class:`~devices.terminal.Terminal` objects and the
simulated person on a simulated robot, and ``game/`` may import nothing above itself; the trial's
plan, seed layout and metrics, which need neither, are in ``game/`` (``game.trial_plan``,
``game.seeds``, ``game.trial_metrics``).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Generic, Protocol, TypeVar

from devices.people.human import SimulatedHuman
from devices.simulated_robot import SimulatedRobot
from devices.terminal import PlanPair, Terminal
from game.latency import Link
from game.state import TerminalState


class Plant(Protocol):
    """The world outside a terminal's loop."""

    def advance(self, t_game_s: float, box_x_m: float) -> None:
        """After the terminal's step: move one tick. ``box_x_m`` is the local box replica, what
        the person sees on screen."""


class PersonOnRobot:
    """A simulated person's arm on a simulated robot: the terminal's step has rendered its force,
    then the arm pushes and the plant moves."""

    __slots__ = ("human", "robot")

    def __init__(self, robot: SimulatedRobot, human: SimulatedHuman) -> None:
        self.robot = robot
        self.human = human

    def advance(self, t_game_s: float, box_x_m: float) -> None:
        robot = self.robot
        robot.physics_step(self.human.step(t_game_s, robot.x_m, robot.v_m_s, box_x_m))


@dataclass
class Rig:
    """What a session steps: terminal k with the world outside its loop ``plants[k]``, and the
    in-process links between terminals (keyed by positions in ``terminals``; none when the
    packets come from a real network)."""

    terminals: list[Terminal]
    plants: list[Plant]
    links: dict[tuple[int, int], Link[TerminalState]] = field(default_factory=dict)


R = TypeVar("R", bound=Rig)


class TrialSession(Generic[R]):
    def __init__(self, build: Callable[[int | None], R]) -> None:
        """``build(seed)`` makes the rig of one trial; ``None`` asks for the plan's own seeds."""
        self._build = build
        self._rig: R | None = None
        self._link_items: list[tuple[int, Link[TerminalState]]] = []
        #: Per terminal, in order: (its index, the terminal, its outgoing links, its plant) —
        #: looked up once per trial, not on every tick.
        self._slots: list[tuple[int, Terminal, tuple[Link[TerminalState], ...], Plant]] = []
        #: The terminal and plant of a one-terminal session without links (else None).
        self._single: tuple[Terminal, Plant] | None = None
        #: The state each terminal published on the last tick (None on ticks it did not).
        self.published: list[TerminalState | None] = []

    @classmethod
    def of(cls, rig: R) -> TrialSession[R]:
        """A session of a rig built already, reset onto it. The device agent's trial is reset by
        the server's ``start`` (which builds its terminal and the driver's world for that trial),
        so the agent makes a session per start rather than calling :meth:`reset` again."""
        session = cls(lambda _seed: rig)
        session.reset()
        return session

    @property
    def rig(self) -> R:
        if self._rig is None:
            raise RuntimeError("the session has not been reset yet")
        return self._rig

    def reset(self, seed: int | None = None) -> R:
        """A fresh trial: the rig is built anew for ``seed``; nothing of the last one remains."""
        rig = self._build(seed)
        n = len(rig.terminals)
        if len(rig.plants) != n:
            raise ValueError(f"{n} terminals need {n} plants, got {len(rig.plants)}")
        self._rig = rig
        self._link_items = [(dst, link) for (_src, dst), link in rig.links.items()]
        self._slots = [
            (
                i,
                rig.terminals[i],
                tuple(link for (src, _dst), link in rig.links.items() if src == i),
                rig.plants[i],
            )
            for i in range(n)
        ]
        self.published = [None] * n
        self._single = (rig.terminals[0], rig.plants[0]) if n == 1 and not rig.links else None
        return rig

    def deliver(
        self, index: int, packet: TerminalState, t_s: float, plans: PlanPair | None = None
    ) -> None:
        """A partner's packet reached terminal ``index`` at game time ``t_s`` (from outside),
        with its ILMP plans if they were made elsewhere (:meth:`Terminal.receive`)."""
        rig = self._rig  # not the property: a call less for each packet
        if rig is None:
            raise RuntimeError("the session has not been reset yet")
        rig.terminals[index].receive(packet, t_s, plans)

    def step(self, t_s: float) -> list[TerminalState | None]:
        """One tick at game time ``t_s``; returns each terminal's published state (or None)."""
        if self._rig is None:
            raise RuntimeError("the session has not been reset yet")
        if self._link_items:
            terminals = self.rig.terminals
            for dst, link in self._link_items:
                for arrived in link.deliver(t_s):
                    terminals[dst].receive(arrived, t_s)
        published = self.published
        single = self._single
        if single is not None:
            # The loop below for a session of one terminal without links (the device agent's,
            # every 1 ms): the same order, without the loop's own work.
            term, plant = single
            state = term.step(t_s)
            plant.advance(t_s, term.world.x_m)
            published[0] = state
            return published
        for i, term, outgoing, plant in self._slots:
            state = term.step(t_s)
            if state is not None:
                for link in outgoing:
                    link.send(t_s, state)
            plant.advance(t_s, term.world.x_m)
            published[i] = state
        return published
