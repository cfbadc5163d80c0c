"""The agent loop's safety state: one enum, one transition table, the motor decision from it.

What the loop has to know to decide whether a force may reach the motor comes in two parts, and
each :class:`LoopState` member is one combination of them:

* the trial: ``IDLE`` (none; zero force held), ``IDLE_STOPPED`` (none, and a STOP is latched: the
  operator sees STOPPED), ``ARMED`` (a trial is built and may render), ``STOPPED`` (a trial a STOP
  hit: zero force until another trial; a re-sent start of it stays stopped);
* the link: ``UP``, ``DOWN`` (the network process said so, or has not been welcomed yet),
  ``RESUMING`` (reconnected during a trial: faded until the server re-sends the trial's start),
  each of them ``SILENT_…`` while the network process has not been heard from for the heartbeat
  timeout (crashed or hung: the link counts as lost; the next message from it brings back what
  it last said).

A force can reach the motor only in :attr:`LoopState.ARMED_UP` (:attr:`LoopState.motors_may_run`),
and then only from game time 0 on and with the device enabled. The table is the product of the
two parts' tables below, with one rule across them: a reconnect during a trial is ``RESUMING``.
An event a state cannot take raises :class:`LoopStateError` (a bug in the loop, never a normal
run): a test goes through every state × every event against a model of its own.
"""

from __future__ import annotations

from enum import Enum
from typing import Final


class LoopEvent(Enum):
    """What happened to the loop (internal; never on the pipe or the wire)."""

    LINK_UP = "the network process says a server welcomed it"
    LINK_DOWN = "the network process says the server connection is gone"
    SILENCE = "no word from the network process for the heartbeat timeout"
    HEARD = "a message from the network process after a silence"
    STOP = "STOP: motors off and latched (the server's STOP, or the agent shutting down)"
    START_NEW = "a start of another trial than the one a STOP hit: the latch is dropped"
    START_LATCHED = "a start of the trial a STOP hit: it will be built stopped"
    TRIAL_BUILT = "the start's trial was built and placed"
    RESUMED = "the server re-sent the running trial's start"
    TRIAL_ENDED = "the trial ended (the server's end, complete, superseded, not resumed, exit)"


E = LoopEvent

# The trial part: (part, event) → part. An event missing here cannot happen in that part.
_TRIAL: Final[dict[tuple[str, LoopEvent], str]] = {
    **{(p, e): p for p in ("idle", "idle_stopped", "armed", "stopped")
       for e in (E.LINK_UP, E.LINK_DOWN, E.SILENCE, E.HEARD)},
    ("idle", E.STOP): "idle_stopped",
    ("idle_stopped", E.STOP): "idle_stopped",
    ("armed", E.STOP): "stopped",
    ("stopped", E.STOP): "stopped",
    ("idle", E.START_NEW): "idle",
    ("idle_stopped", E.START_NEW): "idle",
    ("idle_stopped", E.START_LATCHED): "idle_stopped",
    ("idle", E.TRIAL_BUILT): "armed",
    ("idle_stopped", E.TRIAL_BUILT): "stopped",  # STOP latches for the trial it hit
    ("armed", E.RESUMED): "armed",
    ("stopped", E.RESUMED): "stopped",
    ("armed", E.TRIAL_ENDED): "idle",
    ("stopped", E.TRIAL_ENDED): "idle_stopped",
}  # fmt: skip

# The link part: (part, event) → part. Only a message ends a silence, so a silent link takes no
# message's event but HEARD (which comes first); ticks (a trial ending) and the exit may come.
_LINK: Final[dict[tuple[str, LoopEvent], str]] = {
    **{(p, E.LINK_UP): "up" for p in ("up", "down", "resuming")},  # "resuming" in a trial
    **{(p, E.LINK_DOWN): "down" for p in ("up", "down", "resuming")},
    **{(p, E.SILENCE): f"silent_{p}" for p in ("up", "down", "resuming")},
    **{(f"silent_{p}", E.HEARD): p for p in ("up", "down", "resuming")},
    **{(p, E.STOP): p for p in ("up", "down", "resuming",
                                "silent_up", "silent_down", "silent_resuming")},
    **{(p, e): p for p in ("up", "down")
       for e in (E.START_NEW, E.START_LATCHED, E.TRIAL_BUILT)},
    ("up", E.RESUMED): "up",
    ("down", E.RESUMED): "down",
    ("resuming", E.RESUMED): "up",
    ("up", E.TRIAL_ENDED): "up",
    ("down", E.TRIAL_ENDED): "down",
    ("resuming", E.TRIAL_ENDED): "up",  # nothing left to resume
    ("silent_up", E.TRIAL_ENDED): "silent_up",
    ("silent_down", E.TRIAL_ENDED): "silent_down",
    ("silent_resuming", E.TRIAL_ENDED): "silent_up",
}  # fmt: skip


