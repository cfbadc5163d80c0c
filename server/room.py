"""A room: its lifecycle, its terminals, the relay between them and the referee. Sans-IO.

Theory of operation. The aiohttp shell (``server.hub``) owns the sockets and the clock; it calls the
room's hooks with the server time and drains three outputs after each call:

* ``outbox`` — ``(connection key, frame bytes)`` to send, in order;
* ``to_close`` — ``(connection key, close code, Error frame)`` connections to end;
* ``records`` — typed record operations (``server.record_ops``) for the trial records,
  applied in order by the shell's DB thread.

Hooks follow Colyseus's vocabulary: :meth:`on_join` (a terminal's hello was accepted),
:meth:`on_drop` (its socket went away unplanned; the slot is held for the reconnect window),
:meth:`on_reconnect` (it came back in time), :meth:`on_leave` (gone for good). The relay delays each
directed link i→j by the room's emulated profile (``game.latency.Link``); :meth:`poll` hands out
what is due and :meth:`next_due` says when to call it next. :meth:`tick` (100 Hz) advances the
referee, ends trials, runs the autostart loop and expires reconnect windows.

The lifecycle is the table :data:`TRANSITIONS`, keyed by state and :class:`RoomEvent`;
:func:`next_state` refuses anything not in it.
"""

from __future__ import annotations

import math
import statistics
from dataclasses import dataclass, field
from enum import Enum, StrEnum
from typing import Any

import orjson

from game import protocol as p
from game.conditions import Condition
from game.latency import Link
from game.trajectory import make_trajectory
from server.config import Phase, RoomConfig
from server.record_ops import (
    EndStatus,
    FramesAppended,
    LogAppended,
    Metrics,
    RecordOp,
    TrialEnded,
    TrialStarted,
)
from server.records import FrameRow, LogRow
from server.referee import Referee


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


#: Partner packets due within this of now go out in the same batch: the event loop's timers
#: resolve to ~1 ms anyway, and batching keeps one timer per room instead of one per packet.
RELAY_BATCH_S = 0.0005
#: Viewers get the referee's state at this rate (docs/design.md §6: 30–60 Hz).
VIEW_PERIOD_S = 1.0 / 30.0
#: Trial records are handed to the DB thread this often: a crash loses at most this much.
FLUSH_PERIOD_S = 1.0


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

    @property
    def present(self) -> bool:
        return self.key is not None


@dataclass
class Trial:
    number: int
    phase: Phase
    start: list[p.Start]  # one per slot
    t0_s: float
    #: One referee per game: a shared one in co-op phases, one per slot in solo phases.
    referees: list[Referee]
    #: The slots of each game (parallel to ``referees``).
    games: list[list[int]]
    hands: list[float]
    log: list[LogRow] = field(default_factory=list)
    last_flush_s: float = 0.0
    stop_sent_s: float | None = None

    @property
    def solo(self) -> bool:
        return len(self.games) > 1 or self.phase.condition is Condition.SOLO

    def game_of(self, slot: int) -> tuple[Referee, int]:
        """The referee that judges ``slot`` and the slot's index inside that game."""
        if len(self.referees) == 1:
            return self.referees[0], slot
        return self.referees[slot], 0

    @property
    def done(self) -> bool:
        return all(r.done for r in self.referees)


