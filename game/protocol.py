"""The HaptiNet wire protocol, versions 1 and 2: messages, encoding, validation. Pure: no I/O, no
clock.

Theory of operation (the full description for implementers is ``docs/protocol.md``):

* Every message is one WebSocket **text** frame holding one compact JSON object with a ``"type"``
  key. Compact JSON through orjson was chosen over msgpack by measurement: a 100-Hz state packet
  encodes + decodes in 0.60 µs with orjson against 1.04 µs with msgpack (135 vs 96 bytes; the bytes
  do not matter at 100 Hz, the server's CPU does) — ``haptinet bench relay`` re-measures it.
* A client's first message is :class:`Hello` (protocol version and its token). The server answers
  :class:`Welcome` or :class:`Error` and closes.
* Times on the wire are seconds on the **server clock**. Clients estimate the offset of their own
  clock with :class:`Ping`/:class:`Pong` (see :mod:`game.clock_sync`) and stamp what they send.
* A terminal sends :class:`State` every T_net (10 ms). The server relays it to the room's other
  terminals as :class:`Partner`, adding the sender's slot and its own receive stamp; the sender's
  slot is never taken from the client.
* :class:`Start`, :class:`End` and :class:`Stop` are trial control; :class:`Event` carries game
  events. :class:`Stop` means motors off now.
* **Versions.** A client offers the newest version it speaks in its hello; the server answers
  with the newest both speak (:func:`negotiate`), and each side then encodes and decodes at that
  version. Version 2 adds fields and nothing else (each message's ``SINCE_V2``): the hand energy
  ``e`` in ``state`` and ``partner`` (the passivity layer's budget, docs/design.md §3.3) and the
  room's ``channel`` and ``deadband`` in ``start``. A version-1 connection never sees them and may
  not send them, so a version-1 peer works exactly as before.

Every decoding failure raises :class:`ProtocolError` with a machine-readable ``code`` and a
sentence for a person; the server sends both back in an :class:`Error` before it closes.

Why one module of ~600 lines: it is the one definition of the wire format; each message's fields,
the schema checks derived from them and the hand-written fast paths for ``state``/``partner``
must agree byte for byte, and are read and changed together.

>>> msg = decode(encode(Ping(id=7, t0=12.5)))
>>> msg
Ping(id=7, t0=12.5)
>>> decode(b'{"type":"ping","id":7,"t0":NaN}')  # doctest: +ELLIPSIS
Traceback (most recent call last):
...
game.protocol.ProtocolError: [malformed] not valid JSON: ...
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import asdict, dataclass, fields
from typing import Any, ClassVar, Final, Literal, get_type_hints

import orjson

from game.state import TerminalState

#: The newest version this code speaks (what a client offers, and a server's ceiling).
PROTOCOL_VERSION: Final = 2
#: The oldest version still spoken: version-1 agents and pages keep working (docs/protocol.md).
OLDEST_PROTOCOL_VERSION: Final = 1
#: Largest frame a client may send (bytes). A state packet is ~140 B; a hello well under 1 kB.
MAX_CLIENT_FRAME_BYTES: Final = 4096
#: Longest string field accepted from a client.
MAX_STRING_CHARS: Final = 512
#: |value| bound on every number from a client: beyond it a float is nonsense for this system
#: (metres, seconds, newtons) and an int would overflow other languages' int64.
MAX_ABS_NUMBER: Final = 2.0**53

ErrorCode = Literal[
    "malformed",  # not JSON, not an object, no type
    "unknown_type",
    "bad_field",  # missing, extra, wrong type, NaN/inf, out of range
    "too_big",
    "version",  # protocol version mismatch
    "auth",  # bad, expired or wrong-room token
    "unexpected",  # a valid message at the wrong time (e.g. state before hello)
    "flood",  # too many messages per second
    "room_closed",
    "replaced",  # the same slot connected again elsewhere
    "server_shutdown",
    "redirect",  # the room lives on another node of the cluster: reconnect to ``url``
    "unavailable",  # the room's node died and another is taking it over: try again shortly
]


#: The WebSocket close code that follows each ``error`` (docs/protocol.md, "Errors"; RFC 6455
#: §7.4: 1001 going away, 1002 protocol error, 1007 bad data, 1008 policy, 1009 too big, 1013 try
#: again later; 4000-4999 are ours).
CLOSE_CODES: Final[Mapping[ErrorCode, int]] = {
    "malformed": 1007,
    "unknown_type": 1008,
    "bad_field": 1007,
    "too_big": 1009,
    "version": 1002,
    "auth": 1008,
    "unexpected": 1008,
    "flood": 1008,
    "replaced": 4000,
    "room_closed": 4001,
    "server_shutdown": 1001,
    "redirect": 4002,
    "unavailable": 1013,
}


class ProtocolError(ValueError):
    def __init__(self, code: ErrorCode, message: str) -> None:
        super().__init__(f"[{code}] {message}")
        self.code: ErrorCode = code
        self.reason = message


# ---------------------------------------------------------------------------------------------
# Messages. ``TYPE`` is the wire tag; field names are the JSON keys.


@dataclass(frozen=True, slots=True)
class Hello:
    """Client → server, first message. ``token`` decides the role (terminal, patient, viewer)."""

    TYPE: ClassVar[str] = "hello"
    protocol: int
    token: str
    #: Free text naming the client program and version, for the lobby and the logs.
    client: str = ""
    #: Free text naming the device ("sim", "linear-robot sn 42", …).
    device: str = ""


@dataclass(frozen=True, slots=True)
class Welcome:
    """Server → client after a good hello."""

    TYPE: ClassVar[str] = "welcome"
    protocol: int
    room: str
    role: str  # "terminal" | "patient" | "viewer"
    slot: int  # terminal/patient slot 0..users-1; -1 for a viewer
    users: int
    #: Server clock at sending (a first, coarse clock estimate before any ping).
    t: float
    state_period_ms: float = 10.0


@dataclass(frozen=True, slots=True)
class State:
    """Terminal → server every T_net: the terminal's proxy P_ii, its box replica O_i, F_h, flags."""

    TYPE: ClassVar[str] = "state"
    seq: int
    t: float  # send time, server clock (s)
    x: float  # proxy position (m)
    v: float  # proxy velocity (m/s)
    bx: float  # box replica position (m)
    bv: float  # box replica velocity (m/s)
    f: float  # handle force (N)
    flags: int  # devices.safety.Flag bits
    #: Version 2: the energy the terminal's hand has put into the shared box so far (J,
    #: cumulative, never decreasing; game.passivity.HandPort). 0 from a terminal that does not
    #: account it.
    e: float = 0.0

    SINCE_V2: ClassVar[frozenset[str]] = frozenset({"e"})

    @classmethod
    def from_terminal_state(cls, s: TerminalState) -> State:
        return cls(
            s.seq,
            s.t_sent_s,
            s.proxy_x_m,
            s.proxy_v_m_s,
            s.box_x_m,
            s.box_v_m_s,
            s.handle_force_n,
            s.flags,
            s.energy_in_j,
        )


