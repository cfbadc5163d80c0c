"""What the records hand out: the record types, the trial statuses, the questionnaire items.

Plain frozen dataclasses and NamedTuples, no database in sight, so callers (hub, API, tests) can
build and compare them freely.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, NamedTuple

from game.passivity import ROOM_CHANNELS
from game.trial_metrics import MOVEMENT_KEYS

TRIAL_STATUSES: tuple[str, ...] = ("running", "complete", "stopped", "paused", "aborted")
FINISHED_STATUSES: tuple[str, ...] = tuple(s for s in TRIAL_STATUSES if s != "running")
#: A trial's haptic channel (schema v9): the delay gain schedule or the passivity layer (the
#: game's list, which a therapist picks from).
TRIAL_CHANNELS: tuple[str, ...] = ROOM_CHANNELS

#: The questionnaire items, in the paper's order (Methods, "Questionnaire").
QUESTIONNAIRE_ITEMS: tuple[str, ...] = (
    "engagement",
    "haptic_realism",
    "cooperation_difficulty",
    "cooperation_realism",
)


#: The per-user movement metrics (schema v4; issue 14 item 5), by their metric names: the median
#: SPARC and LDLJ over the trial's movements, movement time (s), speed peaks per second, hand over
#: target path length, peak speed (m/s) and the number of movements the medians are over
#: (game.movement.MovementMetrics). Trials recorded before version 4 have them as NULL.
MOVEMENT_METRICS: tuple[str, ...] = MOVEMENT_KEYS


class RecordsError(Exception):
    """Something the caller asked for cannot be recorded or found; the message says why."""


class RecordsConflict(RecordsError):
    """What the caller asked to record is already recorded (e.g. a second answer to one
    questionnaire); nothing was changed."""


@dataclass(frozen=True)
class Therapist:
    id: int
    username: str
    password_hash: str
    created_s: float
    #: "therapist" or "admin" (schema version 7).
    role: str = "therapist"

    @property
    def is_admin(self) -> bool:
        return self.role == "admin"


#: The roles an account can have (schema version 7's check).
ROLES: tuple[str, ...] = ("therapist", "admin")


@dataclass(frozen=True)
class AuditEntry:
    """One audit log row (schema version 7): who did what to which, from where, and the answer.
    ``id`` is 0 until stored."""

    t_s: float
    actor: str
    action: str
    target: str
    address: str
    status: int
    detail: str = ""
    id: int = 0


@dataclass(frozen=True)
class Patient:
    id: int
    code: str
    therapist_id: int | None
    notes: str
    created_s: float


@dataclass(frozen=True)
class RoomRecord:
    id: str
    name: str
    config: dict[str, Any]
    therapist_id: int | None
    created_s: float
    closed_s: float | None


@dataclass(frozen=True)
class TokenRecord:
    room_id: str
    role: str
    slot: int
    expires_s: float


@dataclass(frozen=True)
class OpenRoomRecord:
    """A room the records say is still open, with what reopening it needs (schema v6): its
    config, its join tokens (hash → record, unexpired), the trials it has started (the highest
    of its saved progress and its recorded trials' numbers) and its session plan's position."""

    room: RoomRecord
    trials_done: int
    plan: dict[str, Any]
    tokens: dict[str, TokenRecord]


@dataclass(frozen=True)
class TrialRecord:
    id: int
    room_id: str
    number: int
    condition: str
    resistance_n: float
    predictor: str
    latency_profile: str
    users: int
    seconds: float
    trajectory: str
    trajectory_seed: int
    started_s: float
    ended_s: float | None
    status: str  # one of TRIAL_STATUSES
    patients: tuple[str | None, ...]  # patient code per slot (None = no patient assigned)
    phase: str = "training"  # the session plan's phase (schema v2)
    #: What the trial ran (schema v9): "gain" (the delay gain schedule) or "passivity" (the
    #: passivity layer), and whether the state stream had the perceptual deadband. Trials
    #: recorded before version 9 read "gain" and False.
    channel: str = "gain"
    deadband: bool = False


class TrialDevice(NamedTuple):
    """The hardware one slot of a trial ran on (schema v3)."""

    slot: int
    #: The board's model ("haptinet-linear-v1"), or "sim" for the simulated terminal.
    device_id: str
    #: Its serial number ("" when it has none).
    serial_number: str
    #: Its firmware version ("1.0.0"), or the simulation's description.
    firmware: str
    #: The ISO date of the calibration the agent loaded ("" when none was).
    calibrated: str


class LogRow(NamedTuple):
    """One 100 Hz terminal state packet as the server received it."""

    slot: int
    seq: int
    t_s: float
    game_t_s: float
    rx_s: float
    x_m: float
    v_m_s: float
    box_x_m: float
    box_v_m_s: float
    force_n: float
    flags: int


class FrameRow(NamedTuple):
    """One referee tick (100 Hz)."""

    game_t_s: float
    target_x_m: float
    box_x_m: float
    caught: int
    dropped: int
