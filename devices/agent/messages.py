"""The vocabulary between the agent's two processes: one NamedTuple per message, over a Pipe.

Each message is a NamedTuple whose first field is its tag (``Link(LINK, ok=True)``), so the
sender's fields are checked by mypy and the layout of every message is written down once, here.
On the pipe a message travels as the plain tuple it is (``tuple(msg)``): a NamedTuple would pickle
with a reference to its class, 4.5× as slow to pickle and 3× to unpickle as the same plain tuple
(measured: 6.4 µs against 1.4 µs for a ``State``), and the bytes on the pipe stay what they were
before these classes existed. A receiver therefore gets a plain tuple, typed by its shape
(:data:`ToLoopWire`, :data:`FromLoopWire`): it matches on the tag (``match msg[0]: case LINK:``,
which mypy narrows to the one shape) and unpacks the fields by position. Tests build each
message by keyword and check what the receiver did with every field, so a reordered field
cannot go unnoticed.

A send + receive costs ~5 µs, so even 200 partner packets a second are noise next to the 1 kHz
loop. Times are seconds; ``local`` means this machine's ``time.monotonic()`` (one clock for both
processes), ``server`` the server clock.

Network process → loop process (:data:`ToLoop`): :class:`Hb`, :class:`Welcome`, :class:`Offset`,
:class:`Link`, :class:`Start`, :class:`Partner`, :class:`End`, :class:`Stop`, :class:`Quit`.
Loop process → network process (:data:`FromLoop`): :class:`Ready`, :class:`State`,
:class:`Stopped`, :class:`Report`, :class:`Ended`, :class:`Summary`, :class:`Status`,
:class:`Hardware`.
"""

from __future__ import annotations

from typing import Final, Literal, NamedTuple, Never

from predictors.ilmp import PlanWire

HB: Final = "hb"
WELCOME: Final = "welcome"
OFFSET: Final = "offset"
LINK: Final = "link"
START: Final = "start"
PARTNER: Final = "partner"
END: Final = "end"
STOP: Final = "stop"
QUIT: Final = "quit"

READY: Final = "ready"
STATE: Final = "state"
STOPPED: Final = "stopped"
REPORT: Final = "report"
ENDED: Final = "ended"
SUMMARY: Final = "summary"
STATUS: Final = "status"
HARDWARE: Final = "hardware"


# -- network process → loop process -------------------------------------------------------------
class Hb(NamedTuple):
    """A heartbeat, at least every 50 ms; any message counts as one."""

    tag: Literal["hb"]


class Welcome(NamedTuple):
    """The server welcomed this terminal."""

    tag: Literal["welcome"]
    room: str
    slot: int
    users: int


class Offset(NamedTuple):
    """Server clock − local clock: coarse from the welcome, then from the pings' pongs."""

    tag: Literal["offset"]
    offset_s: float


class Link(NamedTuple):
    """The server connection went down (False) or a new one was welcomed (True)."""

    tag: Literal["link"]
    ok: bool


class Start(NamedTuple):
    """A trial: the fields of ``game.protocol.Start``, in its order (a test holds them equal)."""

    tag: Literal["start"]
    trial: int
    t0: float
    seconds: float
    condition: str
    users: int
    slot: int
    resistance_n: float
    predictor: str
    trajectory: str
    trajectory_seed: int
    x0: float
    channel: str
    deadband: bool


class Partner(NamedTuple):
    """A partner's state: ``game.protocol.Partner`` without the server's receive time."""

    tag: Literal["partner"]
    slot: int
    seq: int
    #: When the partner sent it, on the server clock.
    t: float
    x: float
    v: float
    bx: float
    bv: float
    f: float
    flags: int
    #: The partner's hand energy (J, cumulative; 0 on a version-1 link).
    e: float
    #: The ILMP's (proxy, box) plans for this packet, made in the network process
    #: (:mod:`devices.agent.partner_plans`); None when the trial's predictor is not the ILMP.
    plans: tuple[PlanWire, PlanWire] | None


#: Where a partner message off the pipe holds its plans (read in the 1 kHz loop by index).
PARTNER_PLANS_AT: Final = 11


class End(NamedTuple):
    """The server ended a trial."""

    tag: Literal["end"]
    trial: int
    reason: str


class Stop(NamedTuple):
    """STOP: motors off now."""

    tag: Literal["stop"]
    reason: str


class Quit(NamedTuple):
    """Motors off, save the logs, send :class:`Summary`, exit 0."""

    tag: Literal["quit"]


