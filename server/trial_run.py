"""A room's trial run: the session plan's phases, one trial's referees, its records and its
metrics. Sans-IO, like the room that drives it (``server.room``).

:func:`begin_trial` builds a trial of the current phase (its target, its ``start`` per slot, one
referee per game: a shared one in co-op phases, one per slot in solo phases) with the record of
its start; :meth:`Trial.observe` takes a terminal's state, :meth:`Trial.advance` steps the
referees to the server time, :func:`flush_ops` hands what was observed to the records and
:func:`finish_metrics` aggregates the referees' metrics with what the terminals reported.
:class:`SessionPlan` counts complete trials through the phases (baseline → training → post-test),
keeps who has answered each ended phase's questionnaire (one answer per phase and slot) and says
where the session is (:meth:`SessionPlan.position`, the ``session`` object of the status and of
the viewers' frame that the dashboard and the patient page both read).
"""

from __future__ import annotations

import statistics
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

from game import protocol as p
from game.conditions import Condition
from game.seeds import room_catch_field_seed, room_trajectory_seed
from game.trial_plan import trial_trajectory
from server.config import Phase, RoomConfig
from server.record_ops import (
    FramesAppended,
    LogAppended,
    Metrics,
    RecordOp,
    TrialFlushed,
    TrialStarted,
)
from server.records import FrameRow
from server.records.log_block import pack_row
from server.referee import Referee

if TYPE_CHECKING:
    from collections.abc import Mapping, Sequence

    from server.room import Slot

#: Trial records are handed to the DB thread this often: a crash loses at most this much.
FLUSH_PERIOD_S = 1.0


class SessionPlan:
    """Where a room is in its session plan: the phase, its complete trials so far, and the
    questionnaires asked after the phases that ended. This is the one source of truth the
    status, the dashboard and the patient page read (:meth:`position`)."""

    def __init__(self, phases: tuple[Phase, ...], users: int = 1) -> None:
        self.phases = phases
        self.users = users
        self.index = 0
        #: Complete trials in the current phase (stopped or paused ones are repeated).
        self.complete = 0
        #: Complete trials of each phase (the timeline's "done").
        self.done = [0] * len(phases)
        #: Per ended phase (by index): the slots that have answered its questionnaire.
        self.answered: dict[int, set[int]] = {}

    @property
    def current(self) -> Phase | None:
        """The current phase (None once the plan is complete)."""
        return self.phases[self.index] if self.index < len(self.phases) else None

    @property
    def finished(self) -> bool:
        return self.index >= len(self.phases)

    def trial_completed(self, phase: Phase) -> bool:
        """Count a trial of ``phase`` that ran to its end; True if that was the phase's last
        (the plan has moved on to the next phase, whose questionnaire is now asked)."""
        self.complete += 1
        self.done[self.index] += 1
        if phase.trials and self.complete >= phase.trials:
            self.answered[self.index] = set()
            self.index += 1
            self.complete = 0
            return True
        return False

    def snapshot(self) -> dict[str, Any]:
        """The plan's position as JSON data, for the records (:meth:`restore` reads it back)."""
        return {
            "index": self.index,
            "complete": self.complete,
            "done": list(self.done),
            "answered": {str(i): sorted(got) for i, got in self.answered.items()},
        }

    def restore(self, snapshot: Mapping[str, Any]) -> None:
        """Take up the position of a :meth:`snapshot` of this plan (a reopened room's). A
        snapshot that does not fit the plan (another plan's) raises ValueError: a room is never
        reopened at a position its plan does not have."""
        index, complete = int(snapshot["index"]), int(snapshot["complete"])
        done = [int(n) for n in snapshot["done"]]
        answered = {int(i): {int(s) for s in got} for i, got in snapshot["answered"].items()}
        if not 0 <= index <= len(self.phases) or len(done) != len(self.phases) or complete < 0:
            raise ValueError(f"a plan position {dict(snapshot)} that this plan does not have")
        if any(not 0 <= i < len(self.phases) for i in answered):
            raise ValueError(f"answers for phases this plan does not have: {answered}")
        self.index, self.complete, self.done, self.answered = index, complete, done, answered

    def phase_index_of(self, name: str) -> int | None:
        return next((i for i, ph in enumerate(self.phases) if ph.name == name), None)

    def check_answer(self, name: str, slot: int) -> int:
        """The index of the ended phase ``name`` whose questionnaire ``slot`` may answer now;
        :class:`QuestionnaireRefused` (with the sentence to show) if it may not."""
        i = self.phase_index_of(name)
        if i is None:
            names = ", ".join(ph.name for ph in self.phases)
            raise QuestionnaireRefused(
                "unknown", f"this room's plan has no phase {name!r} (its phases: {names})"
            )
        if i not in self.answered:
            raise QuestionnaireRefused(
                "unknown", f"the {name} phase has not ended yet: it is asked about once it has"
            )
        if not 0 <= slot < self.users:
            raise QuestionnaireRefused("unknown", f"this room has no slot {slot}")
        if slot in self.answered[i]:
            raise QuestionnaireRefused(
                "duplicate", f"slot {slot} has already answered the {name} questionnaire"
            )
        return i

    def answer(self, name: str, slot: int) -> None:
        """``slot``'s answers after phase ``name`` were stored (:meth:`check_answer` first)."""
        self.answered[self.check_answer(name, slot)].add(slot)

    def waiting(self) -> list[tuple[int, list[int]]]:
        """The ended phases whose questionnaire some slot has not answered: (index, slots)."""
        everyone = range(self.users)
        out = [(i, [s for s in everyone if s not in got]) for i, got in self.answered.items()]
        return [(i, slots) for i, slots in sorted(out) if slots]

    def position(self, trial: Trial | None, last: dict[str, Any] | None) -> dict[str, Any]:
        """Where the session is, as JSON: the timeline of phases (done / now / next), the trial
        within its phase (the running one, else the last one ended), what Start or Next runs
        next, the complete trials left, and the questionnaires still awaited."""
        limited = all(ph.trials for ph in self.phases)
        timeline = []
        for i, ph in enumerate(self.phases):
            state = "done" if i < self.index else "now" if i == self.index else "next"
            timeline.append({**ph.to_json(), "done": self.done[i], "state": state})
        shown: dict[str, Any] | None = None
        if trial is not None:
            shown = {
                "phase": trial.phase.name,
                "phase_index": trial.phase_index,
                "number": trial.in_phase,
                "of": trial.phase.trials,
                "status": "running",
            }
        elif last is not None:
            shown = {
                "phase": last["phase"],
                "phase_index": last["phase_index"],
                "number": last["in_phase"],
                "of": last["of"],
                "status": last["status"],
            }
        cur = self.current
        nxt = (
            None
            if cur is None or trial is not None
            else {
                "phase": cur.name,
                "phase_index": self.index,
                "condition": cur.condition.value,
                "number": self.complete + 1,
                "of": cur.trials,
            }
        )
        left = (
            sum(ph.trials for ph in self.phases[self.index :]) - self.complete if limited else None
        )
        questionnaires = [
            {
                "phase": self.phases[i].name,
                "phase_index": i,
                "condition": self.phases[i].condition.value,
                "answered": sorted(self.answered[i]),
                "waiting": slots,
            }
            for i, slots in self.waiting()
        ]
        return {
            "phases": timeline,
            "phase_index": self.index,
            "phase": cur.name if cur else None,
            "trial": shown,
            "next": nxt,
            "done": sum(self.done),
            "total": sum(ph.trials for ph in self.phases) if limited else None,
            "trials_left": left,
            "complete": self.finished,
            "stopped": trial is None and last is not None and last["status"] == "stopped",
            "questionnaires": questionnaires,
            "answered": {str(i): sorted(got) for i, got in self.answered.items()},
        }