@dataclass(frozen=True, slots=True)
class Partner:
    """Server → terminal: a partner's :class:`State` with its slot and the server's receive time."""

    TYPE: ClassVar[str] = "partner"
    slot: int
    seq: int
    t: float
    x: float
    v: float
    bx: float
    bv: float
    f: float
    flags: int
    ts: float  # when the server received it (server clock)
    #: Version 2: the sender's hand energy (:attr:`State.e`).
    e: float = 0.0

    SINCE_V2: ClassVar[frozenset[str]] = frozenset({"e"})


@dataclass(frozen=True, slots=True)
class Ping:
    """Client → server: clock probe; ``t0`` is the client's clock at sending."""

    TYPE: ClassVar[str] = "ping"
    id: int
    t0: float


@dataclass(frozen=True, slots=True)
class Pong:
    """Server → client: ``t1`` server clock at receipt, ``t2`` at reply (NTP's four timestamps
    with the client's own receive time t3)."""

    TYPE: ClassVar[str] = "pong"
    id: int
    t0: float
    t1: float
    t2: float


@dataclass(frozen=True, slots=True)
class Report:
    """Terminal → server about once a second: how its 1 kHz loop and its link are doing."""

    TYPE: ClassVar[str] = "report"
    loop_p50_ms: float  # lateness of ticks against their deadlines, last report window
    loop_p99_ms: float
    loop_max_ms: float
    late_ticks: int  # ticks in the window more than 1 ms late (caught up with the measured dt)
    link_delay_ms: float  # mean measured age of partners' packets on arrival; -1 if none
    rtt_ms: float  # best recent ping round trip; -1 if none
    flags: int
    enabled: bool  # motors enabled right now


@dataclass(frozen=True, slots=True)
class Hardware:
    """Terminal → server once its device is armed for a trial (again after a reconnect, or if
    it changes): which hardware renders the forces, for the trial's records."""

    TYPE: ClassVar[str] = "hardware"
    device_id: str  # the board's model, or "sim"
    serial_number: str  # "" when it has none
    firmware: str  # major.minor.patch ("" for the simulation)
    calibrated: str  # the ISO date of the calibration the agent loaded; "" when none