# -- loop process → network process -------------------------------------------------------------
class Ready(NamedTuple):
    """The loop is warmed up and ticking."""

    tag: Literal["ready"]
    pid: int


class State(NamedTuple):
    """This terminal's state on the server clock; the network process renumbers ``seq`` per link."""

    tag: Literal["state"]
    seq: int
    t: float
    x: float
    v: float
    bx: float
    bv: float
    f: float
    flags: int
    #: The hand energy put into the shared box so far (J; game.passivity.HandPort).
    e: float


class Stopped(NamedTuple):
    """The ack of a STOP: the server time the motors went off."""

    tag: Literal["stopped"]
    t: float


class Report(NamedTuple):
    """About once a second: how the loop and the link are doing (the network adds ``rtt_ms``)."""

    tag: Literal["report"]
    loop_p50_ms: float
    loop_p99_ms: float
    loop_max_ms: float
    late_ticks: int
    #: Mean age of the partners' packets on arrival; −1 if none.
    link_delay_ms: float
    flags: int
    #: Motors enabled right now.
    enabled: bool


class Ended(NamedTuple):
    """A trial ended locally (its log is being written)."""

    tag: Literal["ended"]
    trial: int
    reason: str


class Summary(NamedTuple):
    """The whole run's lateness, sent on the way out."""

    tag: Literal["summary"]
    p50_ms: float
    p99_ms: float
    max_ms: float
    ticks: int
    late_ticks: int
    overruns: int
    skipped_ticks: int
    #: The real-time grant, e.g. "real-time: SCHED_FIFO 80, memory locked, cpu 1".
    realtime: str


class Status(NamedTuple):
    """A line for the operator: the loop never writes to stderr itself (a stalled terminal
    would block the 1 kHz loop on a print)."""

    tag: Literal["status"]
    text: str
    warning: bool


class Hardware(NamedTuple):
    """Which hardware this terminal's device is, once it is armed for a trial (and again if it
    changes): for the trial's records (``devices.interface.HardwareId``)."""

    tag: Literal["hardware"]
    device_id: str
    serial_number: str
    firmware: str
    calibrated: str


#: What the network process sends (built as these classes).
ToLoop = Hb | Welcome | Offset | Link | Start | Partner | End | Stop | Quit
#: What the loop process sends.
FromLoop = Ready | State | Stopped | Report | Ended | Summary | Status | Hardware

# -- what a receiver gets off the pipe: each message's plain-tuple shape ------------------------
# Each class above is a subtype of its shape, so a receiver typed with these takes both, and
# mypy rejects reading a field by attribute from what is, at run time, a plain tuple. A test
# holds every shape equal to its class's fields.
HbWire = tuple[Literal["hb"]]
WelcomeWire = tuple[Literal["welcome"], str, int, int]
OffsetWire = tuple[Literal["offset"], float]
LinkWire = tuple[Literal["link"], bool]
StartWire = tuple[
    Literal["start"], int, float, float, str, int, int, float, str, str, int, float, str, bool
]  # fmt: skip
PartnerWire = tuple[
    Literal["partner"], int, int, float, float, float, float, float, float, int, float,
    tuple[PlanWire, PlanWire] | None,
]  # fmt: skip
EndWire = tuple[Literal["end"], int, str]
StopWire = tuple[Literal["stop"], str]
QuitWire = tuple[Literal["quit"]]
ReadyWire = tuple[Literal["ready"], int]
StateWire = tuple[Literal["state"], int, float, float, float, float, float, float, int, float]
StoppedWire = tuple[Literal["stopped"], float]
ReportWire = tuple[Literal["report"], float, float, float, int, float, int, bool]
EndedWire = tuple[Literal["ended"], int, str]
SummaryWire = tuple[Literal["summary"], float, float, float, int, int, int, int, str]
StatusWire = tuple[Literal["status"], str, bool]
HardwareWire = tuple[Literal["hardware"], str, str, str, str]

#: What the loop process receives.
ToLoopWire = (
    HbWire | WelcomeWire | OffsetWire | LinkWire | StartWire | PartnerWire | EndWire | StopWire
    | QuitWire
)  # fmt: skip
#: What the network process receives.
FromLoopWire = (
    ReadyWire | StateWire | StoppedWire | ReportWire | EndedWire | SummaryWire | StatusWire
    | HardwareWire
)  # fmt: skip
#: Any message on the pipe, either way, as it arrives.
Msg = ToLoopWire | FromLoopWire


def unhandled(msg: Never) -> None:
    """The ``case _`` of a receiver's ``match``: mypy proves it unreachable (every tag handled);
    at run time a message of another tag is ignored, as it always was, not raised over."""
