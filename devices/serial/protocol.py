"""The robot board's serial protocol, version 1: framing, messages, a stream decoder. Pure, sans-IO.

(Over 400 lines on purpose: it is the wire format in one place, mostly the byte-table constants
and one small class per message; splitting it would scatter what must agree with the spec.)

``docs/device-protocol.md`` is the normative description (byte tables, lifecycle, safety); this
module is its Python implementation, shared by the host-side driver and the board emulator so that
the two cannot disagree on it.

* A frame on the wire is ``COBS(type ‖ body ‖ crc16) ‖ 0x00``: CRC-16/CCITT-FALSE over type and
  body, little-endian; every field is little-endian and fixed-size, so a message's length is known
  from its type and a frame of any other length is corrupt.
* Each message is a ``NamedTuple`` (one is made per 1 kHz state frame; a frozen dataclass costs
  several times more) with ``encode()`` → the whole frame and ``decode(body)`` from the body.
* :class:`Decoder` takes arbitrary byte chunks and returns whole messages, counting what it had
  to drop and the gaps in the states' sequence numbers. A reader that starts mid-stream or meets
  garbage loses at most the frame it is in: the next 0x00 starts a new one.

Framing costs per state frame (39 bytes), measured on this project's slow reference VM in one
run (the command is in ``tests/devices/serial/test_protocol.py``'s docstring): encode ~3 µs and
:meth:`Decoder.feed` ~3 µs with the C ``cobs`` package, against ~11 and ~17 µs with COBS in pure
Python (about twice either under a loaded machine). A 1 kHz host loop has ~500 µs for everything,
so the C package it is; :mod:`devices.serial.framing` keeps the pure version as the reference.

>>> State(1, 1000, 0, 0, 0.0, 0.0, 0, 0, 0, 0).encode()[-1]
0
>>> Decoder().feed(Hello(PROTOCOL_VERSION).encode())
[Hello(protocol_version=1)]
"""

from __future__ import annotations

import binascii
import struct
from dataclasses import dataclass
from typing import Final, NamedTuple, TypeAlias

# Re-exported: the protocol's users need only this module.
from devices.serial.framing import ProtocolError as ProtocolError
from devices.serial.framing import cobs_decode as cobs_decode
from devices.serial.framing import cobs_encode as cobs_encode
from devices.serial.framing import crc16 as crc16
from devices.serial.framing import encode_frame as encode_frame

PROTOCOL_VERSION: Final = 1
#: Type, body and CRC of the longest message; a frame adds COBS's byte and the delimiter.
MAX_MESSAGE: Final = 64
MAX_FRAME: Final = MAX_MESSAGE + 2

# -- message type codes (host → device 0x01–0x7F, device → host 0x81–0xFF) ------------------------
T_HELLO: Final = 0x01
T_FORCE: Final = 0x02
T_ENABLE: Final = 0x03
T_DISABLE: Final = 0x04
T_CONFIGURE: Final = 0x05
T_HOME: Final = 0x06
T_TARE: Final = 0x07
T_CLEAR_FAULTS: Final = 0x08
T_INFO: Final = 0x81
T_STATE: Final = 0x82
T_ACK: Final = 0x83

# -- State.status bits ----------------------------------------------------------------------------
ST_ACTIVE: Final = 0x0001  # the motor may render force (lifecycle ACTIVE)
ST_CONFIGURED: Final = 0x0002  # a handshake of this version has been made
ST_HOMING: Final = 0x0004  # activated in homing mode (low force limit, end stops not faults)
ST_WATCHDOG: Final = 0x0008  # the watchdog cut the force; cleared by the next command
ST_FORCE_CLIPPED: Final = 0x0010  # the command was clipped to the force limit this tick
ST_SLEW_LIMITED: Final = 0x0020  # the applied force was held back by the slew limit this tick
ST_HOMED: Final = 0x0040  # a Home has set the encoder's reference since power-up
ST_TARED: Final = 0x0080  # a Tare has set the force sensor's zero since power-up
ST_AT_MIN_STOP: Final = 0x0100  # the −x end-stop switch is closed
ST_AT_MAX_STOP: Final = 0x0200  # the +x end-stop switch is closed
ST_FAULT: Final = 0x0400  # some fault is latched (State.faults ≠ 0)

# -- State.faults bits: latched until ClearFaults, with the condition gone ------------------------
F_OVER_FORCE: Final = 0x0001  # |handle force| beyond Info.over_force_n
F_END_STOP: Final = 0x0002  # an end-stop switch closed while active (not homing)
F_ENCODER_JUMP: Final = 0x0004  # the count moved further in one tick than the carriage can
F_SENSOR_RANGE: Final = 0x0008  # the force sensor's ADC at or beyond its range
F_BAD_COMMAND: Final = 0x0010  # a force command that was NaN or infinite