class LoopStateError(RuntimeError):
    """An event the loop's state cannot take: a bug in the loop."""


class LoopState(Enum):
    """(trial part, link part); the names read ``<trial>_<link>``."""

    IDLE_UP = ("idle", "up")
    IDLE_DOWN = ("idle", "down")
    IDLE_SILENT_UP = ("idle", "silent_up")
    IDLE_SILENT_DOWN = ("idle", "silent_down")
    IDLE_STOPPED_UP = ("idle_stopped", "up")
    IDLE_STOPPED_DOWN = ("idle_stopped", "down")
    IDLE_STOPPED_SILENT_UP = ("idle_stopped", "silent_up")
    IDLE_STOPPED_SILENT_DOWN = ("idle_stopped", "silent_down")
    ARMED_UP = ("armed", "up")
    ARMED_DOWN = ("armed", "down")
    ARMED_RESUMING = ("armed", "resuming")
    ARMED_SILENT_UP = ("armed", "silent_up")
    ARMED_SILENT_DOWN = ("armed", "silent_down")
    ARMED_SILENT_RESUMING = ("armed", "silent_resuming")
    STOPPED_UP = ("stopped", "up")
    STOPPED_DOWN = ("stopped", "down")
    STOPPED_RESUMING = ("stopped", "resuming")
    STOPPED_SILENT_UP = ("stopped", "silent_up")
    STOPPED_SILENT_DOWN = ("stopped", "silent_down")
    STOPPED_SILENT_RESUMING = ("stopped", "silent_resuming")

    # Plain attributes, set once per member: the 1 kHz loop reads them every tick, and a
    # frozenset lookup would hash the member in Python each time.
    trial_part: str
    link_part: str
    #: A trial is built (armed or stopped).
    in_trial: bool
    #: A STOP is latched: for the trial, or (idle) what the operator is shown.
    stopped: bool
    #: The link counts as up: the terminal's safety layer renders at full gain.
    link_ok: bool
    #: The network process is silent (its last word is kept in the link part).
    silent: bool
    #: Reconnected during a trial, waiting for the server to re-send its start.
    resuming: bool
    #: The one state in which a force may reach the motor (from game time 0, device enabled).
    motors_may_run: bool

    def __init__(self, trial_part: str, link_part: str) -> None:
        self.trial_part = trial_part
        self.link_part = link_part
        self.in_trial = trial_part in ("armed", "stopped")
        self.stopped = trial_part in ("idle_stopped", "stopped")
        self.link_ok = link_part == "up"
        self.silent = link_part.startswith("silent_")
        self.resuming = link_part.endswith("resuming")
        self.motors_may_run = trial_part == "armed" and link_part == "up"


INITIAL: Final = LoopState.IDLE_DOWN


def _product() -> dict[tuple[LoopState, LoopEvent], LoopState]:
    by_parts = {s.value: s for s in LoopState}
    table: dict[tuple[LoopState, LoopEvent], LoopState] = {}
    for state in LoopState:
        for event in LoopEvent:
            trial = _TRIAL.get((state.trial_part, event))
            link = _LINK.get((state.link_part, event))
            if trial is None or link is None:
                continue
            if event is E.LINK_UP and state.in_trial:
                link = "resuming"
            table[(state, event)] = by_parts[(trial, link)]
    return table


#: Every transition the loop can take; anything else raises (:func:`next_state`).
TRANSITIONS: Final = _product()


def next_state(state: LoopState, event: LoopEvent) -> LoopState:
    nxt = TRANSITIONS.get((state, event))
    if nxt is None:
        raise LoopStateError(
            f"the agent loop in state {state.name} cannot take this event: "
            f"{event.value} ({event.name})"
        )
    return nxt