@dataclass(frozen=True, slots=True)
class Stopped:
    """Terminal → server: acknowledges :class:`Stop`; ``t`` is when the motors went off."""

    TYPE: ClassVar[str] = "stopped"
    t: float


@dataclass(frozen=True, slots=True)
class Start:
    """Server → terminal: a trial. Game time 0 is server clock ``t0``; every terminal builds the
    same target from (trajectory, trajectory_seed) and runs its coupling from receipt."""

    TYPE: ClassVar[str] = "start"
    trial: int
    t0: float
    seconds: float
    condition: str  # "solo" | "visual" | "haptic"
    users: int
    slot: int
    resistance_n: float
    predictor: str  # "nmp" | "cvmp" | "ilmp"
    trajectory: str  # "multisine" | "strokes"
    trajectory_seed: int
    x0: float  # target position at game time 0: where the handle should start
    #: Version 2: how the remote couplings meet a long delay, "gain" (the delay gain schedule,
    #: docs/design.md §3.2) or "passivity" (the paper's gains held passive, §3.3).
    channel: str = "gain"
    #: Version 2: send a state only when a partner could feel the change (§3.4).
    deadband: bool = False

    SINCE_V2: ClassVar[frozenset[str]] = frozenset({"channel", "deadband"})


@dataclass(frozen=True, slots=True)
class End:
    """Server → terminal: the trial is over; hold the motors at zero until the next start."""

    TYPE: ClassVar[str] = "end"
    trial: int
    reason: str  # "complete" | "stopped" | "paused" | "aborted"


@dataclass(frozen=True, slots=True)
class Stop:
    """Server → terminal: motors off **now** (a therapist's STOP). Only a new start re-arms."""

    TYPE: ClassVar[str] = "stop"
    reason: str


@dataclass(frozen=True, slots=True)
class Event:
    """Server → clients: a game or room event (catch, miss, partner_dropped, partner_back, …)."""

    TYPE: ClassVar[str] = "event"
    kind: str
    trial: int
    score: float
    caught: int
    dropped: int
    slot: int = -1


@dataclass(frozen=True, slots=True)
class Error:
    """Server → client, just before it closes the connection."""

    TYPE: ClassVar[str] = "error"
    #: Optional fields left out of the JSON when empty (clients written before ``url`` existed
    #: see exactly the frame they always saw).
    OMIT_EMPTY: ClassVar[frozenset[str]] = frozenset({"url"})
    code: str
    message: str
    #: For ``redirect``: the WebSocket URL of the node that hosts the room.
    url: str = ""


Message = (
    Hello
    | Welcome
    | State
    | Partner
    | Ping
    | Pong
    | Report
    | Hardware
    | Stopped
    | Start
    | End
    | Stop
    | Event
    | Error
)
MESSAGE_TYPES: Final[tuple[type[Any], ...]] = (
    Hello,
    Welcome,
    State,
    Partner,
    Ping,
    Pong,
    Report,
    Hardware,
    Stopped,
    Start,
    End,
    Stop,
    Event,
    Error,
)
#: What a client may send; anything else from a client is ``unexpected``.
CLIENT_MESSAGES: Final[frozenset[str]] = frozenset(
    {Hello.TYPE, State.TYPE, Ping.TYPE, Report.TYPE, Hardware.TYPE, Stopped.TYPE}
)


# ---------------------------------------------------------------------------------------------
# Validation tables, built once from the dataclasses.

_Kind = Literal["int", "float", "str", "bool"]


@dataclass(frozen=True)
class _Schema:
    cls: type[Any]
    names: tuple[str, ...]
    kinds: tuple[_Kind, ...]
    required: frozenset[str]


def _schema(cls: type[Any]) -> _Schema:
    hints = get_type_hints(cls)
    kinds: list[_Kind] = []
    for f in fields(cls):
        t = hints[f.name]
        kind: _Kind
        if t is bool:
            kind = "bool"
        elif t is int:
            kind = "int"
        elif t is float:
            kind = "float"
        elif t is str:
            kind = "str"
        else:  # pragma: no cover - a programming error caught by the tests at import
            raise TypeError(f"{cls.__name__}.{f.name}: unsupported wire type {t!r}")
        kinds.append(kind)
    names = tuple(f.name for f in fields(cls))
    required = frozenset(
        f.name
        for f in fields(cls)
        if f.default is f.default_factory  # both MISSING
    )
    return _Schema(cls, names, tuple(kinds), required)


