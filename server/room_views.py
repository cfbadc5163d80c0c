"""What a room looks like from outside, as JSON data: the viewers' ``frame`` message
(docs/web.md) and the status the API, the lobby and the dashboard show. Pure functions of a room
and the server time; they change nothing.
"""

from __future__ import annotations

import statistics
from typing import TYPE_CHECKING, Any

from game import protocol as p

if TYPE_CHECKING:
    from server.record_ops import EndStatus, Metrics
    from server.room import Room
    from server.trial_run import Trial


def view_frame(room: Room, now_s: float) -> dict[str, Any]:
    """What a viewer draws: the referee's state (the ``frame`` message of docs/web.md)."""
    trial = room.trial
    phase = trial.phase if trial else room.phase
    d: dict[str, Any] = {
        "type": "frame",
        "t": now_s,
        "state": room.state.value,
        "phase": phase.name if phase else None,
        "phase_index": room.plan.index,
        "phases": len(room.plan.phases),
        "session": room.plan.position(trial, room.last_result),
        "terminals": [
            {"slot": s.index, "connected": s.present, "flags": s.report.get("flags", 0)}
            for s in room.slots
        ],
    }
    if trial is None:
        last = room.last_result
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


def status(room: Room, now_s: float) -> dict[str, Any]:
    """The room as the API and the lobby show it."""
    trial = room.trial
    return {
        "id": room.id,
        "name": room.config.name,
        "state": room.state.value,
        "config": room.config.to_json(),
        "trials_done": room.trials_done,
        "autostart": room.autostart,
        "held_between_phases": room.held_between_phases,
        "plan": [ph.to_json() for ph in room.plan.phases],
        "phase_index": room.plan.index,
        "phase": room.phase.name if room.phase else None,
        "phase_complete": room.plan.complete,
        "session": room.plan.position(trial, room.last_result),
        "trial": (
            {
                "number": trial.number,
                "phase": trial.phase.name,
                "game_t_s": now_s - trial.t0_s,
                "countdown_s": max(0.0, trial.t0_s - now_s),
                "score": statistics.fmean(r.field.score for r in trial.referees),
                # What the terminals run (the room's settings, or the paper's channel when a
                # terminal speaks only protocol 1), and the states each sent so far.
                "channel": trial.start[0].channel,
                "deadband": trial.start[0].deadband,
                "states": list(trial.states),
            }
            if trial
            else None
        ),
        "last_result": room.last_result,
        "terminals": [
            {
                "slot": s.index,
                "connected": s.present,
                "dropped_s_ago": (now_s - s.dropped_at_s) if s.dropped_at_s else None,
                "client": s.client,
                "device": s.device,
                # Which hardware it said it renders on (None until its first trial armed it).
                "hardware": _hardware(s.hardware),
                "packets": s.packets,
                # The wire protocol its connection speaks (1: no passivity layer, no deadband).
                "protocol": s.protocol,
                "reconnects": s.reconnects,
                "report": s.report,
                "stopped_ack_s": s.stopped_ack_s,
                # The physiological streams its agent found and those it did not (issue 18).
                "physio": s.physio,
            }
            for s in room.slots
        ],
        "viewers": len(room.viewers),
        "patient_screens": room.screens_open(),
    }


def summary(room: Room) -> dict[str, Any]:
    """A live room's entry in the dashboards' room list (and in the cluster directory): the
    fields of :func:`status` the list shows. Read straight from the room, not through
    :func:`status`, because it is computed for every room four times a second
    (server.dash_events.ListingWatch); a change of any field is pushed to the dashboards."""
    return {
        "name": room.config.name,
        "state": room.state.value,
        "users": room.config.users,
        "condition": room.config.condition.value,
        "trials_done": room.trials_done,
        "phase": room.phase.name if room.phase else None,
    }


def report(msg: p.Report, now_s: float) -> dict[str, Any]:
    """A terminal's latest ``report`` as the room keeps it and the status shows it (None: the
    agent has no figure yet)."""
    return {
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


def result(
    trial: Trial, status: EndStatus, room_m: Metrics, user_m: list[Metrics]
) -> dict[str, Any]:
    """An ended trial as the status shows it until the next one ends (``last_result``)."""
    return {
        "trial": trial.number,
        "phase": trial.phase.name,
        "phase_index": trial.phase_index,
        "in_phase": trial.in_phase,
        "of": trial.phase.trials,
        "status": status,
        "room": room_m,
        "users": user_m,
    }


def _hardware(hw: p.Hardware | None) -> dict[str, str] | None:
    if hw is None:
        return None
    return {
        "device_id": hw.device_id,
        "serial_number": hw.serial_number,
        "firmware": hw.firmware,
        "calibrated": hw.calibrated,
    }