class Room:
    def __init__(self, room_id: str, config: RoomConfig, now_s: float, link_seed: int = 0) -> None:
        self.id = room_id
        self.config = config
        self.state = RoomState.CREATED
        self.created_s = now_s
        self.slots = [Slot(i) for i in range(config.users)]
        self.viewers: set[int] = set()
        self.outbox: list[tuple[int, bytes]] = []
        self.to_close: list[tuple[int, int, bytes]] = []
        self.records: list[RecordOp] = []
        self.trial: Trial | None = None
        #: Trials started so far (the next trial's number is this + 1).
        self.trials_done = 0
        self.phases = config.phases()
        self.phase_index = 0
        #: Complete trials in the current phase (stopped or paused ones are repeated).
        self.phase_complete = 0
        self.last_trial_end_s: float | None = None
        self.last_result: dict[str, Any] | None = None
        #: The autostart loop runs until a STOP (a therapist's STOP must not be undone by a timer).
        self.autostart = config.autostart
        self.closed_reason = ""
        n = config.users
        self._links: dict[tuple[int, int], Link[bytes]] = {
            (i, j): Link(config.link_profile(i, j), link_seed * 1000 + i * 10 + j)
            for i in range(n)
            for j in range(n)
            if i != j
        }
        self._zero_delay = {
            k: lk.profile.delay_ms == 0 and lk.profile.jitter_ms == 0 and lk.profile.loss == 0
            for k, lk in self._links.items()
        }
        #: Every link 0 ms: nothing ever waits in a link, so there is never a relay timer to set.
        self._all_zero = all(self._zero_delay.values())
        self._last_view_s = -math.inf
        self._go(E.OPENED)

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
        self, slot: int, key: int, now_s: float, client: str = "", device: str = ""
    ) -> None:
        """A terminal's hello was accepted for ``slot``. Joining a held slot is a reconnect."""
        if self.state is S.CLOSED:
            raise RoomError("the room is closed")
        s = self.slots[slot]
        if s.key is not None and s.key != key:
            # The same slot connected again (e.g. the agent restarted): the newer one wins.
            self.to_close.append(
                (s.key, 4000, p.encode(p.Error("replaced", "this slot connected again elsewhere")))
            )
        was_dropped = s.dropped_at_s is not None
        s.key = key
        s.client, s.device = client, device
        if was_dropped:
            self.on_reconnect(slot, now_s)
        else:
            s.ever_joined = True
            self._presence_changed()

    def on_reconnect(self, slot: int, now_s: float) -> None:
        s = self.slots[slot]
        s.dropped_at_s = None
        s.reconnects += 1
        self._event_to_all("partner_back", slot)
        if self.trial is not None and s.key is not None:
            # Rejoin the running trial: same number, same t0; the agent resumes at game time now.
            self.outbox.append((s.key, p.encode(self.trial.start[slot])))
        self._presence_changed()

    def on_drop(self, slot: int, key: int, now_s: float) -> None:
        """The terminal's socket closed without a goodbye. Its slot is held for reconnecting."""
        s = self.slots[slot]
        if s.key != key:
            return  # an old, replaced connection closing: nothing to do
        s.key = None
        s.dropped_at_s = now_s
        self._event_to_all("partner_dropped", slot)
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
        game_t = msg.t - trial.t0_s
        referee, index = trial.game_of(slot)
        referee.observe(index, msg.bx, msg.bv, msg.f)
        trial.hands[slot] = msg.x
        trial.log.append(
            LogRow(
                slot, msg.seq, msg.t, game_t, now_s, msg.x, msg.v, msg.bx, msg.bv, msg.f, msg.flags
            )
        )
        if self.config.users == 1 or trial.solo:
            return  # a solo game: nobody to relay to
        frame = p.encode_partner(slot, msg, now_s)
        for j, other in enumerate(self.slots):
            if j == slot:
                continue
            if self._zero_delay[(slot, j)]:
                if other.key is not None:
                    self.outbox.append((other.key, frame))
            else:
                self._links[(slot, j)].send(now_s, frame)

    def on_report(self, slot: int, msg: p.Report, now_s: float) -> None:
        d = {
            "loop_p50_ms": msg.loop_p50_ms,
            "loop_p99_ms": msg.loop_p99_ms,
            "loop_max_ms": msg.loop_max_ms,
            "late_ticks": msg.late_ticks,
            "link_delay_ms": msg.link_delay_ms if msg.link_delay_ms >= 0 else None,
            "rtt_ms": msg.rtt_ms if msg.rtt_ms >= 0 else None,
            "flags": msg.flags,
            "enabled": msg.enabled,
            "t_s": now_s,
        }
        s = self.slots[slot]
        s.report = d
        if self.trial is not None:
            s.reports.append(d)

    def on_stopped(self, slot: int, msg: p.Stopped, now_s: float) -> None:
        self.slots[slot].stopped_ack_s = msg.t

    def add_viewer(self, key: int) -> None:
        if self.state is S.CLOSED:
            raise RoomError("the room is closed")
        self.viewers.add(key)

    def remove_viewer(self, key: int) -> None:
        self.viewers.discard(key)

    # -- therapist actions -----------------------------------------------------------------------

    @property
    def phase(self) -> Phase | None:
        """The current phase of the session plan (None once the plan is complete)."""
        return self.phases[self.phase_index] if self.phase_index < len(self.phases) else None

    def start_trial(self, now_s: float) -> int:
        """Begin the next trial of the current phase (countdown first). Returns its number."""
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
        cfg = self.config
        self._go(E.TRIAL_STARTED)
        number = self.trials_done + 1
        traj_seed = cfg.seed + number - 1
        target = make_trajectory(cfg.trajectory, traj_seed, cfg.seconds + 5.0)
        t0 = now_s + cfg.countdown_s
        x0 = target.position(0.0)
        n = cfg.users
        solo = phase.condition is Condition.SOLO
        # In a solo phase each terminal plays alone: a one-user world (slot 0 of 1), no partners,
        # its own referee; otherwise one shared game of all n.
        starts = [
            p.Start(
                number,
                t0,
                cfg.seconds,
                phase.condition.value,
                1 if solo else n,
                0 if solo else i,
                cfg.resistance_n,
                cfg.predictor,
                cfg.trajectory,
                traj_seed,
                x0,
            )
            for i in range(n)
        ]
        games = [[i] for i in range(n)] if solo else [list(range(n))]
        referees = [
            Referee(len(g), target, cfg.seconds, cfg.resistance_n, traj_seed) for g in games
        ]
        self.trial = Trial(number, phase, starts, t0, referees, games, [x0] * n, last_flush_s=now_s)
        for s in self.slots:
            s.stopped_ack_s = None
            s.reports = []
            if s.key is not None:
                self.outbox.append((s.key, p.encode(starts[s.index])))
        self.records.append(
            TrialStarted(
                room_id=self.id,
                number=number,
                condition=phase.condition.value,
                resistance_n=cfg.resistance_n,
                predictor=cfg.predictor,
                latency_profile=cfg.latency_label(),
                users=n,
                seconds=cfg.seconds,
                trajectory=cfg.trajectory,
                trajectory_seed=traj_seed,
                started_s=now_s,
                patients=tuple(cfg.patient(i) for i in range(n)),
                phase=phase.name,
            )
        )
        self.trials_done = number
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

    def resume_autostart(self) -> None:
        self.autostart = self.config.autostart

    def close(self, now_s: float, reason: str = "closed by the therapist") -> None:
        if self.state is S.CLOSED:
            return
        if self.trial is not None:
            self.stop(now_s, reason)
        self._go(E.CLOSED)
        self.closed_reason = reason
        err = p.encode(p.Error("room_closed", reason))
        for s in self.slots:
            if s.key is not None:
                self.to_close.append((s.key, 4001, err))
                s.key = None
        for v in self.viewers:
            self.to_close.append((v, 4001, err))
        self.viewers.clear()

    # -- time ------------------------------------------------------------------------------------

    def next_due(self) -> float | None:
        if self._all_zero:
            return None
        due = [t for lk in self._links.values() if (t := lk.next_arrival()) is not None]
        return min(due) if due else None

    def poll(self, now_s: float) -> None:
        """Move relayed packets that are due to the outbox."""
        limit = now_s + RELAY_BATCH_S
        for (_i, j), link in self._links.items():
            if link.in_flight:
                key = self.slots[j].key
                for frame in link.deliver(limit):
                    if key is not None:
                        self.outbox.append((key, frame))

    def tick(self, now_s: float) -> None:
        cfg = self.config
        for s in self.slots:
            if s.dropped_at_s is not None and now_s - s.dropped_at_s > cfg.reconnect_window_s:
                self.on_leave(s.index, now_s)
        trial = self.trial
        if trial is not None:
            game_t = now_s - trial.t0_s
            for referee, slots in zip(trial.referees, trial.games, strict=True):
                for ev in referee.advance(game_t):
                    self._broadcast(
                        p.encode(
                            p.Event(
                                ev.kind,
                                trial.number,
                                ev.score,
                                ev.caught,
                                ev.dropped,
                                slots[0] if len(slots) == 1 else -1,
                            )
                        )
                    )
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
            and (self.last_trial_end_s is None or now_s - self.last_trial_end_s >= cfg.rest_s)
        ):
            self.start_trial(now_s)
        if self.viewers and now_s - self._last_view_s >= VIEW_PERIOD_S:
            self._last_view_s = now_s
            frame = orjson.dumps(self.view_frame(now_s))
            for v in self.viewers:
                self.outbox.append((v, frame))

    # -- internals -------------------------------------------------------------------------------

    def _flush(self, now_s: float) -> None:
        trial = self.trial
        if trial is None:
            return
        trial.last_flush_s = now_s
        if trial.log:
            self.records.append(LogAppended(self.id, trial.number, tuple(trial.log)))
            trial.log = []
        # Solo phases have one referee per slot; their frames are recorded one game after the
        # other (a frame row has no slot: the per-slot log rows carry each terminal's motion).
        frames = [f for r in trial.referees for f in r.take_frames()]
        if frames:
            rows = tuple(
                FrameRow(f.game_t_s, f.target_x_m, f.box_x_m, f.caught, f.dropped) for f in frames
            )
            self.records.append(FramesAppended(self.id, trial.number, rows))

    def _finish(self, now_s: float, status: EndStatus) -> None:
        trial = self.trial
        assert trial is not None
        self._flush(now_s)
        room_m, user_m = self._metrics(trial)
        for s in self.slots:
            lat = [r["loop_p99_ms"] for r in s.reports]
            delay = [r["link_delay_ms"] for r in s.reports if r["link_delay_ms"] is not None]
            user_m[s.index]["loop_p99_ms"] = max(lat) if lat else None
            user_m[s.index]["link_delay_ms"] = statistics.fmean(delay) if delay else None
            user_m[s.index]["packets"] = s.packets
        self.records.append(TrialEnded(self.id, trial.number, now_s, status, room_m, user_m))
        end = p.encode(p.End(trial.number, status))
        for s in self.slots:
            if s.key is not None:
                self.outbox.append((s.key, end))
        self.last_result = {
            "trial": trial.number,
            "phase": trial.phase.name,
            "status": status,
            "room": room_m,
            "users": user_m,
        }
        self.trial = None
        self.last_trial_end_s = now_s
        if status == "complete":
            self.phase_complete += 1
            phase = trial.phase
            if phase.trials and self.phase_complete >= phase.trials:
                score = room_m.get("score") or 0.0
                caught, dropped = int(room_m.get("caught") or 0), int(room_m.get("dropped") or 0)
                self._broadcast(
                    p.encode(p.Event("phase_end", trial.number, score, caught, dropped))
                )
                self.phase_index += 1
                self.phase_complete = 0

    @staticmethod
    def _metrics(trial: Trial) -> tuple[Metrics, list[Metrics]]:
        """Room and per-user metrics. A shared game's score is every user's score; in a solo
        phase each user has their own game, and the room's metrics are means over the games."""
        results = [r.metrics() for r in trial.referees]
        n = sum(len(g) for g in trial.games)
        users: list[Metrics] = [{} for _ in range(n)]
        for (room_m, user_m), slots in zip(results, trial.games, strict=True):
            for k, slot in enumerate(slots):
                users[slot] = {**user_m[k], "score": room_m["score"]}
                if len(slots) == 1:
                    users[slot]["tracking_mae_cm"] = room_m.get("tracking_mae_cm")
        if len(results) == 1:
            return results[0][0], users
        room: Metrics = {}
        for key in results[0][0]:
            vals = [r[0].get(key) for r in results]
            nums = [v for v in vals if isinstance(v, int | float)]
            if key in ("caught", "dropped"):
                room[key] = sum(nums)
            else:
                room[key] = statistics.fmean(nums) if nums and len(nums) == len(vals) else None
        return room, users

    def _event_to_all(self, kind: str, slot: int) -> None:
        trial = self.trial
        f = trial.referees[0].field if trial and len(trial.referees) == 1 else None
        msg = p.Event(
            kind,
            trial.number if trial else 0,
            f.score if f else 0.0,
            f.caught if f else 0,
            f.dropped if f else 0,
            slot,
        )
        self._broadcast(p.encode(msg))

    def _broadcast(self, frame: bytes) -> None:
        for s in self.slots:
            if s.key is not None:
                self.outbox.append((s.key, frame))
        for v in self.viewers:
            self.outbox.append((v, frame))

    def view_frame(self, now_s: float) -> dict[str, Any]:
        """What a viewer draws: the referee's state (the ``frame`` message of docs/web.md)."""
        trial = self.trial
        phase = trial.phase if trial else self.phase
        d: dict[str, Any] = {
            "type": "frame",
            "t": now_s,
            "state": self.state.value,
            "phase": phase.name if phase else None,
            "phase_index": self.phase_index,
            "phases": len(self.phases),
            "terminals": [
                {"slot": s.index, "connected": s.present, "flags": s.report.get("flags", 0)}
                for s in self.slots
            ],
        }
        if trial is None:
            last = self.last_result
            d["last"] = (
                {
                    "trial": last["trial"],
                    "status": last["status"],
                    "score": last["room"].get("score"),
                }
                if last
                else None
            )
            return d
        game_t = now_s - trial.t0_s
        first = trial.referees[0]
        games = []
        for ref, slots in zip(trial.referees, trial.games, strict=True):
            box_x, _ = ref.box()
            f = ref.field
            games.append(
                {
                    "slots": slots,
                    "box_x": box_x,
                    "items": [list(it) for it in f.items],
                    "score": f.score,
                    "caught": f.caught,
                    "dropped": f.dropped,
                }
            )
        replicas = (
            first.replicas if len(trial.referees) == 1 else [r.replicas[0] for r in trial.referees]
        )
        d.update(
            condition=trial.phase.condition.value,
            trial=trial.number,
            game_t=game_t,
            seconds=first.seconds,
            countdown_s=max(0.0, -game_t),
            target_x=first.target.position(max(0.0, first.game_t_s)),
            replicas=replicas,
            hands=list(trial.hands),
            games=games,
            box_x=games[0]["box_x"],
            score=games[0]["score"],
        )
        return d

    def status(self, now_s: float) -> dict[str, Any]:
        """The room as the API and the lobby show it."""
        trial = self.trial
        return {
            "id": self.id,
            "name": self.config.name,
            "state": self.state.value,
            "config": self.config.to_json(),
            "trials_done": self.trials_done,
            "autostart": self.autostart,
            "plan": [ph.to_json() for ph in self.phases],
            "phase_index": self.phase_index,
            "phase": self.phase.name if self.phase else None,
            "phase_complete": self.phase_complete,
            "trial": (
                {
                    "number": trial.number,
                    "phase": trial.phase.name,
                    "game_t_s": now_s - trial.t0_s,
                    "countdown_s": max(0.0, trial.t0_s - now_s),
                    "score": statistics.fmean(r.field.score for r in trial.referees),
                }
                if trial
                else None
            ),
            "last_result": self.last_result,
            "terminals": [
                {
                    "slot": s.index,
                    "connected": s.present,
                    "dropped_s_ago": (now_s - s.dropped_at_s) if s.dropped_at_s else None,
                    "client": s.client,
                    "device": s.device,
                    "packets": s.packets,
                    "reconnects": s.reconnects,
                    "report": s.report,
                    "stopped_ack_s": s.stopped_ack_s,
                }
                for s in self.slots
            ],
            "viewers": len(self.viewers),
        }
