"""What a room hands to the records: one frozen dataclass per operation, and their union.

A room is sans-IO, so it cannot write the records itself; it appends these to ``Room.records``
and the hub's records writer (one DB thread, in order) applies them with ``match``. Typed fields
rather than a kind string and a payload: a field added, renamed or reordered is caught by mypy in
both the room and the writer instead of shifting values silently. Times are server-clock seconds;
the writer turns them into wall-clock dates for the records.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any, Literal, TypeAlias

from server.records import FrameRow, TrialDevice

#: A metric's value as the records take it (None: not available).
MetricValue: TypeAlias = float | int | None
Metrics: TypeAlias = dict[str, MetricValue]
#: How a trial ended: ``server.records.FINISHED_STATUSES`` ("aborted": its room failed).
EndStatus: TypeAlias = Literal["complete", "stopped", "paused", "aborted"]


@dataclass(frozen=True, slots=True)
class TrialStarted:
    """A trial began (its countdown did): the records get a 'running' trial."""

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
    started_s: float  # server clock
    patients: tuple[str | None, ...]  # patient code per slot (None: no patient assigned)
    phase: str
    #: What the trial actually ran (server.config.RoomConfig.channel / .deadband, after the
    #: room's rule for terminals that do not all speak wire protocol 2).
    channel: str = "gain"
    deadband: bool = False


@dataclass(frozen=True, slots=True)
class LogAppended:
    """Terminal state packets received since the last flush, as one block of the trial log:
    ``server.records.log_block``'s format (rows × the 11 LogRow fields as little-endian float64,
    in the order received), which the records store as they are."""

    room_id: str
    number: int
    block: bytes


@dataclass(frozen=True, slots=True)
class FramesAppended:
    """Referee ticks since the last flush."""

    room_id: str
    number: int
    rows: tuple[FrameRow, ...]


@dataclass(frozen=True, slots=True)
class DeviceReported:
    """Which hardware one slot of a running trial renders on (its agent said, or had said)."""

    room_id: str
    number: int
    device: TrialDevice


@dataclass(frozen=True, slots=True)
class TrialEnded:
    """A trial ended with its results; ``user_metrics[slot]`` are that slot's."""

    room_id: str
    number: int
    ended_s: float  # server clock
    status: EndStatus
    room_metrics: Mapping[str, MetricValue]
    user_metrics: Sequence[Mapping[str, MetricValue]]


@dataclass(frozen=True, slots=True)
class TrialFlushed:
    """The trial's log and frames up to ``flushed_s`` were handed over (the ops before this one):
    a trial the server does not live to finish is recorded as aborted at this time."""

    room_id: str
    number: int
    flushed_s: float  # server clock


@dataclass(frozen=True, slots=True)
class ProgressSaved:
    """Where the room's session stands changed: ``number`` trials started so far, and the
    session plan's position (``server.trial_run.SessionPlan.snapshot``). What a restarted server
    or an adopting cluster node reopens the room from."""

    room_id: str
    number: int
    plan: Mapping[str, Any]


RecordOp: TypeAlias = (
    TrialStarted
    | LogAppended
    | FramesAppended
    | DeviceReported
    | TrialEnded
    | TrialFlushed
    | ProgressSaved
)

__all__ = [
    "DeviceReported",
    "EndStatus",
    "FramesAppended",
    "LogAppended",
    "MetricValue",
    "Metrics",
    "ProgressSaved",
    "RecordOp",
    "TrialEnded",
    "TrialFlushed",
    "TrialStarted",
]