FAULT_NAMES: Final = {
    F_OVER_FORCE: "over-force",
    F_END_STOP: "end stop",
    F_ENCODER_JUMP: "encoder jump",
    F_SENSOR_RANGE: "force sensor out of range",
    F_BAD_COMMAND: "non-finite force command",
}

# -- Enable.flags, Info.capabilities --------------------------------------------------------------
EN_HOMING: Final = 0x01
CAP_HOMING: Final = 0x0001
CAP_TARE: Final = 0x0002
CAP_END_STOP_SWITCHES: Final = 0x0004

# -- Ack.result -----------------------------------------------------------------------------------
ACK_OK: Final = 0
ACK_BAD_STATE: Final = 1  # not allowed in the present lifecycle state (detail: the status bits)
ACK_BAD_VALUE: Final = 2  # a value out of range (detail: which field, 1-based)
ACK_FAULT: Final = 3  # a fault is latched or its condition persists (detail: the fault bits)
ACK_VERSION: Final = 4  # Hello of another protocol version (detail: the device's version)

ACK_NAMES: Final = {
    ACK_OK: "ok",
    ACK_BAD_STATE: "not allowed in this state",
    ACK_BAD_VALUE: "value out of range",
    ACK_FAULT: "a fault is latched",
    ACK_VERSION: "protocol version mismatch",
}


def fault_text(bits: int) -> str:
    """The latched faults as words for a person: ``"over-force, end stop"``; ``"none"``."""
    names = [name for bit, name in FAULT_NAMES.items() if bits & bit]
    unknown = bits & ~sum(FAULT_NAMES)
    if unknown:
        names.append(f"unknown fault bits 0x{unknown:04x}")
    return ", ".join(names) if names else "none"


# -- messages -------------------------------------------------------------------------------------
_new = tuple.__new__
_U8 = struct.Struct("<B")
_I32 = struct.Struct("<i")
_FORCE = struct.Struct("<If")
_CONFIGURE = struct.Struct("<ffIB")
_STATE = struct.Struct("<IIiiffIHHH")
_ACK = struct.Struct("<BBH")
_INFO = struct.Struct("<BBH16sIIfffffffH")
_EMPTY = b""


class Hello(NamedTuple):
    """Host → device: opens the handshake; the device answers :class:`Info`."""

    protocol_version: int

    def encode(self) -> bytes:
        return encode_frame(T_HELLO, _U8.pack(self.protocol_version))

    @classmethod
    def decode(cls, body: bytes) -> Hello:
        return _new(cls, _U8.unpack(body))


class ForceCommand(NamedTuple):
    """Host → device: render ``force_n`` (N, + toward +x) from the next control tick on."""

    seq: int
    force_n: float

    def encode(self) -> bytes:
        return encode_frame(T_FORCE, _FORCE.pack(self.seq, self.force_n))

    @classmethod
    def decode(cls, body: bytes) -> ForceCommand:
        return _new(cls, _FORCE.unpack(body))


class Enable(NamedTuple):
    """Host → device: INACTIVE → ACTIVE (``flags``: :data:`EN_HOMING`). Force starts at 0."""

    flags: int = 0

    def encode(self) -> bytes:
        return encode_frame(T_ENABLE, _U8.pack(self.flags))

    @classmethod
    def decode(cls, body: bytes) -> Enable:
        return _new(cls, _U8.unpack(body))


class Disable(NamedTuple):
    """Host → device: ACTIVE → INACTIVE, zero force at once."""

    def encode(self) -> bytes:
        return encode_frame(T_DISABLE, _EMPTY)

    @classmethod
    def decode(cls, body: bytes) -> Disable:
        if body:
            raise ProtocolError("bad_length", "Disable has no body")
        return cls()


class Configure(NamedTuple):
    """Host → device, while INACTIVE: the firmware's limits and the watchdog's timing.

    The watchdog trips when no force command has arrived for ``watchdog_periods`` ×
    ``command_period_us``; both must be ≥ 1 (the watchdog cannot be switched off).
    """

    force_limit_n: float
    slew_limit_n_per_s: float
    command_period_us: int
    watchdog_periods: int

    def encode(self) -> bytes:
        return encode_frame(T_CONFIGURE, _CONFIGURE.pack(*self))

    @classmethod
    def decode(cls, body: bytes) -> Configure:
        return _new(cls, _CONFIGURE.unpack(body))


class Home(NamedTuple):
    """Host → device, while INACTIVE: the present position reads ``position_count`` from now on."""

    position_count: int

    def encode(self) -> bytes:
        return encode_frame(T_HOME, _I32.pack(self.position_count))

    @classmethod
    def decode(cls, body: bytes) -> Home:
        return _new(cls, _I32.unpack(body))