_SCHEMAS: Final[dict[str, _Schema]] = {c.TYPE: _schema(c) for c in MESSAGE_TYPES}
#: Each message's fields that version 1 does not have.
_SINCE_V2: Final[dict[str, frozenset[str]]] = {
    c.TYPE: getattr(c, "SINCE_V2", frozenset()) for c in MESSAGE_TYPES
}


def negotiate(offered: int) -> int | None:
    """The version a connection runs when its client offers ``offered`` (the newest it speaks):
    the newest both sides speak, or None when the client is older than anything spoken here."""
    if offered < OLDEST_PROTOCOL_VERSION:
        return None
    return min(offered, PROTOCOL_VERSION)


def _check(name: str, kind: _Kind, value: Any) -> Any:
    if kind == "float":
        # JSON has one number type: accept an integer where a float is meant, never a bool.
        if type(value) is float:
            if not math.isfinite(value) or abs(value) > MAX_ABS_NUMBER:
                raise ProtocolError("bad_field", f"{name} must be a finite number, got {value!r}")
            return value
        if type(value) is int:
            if abs(value) > MAX_ABS_NUMBER:
                raise ProtocolError("bad_field", f"{name} is out of range: {value!r}")
            return float(value)
        raise ProtocolError("bad_field", f"{name} must be a number, got {_kind_of(value)}")
    if kind == "int":
        if type(value) is not int:
            raise ProtocolError("bad_field", f"{name} must be an integer, got {_kind_of(value)}")
        if abs(value) > MAX_ABS_NUMBER:
            raise ProtocolError("bad_field", f"{name} is out of range: {value!r}")
        return value
    if kind == "str":
        if type(value) is not str:
            raise ProtocolError("bad_field", f"{name} must be a string, got {_kind_of(value)}")
        if len(value) > MAX_STRING_CHARS:
            raise ProtocolError("bad_field", f"{name} is longer than {MAX_STRING_CHARS} chars")
        return value
    if type(value) is not bool:
        raise ProtocolError("bad_field", f"{name} must be true or false, got {_kind_of(value)}")
    return value


def _kind_of(value: Any) -> str:
    if value is None:
        return "null"
    return {
        bool: "a boolean",
        int: "an integer",
        float: "a number",
        str: "a string",
        list: "an array",
        dict: "an object",
    }.get(type(value), type(value).__name__)


def encode(msg: Message, version: int = PROTOCOL_VERSION) -> bytes:
    """One compact JSON object, ``type`` first, as protocol ``version`` has it (a version-1 peer
    gets no version-2 field). Raises ValueError on a non-finite float (a bug: the sender must
    never put NaN on the wire)."""
    d: dict[str, Any] = {"type": msg.TYPE}
    d.update(asdict(msg))
    if version < 2:
        for key in _SINCE_V2[msg.TYPE]:
            del d[key]
    for key in getattr(msg, "OMIT_EMPTY", ()):
        if d.get(key) == "":
            del d[key]
    for key, value in d.items():
        if type(value) is float and not math.isfinite(value):
            raise ValueError(f"refusing to encode non-finite {msg.TYPE}.{key}={value!r}")
    return orjson.dumps(d)


def encode_state(sender_state: TerminalState, version: int = PROTOCOL_VERSION) -> bytes:
    """Fast path for the 100-Hz packet (same bytes as
    ``encode(State.from_terminal_state(s), version)``)."""
    s = sender_state
    d = {
        "type": "state",
        "seq": s.seq,
        "t": s.t_sent_s,
        "x": s.proxy_x_m,
        "v": s.proxy_v_m_s,
        "bx": s.box_x_m,
        "bv": s.box_v_m_s,
        "f": s.handle_force_n,
        "flags": s.flags,
    }
    if version >= 2:
        d["e"] = s.energy_in_j
    return orjson.dumps(d)


def encode_partner(slot: int, msg: State, ts: float, version: int = PROTOCOL_VERSION) -> bytes:
    """Fast path for the relayed packet: the same bytes as
    ``encode(Partner(slot, *fields of msg but e, ts, msg.e), version)``. ``msg`` came through
    :func:`decode`, so its numbers are finite; ``ts`` is the server clock."""
    if not math.isfinite(ts):
        raise ValueError(f"refusing to encode non-finite partner.ts={ts!r}")
    d = {
        "type": "partner",
        "slot": slot,
        "seq": msg.seq,
        "t": msg.t,
        "x": msg.x,
        "v": msg.v,
        "bx": msg.bx,
        "bv": msg.bv,
        "f": msg.f,
        "flags": msg.flags,
        "ts": ts,
    }
    if version >= 2:
        d["e"] = msg.e
    return orjson.dumps(d)