class QuestionnaireRefused(Exception):
    """A questionnaire answer the room does not take: ``kind`` is "unknown" (no such ended phase
    or slot) or "duplicate" (already answered); the message is the sentence to show."""

    def __init__(self, kind: str, message: str) -> None:
        super().__init__(message)
        self.kind = kind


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
    #: The states received since the last flush, as the trial log's block (server.records.
    #: log_block: 11 float64 a state in LogRow's field order), so a packet costs one pack and one
    #: append, and no object is kept per row.
    log: bytearray = field(default_factory=bytearray)
    last_flush_s: float = 0.0
    stop_sent_s: float | None = None
    #: The phase's index in the plan and this trial's number within the phase (1-based; a
    #: stopped or paused trial's re-run has the same number).
    phase_index: int = 0
    in_phase: int = 1
    #: States received per slot while the game ran (game time in [0, seconds)): the relay's
    #: packet count, which shows what the deadband saves.
    states: list[int] = field(default_factory=list)

    def __post_init__(self) -> None:
        if not self.states:
            self.states = [0] * len(self.hands)

    @property
    def passivity(self) -> bool:
        """The trial runs the passivity layer (its partner frames carry the hand energy): what
        its starts say."""
        return bool(self.start) and self.start[0].channel == "passivity"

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

    def observe(self, slot: int, msg: p.State, now_s: float) -> None:
        """A terminal's state, received at ``now_s``: to its game's referee and the trial log."""
        game_t = msg.t - self.t0_s
        referee, index = self.game_of(slot)
        if 0.0 <= game_t < referee.seconds:
            self.states[slot] += 1
        referee.observe(index, msg.bx, msg.bv, msg.f)
        referee.observe_hand(index, game_t, msg.x)
        self.hands[slot] = msg.x
        # LogRow's fields in its order: slot, seq, t_s, game_t_s, rx_s, x_m, v_m_s, box_x_m,
        # box_v_m_s, force_n, flags. The ints are exact as float64 (the protocol bounds every
        # number by 2^53); the records check the whole block when they write it.
        self.log += pack_row(
            slot, msg.seq, msg.t, game_t, now_s, msg.x, msg.v, msg.bx, msg.bv, msg.f, msg.flags
        )

    def advance(self, now_s: float) -> list[bytes]:
        """Step every referee to the game time of ``now_s``: the ``event`` frames (catches and
        misses) for everyone in the room, in order."""
        out: list[bytes] = []
        game_t = now_s - self.t0_s
        for referee, slots in zip(self.referees, self.games, strict=True):
            for ev in referee.advance(game_t):
                out.append(
                    p.encode(
                        p.Event(
                            ev.kind,
                            self.number,
                            ev.score,
                            ev.caught,
                            ev.dropped,
                            slots[0] if len(slots) == 1 else -1,
                        )
                    )
                )
        return out