class Tare(NamedTuple):
    """Host → device, while INACTIVE and hand off: the force sensor's present reading is zero."""

    def encode(self) -> bytes:
        return encode_frame(T_TARE, _EMPTY)

    @classmethod
    def decode(cls, body: bytes) -> Tare:
        if body:
            raise ProtocolError("bad_length", "Tare has no body")
        return cls()


class ClearFaults(NamedTuple):
    """Host → device, while INACTIVE: clear the latched faults whose condition has gone."""

    def encode(self) -> bytes:
        return encode_frame(T_CLEAR_FAULTS, _EMPTY)

    @classmethod
    def decode(cls, body: bytes) -> ClearFaults:
        if body:
            raise ProtocolError("bad_length", "ClearFaults has no body")
        return cls()


class Info(NamedTuple):
    """Device → host: the answer to :class:`Hello`, what the board is and can do."""

    protocol_version: int
    #: Reserved, 0 in version 1.
    reserved: int
    capabilities: int
    #: The board's model, ASCII, at most 16 bytes (NUL-padded on the wire).
    device_id: str
    serial_number: int
    #: ``major << 16 | minor << 8 | patch``.
    firmware_version: int
    travel_m: float
    encoder_counts_per_m: float
    #: The most force the hardware may render (N); Configure may only lower it.
    force_limit_n: float
    #: The most slew the hardware may render (N/s); Configure may only lower it.
    slew_limit_n_per_s: float
    #: The force sensor's range (±N) and its scale (N per ADC count, before tare).
    force_sensor_range_n: float
    sensor_n_per_count: float
    #: |handle force| beyond this latches :data:`F_OVER_FORCE`.
    over_force_n: float
    state_rate_hz: int

    def encode(self) -> bytes:
        dev = self.device_id.encode("ascii")
        if len(dev) > 16:
            raise ValueError(f"device_id is {len(dev)} bytes; at most 16")
        return encode_frame(T_INFO, _INFO.pack(*self[:3], dev, *self[4:]))

    @classmethod
    def decode(cls, body: bytes) -> Info:
        v = _INFO.unpack(body)
        try:
            dev = v[3].rstrip(b"\0").decode("ascii")
        except UnicodeDecodeError:
            raise ProtocolError("bad_field", "Info.device_id is not ASCII") from None
        return _new(cls, (*v[:3], dev, *v[4:]))

    def firmware_text(self) -> str:
        v = self.firmware_version
        return f"{v >> 16}.{(v >> 8) & 0xFF}.{v & 0xFF}"


class State(NamedTuple):
    """Device → host at the state rate, on the device's own clock, whatever the host does."""

    seq: int
    #: The device's clock (µs, wraps at 2³²) when it sampled encoder and sensor.
    time_us: int
    encoder_count: int
    #: The force sensor's ADC reading, and the firmware's newtons from it (tare and scale).
    force_raw: int
    handle_force_n: float
    #: The force the motor renders now, after limits, slew, watchdog and faults.
    applied_force_n: float
    #: The force command last received (0: none since power-up) and how long since it arrived (µs,
    #: saturating at 65535): the host measures actuation delay with them.
    cmd_seq: int
    cmd_age_us: int
    status: int
    faults: int

    def encode(self) -> bytes:
        return encode_frame(T_STATE, _STATE.pack(*self))

    @classmethod
    def decode(cls, body: bytes) -> State:
        return _new(cls, _STATE.unpack(body))


class Ack(NamedTuple):
    """Device → host: the answer to every host message but ForceCommand and a matching Hello."""

    of_type: int
    result: int
    detail: int

    def encode(self) -> bytes:
        return encode_frame(T_ACK, _ACK.pack(*self))

    @classmethod
    def decode(cls, body: bytes) -> Ack:
        return _new(cls, _ACK.unpack(body))

    def text(self) -> str:
        what = ACK_NAMES.get(self.result, f"unknown result {self.result}")
        if self.result == ACK_FAULT:
            what += f" ({fault_text(self.detail)})"
        return f"0x{self.of_type:02x}: {what}"


HostMessage: TypeAlias = (
    Hello | ForceCommand | Enable | Disable | Configure | Home | Tare | ClearFaults
)
DeviceMessage: TypeAlias = Info | State | Ack
Message: TypeAlias = HostMessage | DeviceMessage

