"""A room: its lifecycle and its terminals. Sans-IO.

Theory of operation. The aiohttp shell (``server.hub``) owns the sockets and the clock; it calls the
room's hooks with the server time and drains three outputs after each call:

* ``outbox`` — ``(connection key, frame bytes)`` to send, in order;
* ``to_close`` — ``(connection key, close code, Error frame)`` connections to end;
* ``records`` — typed record operations (``server.record_ops``) for the trial records,
  applied in order by the shell's DB thread.

Hooks follow Colyseus's vocabulary: :meth:`on_join` (a terminal's hello was accepted),
:meth:`on_drop` (its socket went away unplanned; the slot is held for the reconnect window),
:meth:`on_reconnect` (it came back in time), :meth:`on_leave` (gone for good). The relay
(``server.relay``) delays each directed link i→j by the room's emulated profile; :meth:`poll`
hands out what is due and :meth:`next_due` says when to call it next. :meth:`tick` (100 Hz)
advances the trial (``server.trial_run``: referees, records, metrics, the session plan's phases),
ends trials, runs the autostart loop and expires reconnect windows. What the room looks like from
outside (the viewers' frame, the status JSON) is ``server.room_views``.

The lifecycle is the table :data:`TRANSITIONS`, keyed by state and :class:`RoomEvent`;
:func:`next_state` refuses anything not in it.

Why one module of ~495 lines: the table and every hook or therapist action that fires one of its
events are read together (each handler is a few lines around one transition); the relay, the
trial run and the views, which fire none, are already apart.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from enum import Enum, StrEnum
from typing import Any

import orjson

from game import protocol as p
from server import room_views
from server.config import Phase, RoomConfig
from server.record_ops import DeviceReported, EndStatus, ProgressSaved, RecordOp, TrialEnded
from server.records import TrialDevice
from server.relay import Relay
from server.trial_run import (
    FLUSH_PERIOD_S,
    SessionPlan,
    Trial,
    begin_trial,
    event_frame,
    finish_metrics,
    flush_ops,
    phase_end_frame,
)


class RoomError(Exception):
    """A request the room cannot honour now (the message says why); nothing was changed."""


class RoomState(StrEnum):
    CREATED = "created"
    LOBBY = "lobby"  # waiting for terminals
    READY = "ready"  # every terminal present; a trial may start
    RUNNING = "running"  # a trial (countdown included) is in progress
    RESULTS = "results"  # a trial ended; the next one may start once everyone is present
    CLOSED = "closed"


class RoomEvent(Enum):
    """What happened to a room: the events of its lifecycle (internal; never on the wire)."""

    OPENED = "the room was opened"
    ALL_TERMINALS_PRESENT = "every terminal slot is connected"
    TERMINAL_MISSING = "a terminal slot is no longer connected"
    TRIAL_STARTED = "a trial started"
    TRIAL_COMPLETED = "the trial ran to its end"
    STOPPED = "STOP was sent to every terminal"
    #: A terminal dropped during a trial and the room's ``on_drop`` policy is "pause".
    TERMINAL_DROPPED = "a terminal dropped during the trial"
    THERAPIST_PAUSED = "the therapist paused the trial"
    CLOSED = "the room was closed"


S = RoomState
E = RoomEvent
#: The lifecycle: (state, event) → next state. Anything else raises :class:`RoomError`.
TRANSITIONS: dict[tuple[RoomState, RoomEvent], RoomState] = {
    (S.CREATED, E.OPENED): S.LOBBY,
    (S.LOBBY, E.ALL_TERMINALS_PRESENT): S.READY,
    (S.READY, E.TERMINAL_MISSING): S.LOBBY,
    (S.READY, E.TRIAL_STARTED): S.RUNNING,
    (S.RESULTS, E.TRIAL_STARTED): S.RUNNING,
    (S.RUNNING, E.TRIAL_COMPLETED): S.RESULTS,
    (S.RUNNING, E.STOPPED): S.RESULTS,
    # The trial is repeated once everyone is back, so the room waits in the lobby for them.
    (S.RUNNING, E.TERMINAL_DROPPED): S.LOBBY,
    (S.RUNNING, E.THERAPIST_PAUSED): S.RESULTS,
    **{(s, E.CLOSED): S.CLOSED for s in (S.CREATED, S.LOBBY, S.READY, S.RUNNING, S.RESULTS)},
}


def next_state(state: RoomState, event: RoomEvent) -> RoomState:
    """Where ``event`` takes a room that is ``state``; :class:`RoomError` if the lifecycle has
    no such step (nothing is changed then)."""
    nxt = TRANSITIONS.get((state, event))
    if nxt is None:
        raise RoomError(
            f"a room that is {state.value} cannot take this event: {event.value} ({event.name})"
        )
    return nxt


#: Viewers get the referee's state at this rate (docs/design.md §6: 30–60 Hz).
VIEW_PERIOD_S = 1.0 / 30.0


@dataclass
class Slot:
    index: int
    key: int | None = None  # connection key while connected
    client: str = ""
    device: str = ""
    dropped_at_s: float | None = None
    ever_joined: bool = False
    packets: int = 0
    last_rx_s: float | None = None
    report: dict[str, Any] = field(default_factory=dict)
    reports: list[dict[str, Any]] = field(default_factory=list)  # this trial's, for metrics
    stopped_ack_s: float | None = None
    reconnects: int = 0
    #: Which hardware the terminal on this connection renders on (None: not said yet).
    hardware: p.Hardware | None = None
    #: The wire protocol version this slot's connection speaks (negotiated in its hello).
    protocol: int = p.PROTOCOL_VERSION
    #: The agent's physiological streams (issue 18, ``POST /api/terminal/physio/status``):
    #: ``{"streams", "missing", "t_s"}``, and ``last_upload`` once it uploaded a trial's file.
    #: None: it never said (an agent recording no physiology).
    physio: dict[str, Any] | None = None

    @property
    def present(self) -> bool:
        return self.key is not None


class Room:
    def __init__(self, room_id: str, config: RoomConfig, now_s: float, link_seed: int = 0) -> None:
        self.id = room_id
        self.config = config
        self.state = RoomState.CREATED
        self.created_s = now_s
        self.slots = [Slot(i) for i in range(config.users)]
        self.viewers: set[int] = set()
        #: The viewers that are a patient's screen: connection key → slot.
        self.patient_screens: dict[int, int] = {}
        self.outbox: list[tuple[int, bytes]] = []
        self.to_close: list[tuple[int, int, bytes]] = []
        self.records: list[RecordOp] = []
        self.trial: Trial | None = None
        #: Trials started so far (the next trial's number is this + 1).
        self.trials_done = 0
        self.plan = SessionPlan(config.phases(), config.users)
        self.last_trial_end_s: float | None = None
        self.last_result: dict[str, Any] | None = None
        #: The plan runs by itself (the next trial starts after the rest and the answers): from
        #: the room's creation with ``config.autostart``, else from Start. STOP, Pause and Close
        #: end it (a therapist's STOP must not be undone by a timer), and with
        #: ``config.pause_between_phases`` so does the end of each phase but the last.
        self.autostart = config.autostart
        #: The plan's loop holds before a new phase (``pause_between_phases``) until Start.
        self.held_between_phases = False
        self.closed_reason = ""
        self.relay = Relay(config, link_seed)
        self._last_view_s = -math.inf
        self._go(E.OPENED)

    @classmethod
    def reopened(
        cls,
        room_id: str,
        config: RoomConfig,
        now_s: float,
        trials_done: int,
        plan: Mapping[str, Any],
        link_seed: int = 0,
    ) -> Room:
        """The room as it stood between trials, rebuilt from its saved progress (a restarted
        server's, or a cluster node's that adopts it). No terminal is connected yet, and the
        plan does not run by itself: a person starts the next trial (nothing moves on its own
        after a crash). ValueError if ``plan`` is not a position of this config's plan."""
        room = cls(room_id, config, now_s, link_seed)
        room.plan.restore(plan)
        room.trials_done = trials_done
        room.autostart = False
        return room

    def progress(self) -> ProgressSaved:
        """Where the session stands, for the records (:meth:`reopened` takes it back up)."""
        return ProgressSaved(self.id, self.trials_done, self.plan.snapshot())

    # -- lifecycle -------------------------------------------------------------------------------

    def _go(self, event: RoomEvent) -> None:
        self.state = next_state(self.state, event)

    @property
    def all_present(self) -> bool:
        return all(s.present for s in self.slots)

    def _presence_changed(self) -> None:
        if self.state is S.LOBBY and self.all_present:
            self._go(E.ALL_TERMINALS_PRESENT)
        elif self.state is S.READY and not self.all_present:
            self._go(E.TERMINAL_MISSING)

    # -- hooks -----------------------------------------------------------------------------------

    def on_join(
        self,
        slot: int,
        key: int,
        now_s: float,
        client: str = "",
        device: str = "",
        protocol: int = p.PROTOCOL_VERSION,
    ) -> None:
        """A terminal's hello was accepted for ``slot`` on a connection speaking wire protocol
        ``protocol``. Joining a held slot is a reconnect."""
        if self.state is S.CLOSED:
            raise RoomError("the room is closed")
        s = self.slots[slot]
        if s.key is not None and s.key != key:
            # The same slot connected again (e.g. the agent restarted): the newer one wins.
            self.to_close.append(
                (
                    s.key,
                    p.CLOSE_CODES["replaced"],
                    p.encode(p.Error("replaced", "this slot connected again elsewhere")),
                )
            )
        was_dropped = s.dropped_at_s is not None
        s.key = key
        s.client, s.device = client, device
        s.protocol = protocol
        s.hardware = None  # a new connection says again which hardware it is
        if was_dropped:
            self.on_reconnect(slot, now_s)
        else:
            s.ever_joined = True
            self._presence_changed()

    def on_reconnect(self, slot: int, now_s: float) -> None:
        s = self.slots[slot]
        s.dropped_at_s = None
        s.reconnects += 1
        self._broadcast_event("partner_back", slot)
        if self.trial is not None and s.key is not None:
            # Rejoin the running trial: same number, same t0; the agent resumes at game time now.
            self.outbox.append((s.key, p.encode(self.trial.start[slot], s.protocol)))
        self._presence_changed()

    def on_drop(self, slot: int, key: int, now_s: float) -> None:
        """The terminal's socket closed without a goodbye. Its slot is held for reconnecting."""
        s = self.slots[slot]
        if s.key != key:
            return  # an old, replaced connection closing: nothing to do
        s.key = None
        s.dropped_at_s = now_s
        self._broadcast_event("partner_dropped", slot)
        if self.trial is not None and self.config.on_drop == "pause":
            self._finish(now_s, "paused")
            self._go(E.TERMINAL_DROPPED)
        else:
            self._presence_changed()

    def on_leave(self, slot: int, now_s: float) -> None:
        """Gone for good (its reconnect window expired): the slot is free for a new join."""
        s = self.slots[slot]
        s.dropped_at_s = None
        s.key = None
        self._presence_changed()

    def on_state(self, slot: int, msg: p.State, now_s: float) -> None:
        s = self.slots[slot]
        s.packets += 1
        s.last_rx_s = now_s
        trial = self.trial
        if trial is None:
            return  # between trials a terminal may idle-publish; nothing to relay or record
        trial.observe(slot, msg, now_s)
        if self.config.users == 1 or trial.solo:
            return  # a solo game: nobody to relay to
        if trial.passivity:
            # The hand energy is the partners' budget (docs/design.md §3.3): on the version-2
            # frame. Every terminal of a passivity trial spoke 2 at its start, but a slot may
            # come back on a version-1 connection mid-trial: only then a version-1 frame too.
            frame = p.encode_partner(slot, msg, now_s)
            frame_v1: bytes | None = None
            for other in self.slots:
                if other.protocol < 2:
                    frame_v1 = p.encode_partner(slot, msg, now_s, 1)
                    break
        else:
            frame, frame_v1 = p.encode_partner(slot, msg, now_s, 1), None
        self.relay.forward(slot, frame, now_s, self.slots, self.outbox, frame_v1)

    def on_report(self, slot: int, msg: p.Report, now_s: float) -> None:
        d = room_views.report(msg, now_s)
        s = self.slots[slot]
        s.report = d
        if self.trial is not None:
            s.reports.append(d)

    def on_physio_status(
        self, slot: int, streams: list[dict[str, Any]], missing: list[str], now_s: float
    ) -> None:
        """The slot's agent said which physiological streams it found (and which it did not)."""
        s = self.slots[slot]
        last = (s.physio or {}).get("last_upload")
        s.physio = {"streams": streams, "missing": missing, "t_s": now_s, "last_upload": last}

    def on_physio_upload(
        self, slot: int, trial: int, streams: int, missing: list[str], dropped: dict[str, int]
    ) -> None:
        """The slot's agent uploaded trial ``trial``'s recording: what it lacked is shown too."""
        s = self.slots[slot]
        base = s.physio or {"streams": [], "missing": [], "t_s": None}
        s.physio = {
            **base,
            "last_upload": {
                "trial": trial,
                "streams": streams,
                "missing": missing,
                "dropped": dropped,
            },
        }

    def on_hardware(self, slot: int, msg: p.Hardware, now_s: float) -> None:
        """The terminal said which hardware it renders on: kept for the slot, and recorded for
        the running trial (a first trial's agent says so during its countdown)."""
        s = self.slots[slot]
        if s.hardware == msg:
            return
        s.hardware = msg
        if self.trial is not None:
            self._record_device(s)

    def _record_device(self, s: Slot) -> None:
        hw, trial = s.hardware, self.trial
        if hw is None or trial is None:
            return
        device = TrialDevice(s.index, hw.device_id, hw.serial_number, hw.firmware, hw.calibrated)
        self.records.append(DeviceReported(self.id, trial.number, device))

    def on_stopped(self, slot: int, msg: p.Stopped, now_s: float) -> None:
        self.slots[slot].stopped_ack_s = msg.t

    def add_viewer(self, key: int, patient_slot: int | None = None) -> None:
        """A viewer connected; ``patient_slot`` if it is that slot's patient screen."""
        if self.state is S.CLOSED:
            raise RoomError("the room is closed")
        self.viewers.add(key)
        if patient_slot is not None:
            self.patient_screens[key] = patient_slot

    def remove_viewer(self, key: int) -> None:
        self.viewers.discard(key)
        self.patient_screens.pop(key, None)

    def screens_open(self) -> list[int]:
        """Per slot: how many patient screens are open."""
        counts = [0] * self.config.users
        for slot in self.patient_screens.values():
            if 0 <= slot < len(counts):
                counts[slot] += 1
        return counts

    # -- therapist actions -----------------------------------------------------------------------

    @property
    def phase(self) -> Phase | None:
        """The current phase of the session plan (None once the plan is complete)."""
        return self.plan.current

    def start_trial(self, now_s: float, skip_questionnaires: bool = False) -> int:
        """Begin the next trial of the current phase (countdown first). Returns its number.

        While a patient has not answered an ended phase's questionnaire the trial is refused
        (its countdown would run hidden behind the questionnaire) unless
        ``skip_questionnaires``: the questionnaire then waits on the patient's screen until
        this trial has ended."""
        if self.state not in (S.READY, S.RESULTS):
            raise RoomError(
                f"cannot start a trial while the room is {self.state.value}"
                + (": waiting for terminals" if self.state is S.LOBBY else "")
            )
        if not self.all_present:
            missing = [s.index for s in self.slots if not s.present]
            raise RoomError(f"cannot start: terminal slot(s) {missing} not connected")
        phase = self.phase
        if phase is None:
            raise RoomError("the session plan is complete: every phase has run")
        waiting = self.plan.waiting()
        if waiting and not skip_questionnaires:
            who = "; ".join(
                f"the {self.plan.phases[i].name} questionnaire from slot(s) "
                + ", ".join(str(s) for s in slots)
                for i, slots in waiting
            )
            raise RoomError(
                f"patients are still answering: waiting for {who}. Start once they have "
                "answered, or start anyway (the questionnaire then waits until the trial ends)"
            )
        self._go(E.TRIAL_STARTED)
        self.held_between_phases = False
        number = self.trials_done + 1
        # The passivity layer needs every partner's hand energy, and the deadband receivers
        # that take irregular states: both are version 2 (docs/protocol.md, "Versions"). A room
        # with a version-1 terminal runs the paper's channel, and its record says so.
        v1 = any(s.protocol < 2 for s in self.slots)
        channel, deadband = ("gain", False) if v1 else (self.config.channel, self.config.deadband)
        self.trial, started = begin_trial(
            self.id, number, phase, self.config, now_s, channel=channel, deadband=deadband
        )
        self.trial.phase_index = self.plan.index
        self.trial.in_phase = self.plan.complete + 1
        for s in self.slots:
            s.stopped_ack_s = None
            s.reports = []
            if s.key is not None:
                self.outbox.append((s.key, p.encode(self.trial.start[s.index], s.protocol)))
        self.records.append(started)
        for s in self.slots:
            self._record_device(s)  # the hardware said before this trial, if any
        self.trials_done = number
        self.records.append(self.progress())
        return number

    def stop(self, now_s: float, reason: str = "STOP pressed") -> None:
        """STOP: every terminal's motors off now. Sent at once, never through the emulated delay."""
        if self.state is S.CLOSED:
            raise RoomError("the room is closed")
        frame = p.encode(p.Stop(reason))
        for s in self.slots:
            if s.key is not None:
                self.outbox.append((s.key, frame))
        self.autostart = False
        if self.trial is not None:
            self.trial.stop_sent_s = now_s
            self._finish(now_s, "stopped")
            self._go(E.STOPPED)

    def pause(self, now_s: float) -> None:
        """The therapist pauses: the running trial ends as "paused" (it will be repeated), the
        motors hold zero, and trials start again only when asked."""
        if self.trial is None:
            raise RoomError("no trial is running")
        self.autostart = False
        self._finish(now_s, "paused")
        self._go(E.THERAPIST_PAUSED)

    def run_plan(self) -> None:
        """Start: the plan runs by itself from here (each next trial after the rest)."""
        self.autostart = True
        self.held_between_phases = False

    def close(
        self,
        now_s: float,
        reason: str = "closed by the therapist",
        code: p.ErrorCode = "room_closed",
    ) -> None:
        """Close the room (STOP first if a trial runs); every connection ends with ``code``
        ("redirect": the room lives on at another cluster node, connect again)."""
        if self.state is S.CLOSED:
            return
        if self.trial is not None:
            self.stop(now_s, reason)
        self._go(E.CLOSED)
        self.closed_reason = reason
        err, close_code = p.encode(p.Error(code, reason)), p.CLOSE_CODES[code]
        for s in self.slots:
            if s.key is not None:
                self.to_close.append((s.key, close_code, err))
                s.key = None
        for v in self.viewers:
            self.to_close.append((v, close_code, err))
        self.viewers.clear()

    # -- time ------------------------------------------------------------------------------------

    def next_due(self) -> float | None:
        return self.relay.next_due()

    def poll(self, now_s: float) -> None:
        """Move relayed packets that are due to the outbox."""
        self.relay.poll(now_s, self.slots, self.outbox)

    def tick(self, now_s: float) -> None:
        cfg = self.config
        for s in self.slots:
            if s.dropped_at_s is not None and now_s - s.dropped_at_s > cfg.reconnect_window_s:
                self.on_leave(s.index, now_s)
        trial = self.trial
        if trial is not None:
            for frame in trial.advance(now_s):
                self._broadcast(frame)
            if now_s - trial.last_flush_s >= FLUSH_PERIOD_S:
                self._flush(now_s)
            if trial.done:
                self._finish(now_s, "complete")
                self._go(E.TRIAL_COMPLETED)
        elif (
            self.autostart
            and self.state in (S.READY, S.RESULTS)
            and self.all_present
            and self.phase is not None
            and not self._answers_coming()
            and (self.last_trial_end_s is None or now_s - self.last_trial_end_s >= cfg.rest_s)
        ):
            # The loop waits for the answers of open patient screens only: the demo runs with
            # none, and a closed screen keeps its questionnaire for when it is opened again.
            self.start_trial(now_s, skip_questionnaires=True)
        if self.viewers and now_s - self._last_view_s >= VIEW_PERIOD_S:
            self._last_view_s = now_s
            frame = orjson.dumps(self.view_frame(now_s))
            for v in self.viewers:
                self.outbox.append((v, frame))

    # -- questionnaires --------------------------------------------------------------------------

    def check_answer(self, phase: str, slot: int) -> None:
        """May ``slot`` answer the questionnaire of ``phase`` now? ``QuestionnaireRefused`` (a
        phase this room has not ended, or already answered) if not; nothing changes."""
        self.plan.check_answer(phase, slot)

    def answered(self, phase: str, slot: int) -> None:
        """``slot``'s questionnaire after ``phase`` was stored."""
        self.plan.answer(phase, slot)
        self.records.append(self.progress())

    # -- internals -------------------------------------------------------------------------------

    def _answers_coming(self) -> bool:
        """Does a patient screen that is open still owe a questionnaire?"""
        screens = self.screens_open()
        return any(screens[s] for _i, slots in self.plan.waiting() for s in slots)

    def _flush(self, now_s: float) -> None:
        if self.trial is not None:
            self.records.extend(flush_ops(self.id, self.trial, now_s))

    def _finish(self, now_s: float, status: EndStatus) -> None:
        trial = self.trial
        assert trial is not None
        self._flush(now_s)
        room_m, user_m = finish_metrics(trial, self.slots)
        self.records.append(TrialEnded(self.id, trial.number, now_s, status, room_m, user_m))
        end = p.encode(p.End(trial.number, status))
        for s in self.slots:
            if s.key is not None:
                self.outbox.append((s.key, end))
        self.last_result = room_views.result(trial, status, room_m, user_m)
        self.trial = None
        self.last_trial_end_s = now_s
        if status != "complete":
            return  # a stopped, paused or aborted trial is repeated: the plan did not move
        if self.plan.trial_completed(trial.phase):
            self._broadcast(phase_end_frame(trial, room_m))
            if self.autostart and self.config.pause_between_phases and not self.plan.finished:
                self.autostart = False
                self.held_between_phases = True
        self.records.append(self.progress())

    def _broadcast_event(self, kind: str, slot: int) -> None:
        self._broadcast(event_frame(kind, self.trial, slot))

    def _broadcast(self, frame: bytes) -> None:
        for s in self.slots:
            if s.key is not None:
                self.outbox.append((s.key, frame))
        for v in self.viewers:
            self.outbox.append((v, frame))

    # -- views ---------------------------------------------------------------------------------

    def view_frame(self, now_s: float) -> dict[str, Any]:
        """What a viewer draws (``server.room_views.view_frame``)."""
        return room_views.view_frame(self, now_s)

    def status(self, now_s: float) -> dict[str, Any]:
        """The room as the API and the lobby show it (``server.room_views.status``)."""
        return room_views.status(self, now_s)