def event_frame(kind: str, trial: Trial | None, slot: int) -> bytes:
    """An ``event`` about ``slot`` (a partner dropped or came back) with the shared game's score
    so far (zero between trials, and in solo phases of several games: no one shared score)."""
    f = trial.referees[0].field if trial and len(trial.referees) == 1 else None
    msg = p.Event(
        kind,
        trial.number if trial else 0,
        f.score if f else 0.0,
        f.caught if f else 0,
        f.dropped if f else 0,
        slot,
    )
    return p.encode(msg)


def phase_end_frame(trial: Trial, room_m: Metrics) -> bytes:
    """The ``phase_end`` event after a phase's last trial, with that trial's room metrics."""
    score = room_m.get("score") or 0.0
    caught, dropped = int(room_m.get("caught") or 0), int(room_m.get("dropped") or 0)
    return p.encode(p.Event("phase_end", trial.number, score, caught, dropped))


def begin_trial(
    room_id: str,
    number: int,
    phase: Phase,
    cfg: RoomConfig,
    now_s: float,
    *,
    channel: str = "gain",
    deadband: bool = False,
) -> tuple[Trial, TrialStarted]:
    """Trial ``number`` of ``phase``, its countdown starting at ``now_s``, and its start record.
    ``channel`` and ``deadband``: what the terminals run (the room's settings, or the paper's
    channel when a terminal speaks only protocol 1)."""
    traj_seed = room_trajectory_seed(cfg.seed, number)
    target = trial_trajectory(cfg.trajectory, traj_seed, cfg.seconds)
    t0 = now_s + cfg.countdown_s
    x0 = target.position(0.0)
    n = cfg.users
    solo = phase.condition is Condition.SOLO
    if solo:
        # Nobody feels anyone: no coupling to keep passive, no partner to spare packets, and
        # the records keep every 10-ms state.
        channel, deadband = "gain", False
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
            channel,
            deadband,
        )
        for i in range(n)
    ]
    games = [[i] for i in range(n)] if solo else [list(range(n))]
    field_seed = room_catch_field_seed(traj_seed)
    referees = [Referee(len(g), target, cfg.seconds, cfg.resistance_n, field_seed) for g in games]
    trial = Trial(
        number,
        phase,
        starts,
        t0,
        referees,
        games,
        [x0] * n,
        last_flush_s=now_s,
    )
    started = TrialStarted(
        room_id=room_id,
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
        channel=channel,
        deadband=deadband,
    )
    return trial, started


def flush_ops(room_id: str, trial: Trial, now_s: float) -> list[RecordOp]:
    """The log rows and referee frames gathered since the last flush, as record operations."""
    ops: list[RecordOp] = []
    trial.last_flush_s = now_s
    if trial.log:
        ops.append(LogAppended(room_id, trial.number, bytes(trial.log)))
        trial.log = bytearray()
    # Solo phases have one referee per slot; their frames are recorded one game after the
    # other (a frame row has no slot: the per-slot log rows carry each terminal's motion).
    frames = [f for r in trial.referees for f in r.take_frames()]
    if frames:
        rows = tuple(
            FrameRow(f.game_t_s, f.target_x_m, f.box_x_m, f.caught, f.dropped) for f in frames
        )
        ops.append(FramesAppended(room_id, trial.number, rows))
    if ops:
        ops.append(TrialFlushed(room_id, trial.number, now_s))
    return ops


def finish_metrics(trial: Trial, slots: Sequence[Slot]) -> tuple[Metrics, list[Metrics]]:
    """The ended trial's room and per-user metrics: the referees' (:func:`aggregate_metrics`)
    with each terminal's own reports (worst loop p99, mean link delay, packets)."""
    room_m, user_m = aggregate_metrics(trial)
    for s in slots:
        lat = [r["loop_p99_ms"] for r in s.reports]
        delay = [r["link_delay_ms"] for r in s.reports if r["link_delay_ms"] is not None]
        user_m[s.index]["loop_p99_ms"] = max(lat) if lat else None
        user_m[s.index]["link_delay_ms"] = statistics.fmean(delay) if delay else None
        user_m[s.index]["packets"] = s.packets
        seconds = trial.game_of(s.index)[0].seconds
        user_m[s.index]["states_per_s"] = trial.states[s.index] / seconds
    return room_m, user_m


def aggregate_metrics(trial: Trial) -> tuple[Metrics, list[Metrics]]:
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
