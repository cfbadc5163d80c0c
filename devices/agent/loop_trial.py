"""One trial of the agent's loop: what :class:`~devices.agent.haptic_loop.HapticLoop` runs, and
how a server ``start`` becomes one.

:func:`build_trial` reads the server's start as this terminal's share of a
:class:`~game.trial_plan.TrialPlan`, has the driver prepare the device for it (placed at the
start position, or where the target is now for a late join), builds the terminal on that device
behind a wall-clock slew limit, and makes the one-terminal
:class:`~devices.trial_session.TrialSession` that the loop's ticks step. It decides nothing
about the loop's safety state: the loop calls it once it has taken the start, and a start it
cannot build is refused there.
"""

from __future__ import annotations

from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Final

from devices.agent import messages as m
from devices.agent.driver import DeviceDriver, TrialSetup
from devices.agent.trial_log import TrialRecorder
from devices.safety import WallClockSlew
from devices.terminal import PlanPair, Terminal
from devices.trial_session import Rig, TrialSession
from game.deadband import DeadbandParams
from game.passivity import ROOM_CHANNELS
from game.protocol import Start
from game.state import TerminalState
from game.trial_plan import TrialPlan
from predictors.model_file import ModelBundle
from predictors.registry import check_predictor

_tuple_new = tuple.__new__
#: A start received this long after game time 0 is a late join (the handle is placed where the
#: target is now), not a countdown that the message merely overtook.
JOIN_AFTER_S: Final = 0.05
#: Partner packets waiting for their tick (normally none: they are handed over at the next
#: tick); bounds the queue if a burst arrives during a long stall.
PENDING_MAX: Final = 512


@dataclass
class LoopTrial:
    start: Start
    terminal: Terminal
    #: The one-terminal trial session: deliver → terminal step → the driver's world moves.
    session: TrialSession[Rig]
    recorder: TrialRecorder | None
    #: The terminal's device, its commands slew-limited in wall-clock time (catch-up ticks).
    guard: WallClockSlew
    #: Whether the terminal's safety layer currently has the link (mirrors ``HapticLoop``).
    link_ok: bool = True
    #: True while game time is in [0, seconds): the terminal is rendering.
    stepping: bool = False
    #: (local time read, packet on game time, its ILMP plans if the network process made them).
    pending: deque[tuple[float, TerminalState, PlanPair | None]] = field(
        default_factory=lambda: deque(maxlen=PENDING_MAX)
    )


def same_trial(a: Start, b: Start) -> bool:
    """A re-sent start of one trial: the protocol promises the same number and the same t0."""
    return a.trial == b.trial and abs(a.t0 - b.t0) < 1e-6


def partner_state(msg: m.PartnerWire, t0_s: float) -> TerminalState:
    """A ``partner`` message as the terminal takes it: its send time moved onto game time.

    Its fields are used as they come: the server's frame was validated and its numbers typed
    (an integer where a float is meant made a float) by ``game.protocol.decode`` in the network
    process, and the message's shape holds them (no per-field conversion in the 1 kHz loop).
    """
    _tag, slot, seq, t, x, v, bx, bv, f, flags, e, _plans = msg  # by position: a plain tuple
    # TerminalState(slot, seq, t − t0, x, v, bx, bv, f, flags, e), built as the NamedTuple's
    # __new__ builds it, without that Python-level call (per packet).
    return _tuple_new(TerminalState, (slot, seq, t - t0_s, x, v, bx, bv, f, flags, e))


def start_from_wire(msg: m.StartWire) -> Start:
    """A ``start`` message off the pipe as the game's :class:`~game.protocol.Start`."""
    _tag, trial, t0, seconds, condition, users, slot, r_n, pred, traj, seed, x0, ch, db = msg
    return Start(
        trial=trial, t0=t0, seconds=seconds, condition=condition, users=users, slot=slot,
        resistance_n=r_n, predictor=pred, trajectory=traj, trajectory_seed=seed, x0=x0,
        channel=ch, deadband=db,
    )  # fmt: skip


def build_trial(
    driver: DeviceDriver,
    s: Start,
    g_now: float,
    now_s: float,
    *,
    model: Callable[[], ModelBundle],
    stopped: bool,
    record: bool,
    room: str,
    device_text: str,
) -> LoopTrial:
    """The trial of start ``s`` at game time ``g_now`` (local time ``now_s``), ready to tick.

    ``model`` loads the ILMP's model (called only for that predictor); ``stopped``: a STOP hit
    this trial already, so its terminal is built stopped; ``record``: keep the trial's 1 kHz
    log, its metadata naming ``room`` and ``device_text``.
    """
    plan = TrialPlan.from_start(s)
    condition = plan.condition
    predictor = check_predictor(s.predictor)
    if s.channel not in ROOM_CHANNELS:
        # A room runs one of these; anything else (the benchmarks' unprotected "none" among
        # them) is refused rather than rendered on a person's arm.
        raise ValueError(f"unknown channel {s.channel!r}; a room runs one of {ROOM_CHANNELS}")
    joining = g_now > JOIN_AFTER_S
    target = plan.target()
    x_place = target.position(g_now) if joining else s.x0
    device = driver.prepare(TrialSetup(s.trial, s.slot, x_place, plan, target))
    device.command_force(0.0)
    guard = WallClockSlew(device, now_s)
    # A late joiner's box replica starts under its own handle; the sync terms (eq. 3) pull
    # it to the partners' replicas, instead of a coupling spring stretched across the rail.
    x0_box = device.read().position_m if joining else s.x0
    terminal = Terminal(
        s.slot,
        s.users,
        guard,
        plan.world_params(),
        condition,
        predictor,
        x0_m=x0_box,
        target=target,
        model=model() if predictor == "ilmp" else None,
        channel=s.channel,
        deadband=DeadbandParams.for_predictor(predictor) if s.deadband else None,
    )
    if stopped:
        terminal.stop()  # STOP latches for the trial it hit
    recorder = None
    if record:
        recorder = TrialRecorder(
            len(terminal.remotes),
            {
                "room": room,
                "trial": s.trial,
                "slot": s.slot,
                "users": s.users,
                "condition": condition.value,
                "predictor": predictor,
                "trajectory": s.trajectory,
                "trajectory_seed": s.trajectory_seed,
                "t0_s": s.t0,
                "seconds": s.seconds,
                "resistance_n": s.resistance_n,
                "x0_m": s.x0,
                "channel": s.channel,
                "deadband": s.deadband,
                "device": device_text,
                "end_reason": "",
                "partner_slots": list(terminal.remotes),
            },
        )
    # The server's start is this trial's reset: the session steps the rig just built.
    session = TrialSession.of(Rig([terminal], [driver]))
    return LoopTrial(s, terminal, session, recorder, guard)