_STATE_KEYS_V2: Final = frozenset(("type", *_SCHEMAS[State.TYPE].names))
_STATE_KEYS: Final = _STATE_KEYS_V2 - State.SINCE_V2
_M: Final = MAX_ABS_NUMBER
_new_state = object.__new__
_set = object.__setattr__


def _fast_state(obj: dict[str, Any], version: int) -> State | None:
    """The 100-Hz ``state`` frame, fully validated in one pass: exactly the nine keys (ten at
    version 2, whose ``e`` is a float ≥ 0), ints that are ints, floats that are floats,
    everything within ±2^53 (orjson never yields NaN or inf, and a chained comparison is False
    for them anyway). None means "not the common case": the general path then decides, with its
    precise error message (or accepts an integer where a float is meant)."""
    keys = obj.keys()
    if keys == _STATE_KEYS:
        e = 0.0
    elif version >= 2 and keys == _STATE_KEYS_V2:
        e = obj["e"]
        if type(e) is not float or not 0.0 <= e <= _M:
            return None
    else:
        return None
    seq = obj["seq"]
    flags = obj["flags"]
    t = obj["t"]
    x = obj["x"]
    v = obj["v"]
    bx = obj["bx"]
    bv = obj["bv"]
    f = obj["f"]
    if (
        type(seq) is int
        and type(flags) is int
        and type(t) is float
        and type(x) is float
        and type(v) is float
        and type(bx) is float
        and type(bv) is float
        and type(f) is float
        and -_M <= seq <= _M
        and -_M <= flags <= _M
        and -_M <= t <= _M
        and -_M <= x <= _M
        and -_M <= v <= _M
        and -_M <= bx <= _M
        and -_M <= bv <= _M
        and -_M <= f <= _M
    ):
        # A frozen slots dataclass: set the fields the way its own __init__ does, minus the
        # per-keyword call overhead.
        msg: State = _new_state(State)
        _set(msg, "seq", seq)
        _set(msg, "t", t)
        _set(msg, "x", x)
        _set(msg, "v", v)
        _set(msg, "bx", bx)
        _set(msg, "bv", bv)
        _set(msg, "f", f)
        _set(msg, "flags", flags)
        _set(msg, "e", e)
        return msg
    return None


def decode(
    data: bytes | str, max_bytes: int = MAX_CLIENT_FRAME_BYTES, version: int = PROTOCOL_VERSION
) -> Message:
    """Parse and validate one frame of protocol ``version`` (a version-2 field on a version-1
    connection is unknown there). Raises :class:`ProtocolError` on anything wrong."""
    if len(data) > max_bytes:
        raise ProtocolError("too_big", f"frame of {len(data)} bytes exceeds {max_bytes}")
    try:
        obj = orjson.loads(data)
    except orjson.JSONDecodeError as exc:
        raise ProtocolError("malformed", f"not valid JSON: {exc}") from None
    if type(obj) is dict and obj.get("type") == "state":
        fast = _fast_state(obj, version)
        if fast is not None:
            return fast
    if type(obj) is not dict:
        raise ProtocolError("malformed", f"a message must be a JSON object, got {_kind_of(obj)}")
    tag = obj.pop("type", None)
    if type(tag) is not str:
        raise ProtocolError("malformed", "a message needs a string 'type'")
    schema = _SCHEMAS.get(tag)
    if schema is None:
        raise ProtocolError("unknown_type", f"unknown message type {tag[:40]!r}")
    extra = obj.keys() - set(schema.names)
    if extra:
        raise ProtocolError("bad_field", f"{tag}: unknown field(s) {sorted(extra)[:5]}")
    if version < 2:
        newer = obj.keys() & _SINCE_V2[tag]
        if newer:
            raise ProtocolError(
                "bad_field", f"{tag}: field(s) {sorted(newer)} need protocol 2; this link runs 1"
            )
    missing = schema.required - obj.keys()
    if missing:
        raise ProtocolError("bad_field", f"{tag}: missing field(s) {sorted(missing)}")
    kwargs = {
        name: _check(f"{tag}.{name}", kind, obj[name])
        for name, kind in zip(schema.names, schema.kinds, strict=True)
        if name in obj
    }
    if kwargs.get("e", 0.0) < 0.0:  # State.e, Partner.e: energy booked so far
        raise ProtocolError("bad_field", f"{tag}.e is energy put in so far and cannot be < 0")
    msg: Message = schema.cls(**kwargs)
    return msg
