"""The loop's safety state (``devices.agent.loop_state``): every state × every event against a
model of the flags the loop kept before, and the safety properties on the running loop."""

from __future__ import annotations

from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from devices.agent import messages as m
from devices.agent.loop_state import (
    INITIAL,
    TRANSITIONS,
    LoopEvent,
    LoopState,
    LoopStateError,
    next_state,
)
from devices.safety import Flag
from tests.devices.agent.test_haptic_loop import Harness

E = LoopEvent


@dataclass(frozen=True)
class Flags:
    """The loop's flags as they were: what each state stands for, written out independently."""

    trial: bool  # a trial is built
    stopped: bool  # its terminal is stopped / (idle) a STOP is latched
    net_ok: bool  # the network process's last word: the server link is up
    hb_ok: bool  # the network process has been heard from within the heartbeat timeout
    resuming: bool  # reconnected in a trial, waiting for the re-sent start


def flags_of(state: LoopState) -> Flags:
    name = state.name
    return Flags(
        trial=name.startswith(("ARMED", "STOPPED")),
        stopped=name.startswith(("STOPPED", "IDLE_STOPPED")),
        net_ok=name.endswith(("_UP", "_RESUMING")),
        hb_ok="SILENT" not in name,
        resuming=name.endswith("RESUMING"),
    )


def model(f: Flags, event: LoopEvent) -> Flags | None:
    """What the flag-keeping loop did on ``event``; None: the event cannot happen there."""
    message = event not in (E.SILENCE, E.HEARD, E.STOP, E.TRIAL_ENDED)
    if message and not f.hb_ok:
        return None  # a message is heard first: HEARD comes before it
    if event is E.LINK_UP:
        return replace(f, net_ok=True, resuming=f.trial)
    if event is E.LINK_DOWN:
        return replace(f, net_ok=False, resuming=False)
    if event is E.SILENCE:
        return replace(f, hb_ok=False) if f.hb_ok else None
    if event is E.HEARD:
        return replace(f, hb_ok=True) if not f.hb_ok else None
    if event is E.STOP:
        return replace(f, stopped=True)
    if event is E.START_NEW:
        return None if f.trial else replace(f, stopped=False)
    if event is E.START_LATCHED:
        return f if not f.trial and f.stopped else None
    if event is E.TRIAL_BUILT:
        return None if f.trial else replace(f, trial=True)
    if event is E.RESUMED:
        return replace(f, resuming=False) if f.trial else None
    if event is E.TRIAL_ENDED:
        return replace(f, trial=False, resuming=False) if f.trial else None
    raise AssertionError(event)


@pytest.mark.parametrize("state", list(LoopState), ids=lambda s: s.name)
@pytest.mark.parametrize("event", list(LoopEvent), ids=lambda e: e.name)
def test_every_state_takes_every_event_as_the_flags_did_or_raises(
    state: LoopState, event: LoopEvent
) -> None:
    want = model(flags_of(state), event)
    if want is None:
        with pytest.raises(LoopStateError, match=f"{state.name}.*{event.name}"):
            next_state(state, event)
        assert (state, event) not in TRANSITIONS
    else:
        assert flags_of(next_state(state, event)) == want


def test_the_states_are_exactly_the_reachable_flag_combinations() -> None:
    assert len({flags_of(s) for s in LoopState}) == len(LoopState)
    seen, todo = {INITIAL}, [INITIAL]
    while todo:
        s = todo.pop()
        for e in LoopEvent:
            nxt = TRANSITIONS.get((s, e))
            if nxt is not None and nxt not in seen:
                seen.add(nxt)
                todo.append(nxt)
    assert seen == set(LoopState)
    assert flags_of(INITIAL) == Flags(False, False, False, True, False)


@pytest.mark.parametrize("state", list(LoopState), ids=lambda s: s.name)
def test_the_motors_may_run_only_armed_with_the_link_up(state: LoopState) -> None:
    f = flags_of(state)
    may = f.trial and not f.stopped and f.net_ok and f.hb_ok and not f.resuming
    assert state.motors_may_run is may
    assert state.link_ok is (f.net_ok and f.hb_ok and not f.resuming)
    for event in (E.STOP, E.LINK_DOWN, E.SILENCE):
        nxt = TRANSITIONS.get((state, event))
        assert nxt is None or not nxt.motors_may_run
    # A STOP holds through anything but another trial's start.
    if f.stopped and f.trial:
        for event in LoopEvent:
            nxt = TRANSITIONS.get((state, event))
            assert nxt is None or not nxt.motors_may_run


# -- on the running loop ------------------------------------------------------------------------
def _path(h: Harness, steps: list[tuple[Any, ...]]) -> list[LoopState]:
    states = []
    for step in steps:
        if step[0] == "run":
            h.run(step[1])
        elif step[0] == "start":
            h.start(**step[1])
        else:
            h.send(*step)
        states.append(h.core.state)
    return states