#: type code → (class, body length).
MESSAGE_TYPES: Final[dict[int, tuple[type[Message], int]]] = {
    T_HELLO: (Hello, _U8.size),
    T_FORCE: (ForceCommand, _FORCE.size),
    T_ENABLE: (Enable, _U8.size),
    T_DISABLE: (Disable, 0),
    T_CONFIGURE: (Configure, _CONFIGURE.size),
    T_HOME: (Home, _I32.size),
    T_TARE: (Tare, 0),
    T_CLEAR_FAULTS: (ClearFaults, 0),
    T_INFO: (Info, _INFO.size),
    T_STATE: (State, _STATE.size),
    T_ACK: (Ack, _ACK.size),
}
_STATE_BODY = _STATE.size


def decode_payload(payload: bytes) -> Message:
    """A message from an un-COBSed frame (type, body, CRC); raises :class:`ProtocolError`."""
    if len(payload) < 3:
        raise ProtocolError("bad_length", f"a frame of {len(payload)} bytes has no room for a CRC")
    if binascii.crc_hqx(payload[:-2], 0xFFFF) != int.from_bytes(payload[-2:], "little"):
        raise ProtocolError("bad_crc", "CRC mismatch")
    entry = MESSAGE_TYPES.get(payload[0])
    if entry is None:
        raise ProtocolError("unknown_type", f"unknown message type 0x{payload[0]:02x}")
    cls, size = entry
    body = payload[1:-2]
    if len(body) != size:
        raise ProtocolError(
            "bad_length", f"{cls.__name__} has a {size}-byte body, this one {len(body)}"
        )
    return cls.decode(body)


def decode_frame(frame: bytes) -> Message:
    """A message from one frame, with or without its trailing delimiter."""
    if frame.endswith(b"\0"):
        frame = frame[:-1]
    return decode_payload(cobs_decode(frame))


# -- the stream decoder ---------------------------------------------------------------------------
@dataclass
class DecoderStats:
    """What a :class:`Decoder` has seen; every drop is counted once, in one counter."""

    frames: int = 0
    bad_cobs: int = 0
    bad_crc: int = 0
    bad_length: int = 0
    unknown_type: int = 0
    bad_field: int = 0
    #: States missing between two received ones (sequence numbers skipped).
    state_gaps: int = 0
    #: States whose sequence number did not move forward (duplicate or out of order).
    state_out_of_order: int = 0

    @property
    def corrupt(self) -> int:
        return self.bad_cobs + self.bad_crc + self.bad_length + self.unknown_type + self.bad_field


class Decoder:
    """Bytes in any chunks → whole messages; what is dropped is counted in :attr:`stats`.

    Sequence gaps are counted over :class:`State` messages and restart with every :class:`Info`
    (a new handshake, perhaps a rebooted board).
    """

    def __init__(self) -> None:
        self.stats = DecoderStats()
        self._buf = b""
        #: The partial frame outgrew any message: drop bytes until the next delimiter.
        self._overlong = False
        self._last_seq: int | None = None

    def reset_sequence(self) -> None:
        self._last_seq = None

    def feed(self, data: bytes) -> list[Message]:
        out: list[Message] = []
        if not data:
            return out
        parts = (self._buf + data).split(b"\0")
        tail = parts.pop()
        stats = self.stats
        for i, enc in enumerate(parts):
            if i == 0 and self._overlong:
                self._overlong = False
                stats.bad_length += 1
                continue
            if not enc:
                continue  # delimiters back to back: an idle line, not a frame
            if len(enc) > MAX_FRAME - 1:
                stats.bad_length += 1
                continue
            msg = self._one(enc)
            if msg is not None:
                out.append(msg)
        if parts:
            self._overlong = False
        if len(tail) > MAX_FRAME - 1:
            self._overlong = True
            tail = b""
        self._buf = tail
        return out

    def _one(self, enc: bytes) -> Message | None:
        stats = self.stats
        try:
            payload = cobs_decode(enc)
            # The hot path: a state frame, checked and unpacked without the generic lookup.
            if (
                len(payload) == _STATE_BODY + 3
                and payload[0] == T_STATE
                and binascii.crc_hqx(payload[:-2], 0xFFFF) == int.from_bytes(payload[-2:], "little")
            ):
                msg: Message = _new(State, _STATE.unpack(payload[1:-2]))
            else:
                msg = decode_payload(payload)
        except ProtocolError as e:
            setattr(stats, e.kind, getattr(stats, e.kind) + 1)
            return None
        stats.frames += 1
        if type(msg) is State:
            last = self._last_seq
            if last is not None:
                step = (msg.seq - last) & 0xFFFFFFFF
                if step == 0 or step >= 0x80000000:
                    stats.state_out_of_order += 1
                    return msg
                stats.state_gaps += step - 1
            self._last_seq = msg.seq
        elif type(msg) is Info:
            self._last_seq = None
        return msg