def test_the_loop_walks_the_table_through_a_session() -> None:
    h = Harness()
    assert h.core.state is LoopState.IDLE_UP
    got = _path(h, [
        ("start", dict(seconds=5.0)), ("run", 0.1), (m.LINK, False), (m.LINK, True),
    ])  # fmt: skip
    assert got == [LoopState.ARMED_UP, LoopState.ARMED_UP, LoopState.ARMED_DOWN,
                   LoopState.ARMED_RESUMING]  # fmt: skip
    tr = h.core.trial
    assert tr is not None
    h.resend(tr)
    assert h.core.state is LoopState.ARMED_UP
    h.send(m.STOP, "therapist")
    assert h.core.state is LoopState.STOPPED_UP
    h.send(m.END, tr.trial, "aborted")
    assert h.core.state is LoopState.IDLE_STOPPED_UP
    h.start(trial=2, seconds=5.0)
    assert h.core.state is LoopState.ARMED_UP


def test_motors_never_move_before_a_start_and_its_countdown() -> None:
    h = Harness()
    h.run(1.2)  # a second with the link up and no trial: a report, nothing on the motor
    assert h.core.state is LoopState.IDLE_UP and h.driver.robot is None
    assert h.sent(m.REPORT)[-1][7] is False
    h.start(countdown_s=1.5, seconds=5.0)
    assert h.core.state is LoopState.ARMED_UP
    h.run(1.4)
    robot = h.driver.robot
    assert robot is not None and robot._command_n == 0.0 and not h.sent(m.STATE)
    assert h.sent(m.REPORT)[-1][7] is False  # armed, but game time < 0: not enabled
    h.run(0.6)
    assert abs(h.command_n) > 0.1
    assert h.sent(m.REPORT)[-1][7] is True


def test_stop_disables_at_once_and_a_stop_between_trials_is_reported() -> None:
    h = Harness()
    h.start(countdown_s=0.0, seconds=5.0)
    h.run(1.05)
    assert abs(h.command_n) > 0.1 and h.sent(m.REPORT)[-1][7] is True
    h.send(m.STOP, "therapist")
    h.run(0.001)
    assert h.command_n == 0.0  # the first tick after the STOP
    h.run(1.0)
    assert h.sent(m.REPORT)[-1][7] is False
    h = Harness()
    h.send(m.STOP, "therapist")
    assert h.core.state is LoopState.IDLE_STOPPED_UP
    h.run(1.1)
    assert h.sent(m.REPORT)[-1][6] == int(Flag.STOPPED)
    h.start(seconds=5.0)  # an idle STOP does not latch against the next trial
    assert h.core.state is LoopState.ARMED_UP


def test_a_lost_link_disables_and_a_silent_network_process_is_a_lost_link() -> None:
    h = Harness()
    h.start(countdown_s=0.0, seconds=5.0)
    h.run(0.5)
    h.send(m.LINK, False)
    assert not h.core.state.motors_may_run
    h.run(0.6)
    assert h.sent(m.REPORT)[-1][7] is False
    assert h.sent(m.REPORT)[-1][6] & Flag.LINK_LOST
    h = Harness()
    h.run(0.1)
    h.heartbeat = False
    h.run(0.25)
    assert h.core.state is LoopState.IDLE_SILENT_UP
    h.run(0.8)
    assert h.sent(m.REPORT)[-1][6] == int(Flag.LINK_LOST)
    h.heartbeat = True
    h.run(0.03)
    assert h.core.state is LoopState.IDLE_UP


def test_a_reconnect_not_resumed_while_the_network_process_is_silent_still_ends(
    tmp_path: Path,
) -> None:
    h = Harness(tmp_path)
    h.start(countdown_s=0.0, seconds=10.0)
    h.run(0.3)
    h.send(m.LINK, False)
    h.send(m.LINK, True)
    h.heartbeat = False
    h.run(0.3)
    assert h.core.state is LoopState.ARMED_SILENT_RESUMING
    h.run(0.75)  # the resume deadline (1 s) passes during the silence
    assert h.sent(m.ENDED) == [(m.ENDED, 1, "link_lost")]
    assert h.core.state is LoopState.IDLE_SILENT_UP
    h.heartbeat = True
    h.run(0.03)
    assert h.core.state is LoopState.IDLE_UP
    h.flush_logs()
    with np.load(tmp_path / "trial-R9-1-slot0.npz") as log:
        assert np.all(log["link_ok"][-700:] == 0)


def test_shutdown_stops_the_motors_whatever_the_link(tmp_path: Path) -> None:
    h = Harness(tmp_path)
    h.start(countdown_s=0.0, seconds=5.0)
    h.run(0.3)
    h.heartbeat = False
    h.run(0.3)
    h.core.shutdown()
    assert h.core.state is LoopState.IDLE_STOPPED_SILENT_UP
    assert h.driver.robot is not None and not h.driver.robot.enabled
    assert h.sent(m.ENDED) == [(m.ENDED, 1, "exit")]
