"""An emulated robot board: the firmware on a simulated plant, a simulated hand, and fault knobs.

Sans-IO and deterministic by seed: the I/O shell (:mod:`devices.serial.emulator`) passes true
time in seconds and bytes in, and takes bytes out. Inside:

* The board's own clock runs ``clock_drift_ppm`` fast (slow when negative): control tick k is at
  true time ``k · 1 ms / (1 + drift)``, and the states carry the board's ``k · 1000 µs``.
* The plant is :class:`devices.simulated_robot.SimulatedRobot` (its end stops at the *true* travel,
  its encoder at the *true* counts per metre); the firmware's motor force is its command, under a
  motor that saturates at twice the firmware's force limit (so a firmware that forgets its limit
  shows it). A :class:`devices.people.human.SimulatedHuman` may hold the handle.
* The force sensor reads ``gain · F + offset (+ drift · t)`` in ADC counts, saturating at the
  ADC's full scale; the end-stop switches close within 1 mm of a stop.
* Knobs: clock drift, byte corruption, frame loss, firmware stalls, sensor offset drift, an
  encoder glitch, a push on the handle, and the firmware's rule violations
  (:data:`devices.serial.firmware.VIOLATIONS`, plus ``bad_crc``: every frame's CRC is wrong).

The truth a calibration should recover is in :class:`BoardConfig`: ``true_travel_m``,
``true_counts_per_m``, ``sensor_offset_n``, ``sensor_gain`` and the plant's friction.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from devices.interface import DeviceLimits
from devices.people.human import SimulatedHuman, TargetLike
from devices.people.params import PersonParams
from devices.serial import protocol as p
from devices.serial.firmware import (
    TICK_US,
    BoardIdentity,
    Firmware,
    Lifecycle,
    Sample,
    WatchdogConfig,
)
from devices.simulated_robot import RobotParams, SimulatedRobot

#: The end-stop switches close this close to a hardware stop (m).
STOP_SWITCH_M = 0.001


@dataclass(frozen=True)
class FaultKnobs:
    clock_drift_ppm: float = 0.0
    #: Probability that a byte (either direction) has one bit flipped.
    corrupt_rate: float = 0.0
    #: Probability that a frame the board sends is lost whole.
    frame_loss_rate: float = 0.0
    #: Firmware stalls ``(start_s, duration_s)`` in true time: no ticks, no states, no replies;
    #: the motor holds its last force meanwhile, as a hung microcontroller's PWM would.
    stalls: tuple[tuple[float, float], ...] = ()
    #: USB unplugged ``(start_s, duration_s)``: the shell drops the port; the firmware sees a
    #: disconnect (zero force, unconfigured) and nothing passes either way.
    unplugs: tuple[tuple[float, float], ...] = ()
    #: The force sensor's offset drifts this fast (N/s).
    sensor_drift_n_per_s: float = 0.0
    #: ``(at_s, counts)``: the encoder's counter jumps by ``counts`` at ``at_s`` (a glitch).
    encoder_glitch: tuple[float, int] | None = None
    #: ``(start_s, duration_s, force_n)``: something pushes the handle (e.g. to show over-force).
    pushes: tuple[tuple[float, float, float], ...] = ()
    violations: frozenset[str] = frozenset()


class _Still:
    """A target that stays put: the simulated person holds the handle where it is."""

    def __init__(self, x_m: float) -> None:
        self.x_m = x_m

    def position(self, t_s: float) -> float:
        return self.x_m

    def velocity(self, t_s: float) -> float:
        return 0.0


@dataclass(frozen=True)
class BoardConfig:
    seed: int = 1
    identity: BoardIdentity = field(default_factory=BoardIdentity)
    watchdog: WatchdogConfig = field(default_factory=WatchdogConfig)
    #: The truth behind the nominal identity (what calibration should find).
    true_travel_m: float = 0.60
    true_counts_per_m: float = 1.0 / 3.8e-6
    sensor_offset_n: float = 1.5
    sensor_gain: float = 1.03
    #: The plant; its encoder resolution is replaced by 1 / true_counts_per_m.
    robot: RobotParams = field(default_factory=RobotParams)
    x0_m: float = 0.0
    #: A simulated person's hand on the handle (None: hand off), tracking ``target``
    #: (None: holding still where the handle starts), seeing the handle itself as the box.
    person: PersonParams | None = None
    target: TargetLike | None = None
    knobs: FaultKnobs = field(default_factory=FaultKnobs)
    #: A technician's hand for ``calibrate``'s gain step on a pty (no person can hang a weight
    #: on an emulator): once the carriage has rested on the +x stop with the motor off for
    #: ``HANG_AFTER_S``, this load (N, toward +x) hangs on the handle for ``HANG_FOR_S``, then
    #: comes off; not again until the carriage has left the stop. 0: never.
    hang_load_n: float = 0.0


#: The technician's timing (``BoardConfig.hang_load_n``): how long the carriage rests on the +x
#: stop before the load goes on, and how long it stays (within calibrate's 0.5 + 1 s reading).
HANG_AFTER_S = 1.0
HANG_FOR_S = 3.0


def _seed(seed: int, stream: int) -> np.random.Generator:
    return np.random.default_rng([seed & 0xFFFFFFFFFFFFFFFF, stream])


class EmulatedBoard:
    """The board. ``receive(t_s, data)``, ``advance(t_s)``, then ``take_output()``."""

    def __init__(self, config: BoardConfig | None = None) -> None:
        cfg = config or BoardConfig()
        self.config = cfg
        knobs = cfg.knobs
        self.firmware = Firmware(cfg.identity, knobs.violations, cfg.watchdog)
        # This board renders exactly the force its firmware computes: no friction compensation
        # of its own (the simulated robot's models a factory-tuned one), so the friction a host
        # calibration identifies is the belt's own, ``config.robot``'s coulomb and viscous terms.
        robot_params = RobotParams(
            **{
                **cfg.robot.__dict__,
                "encoder_resolution_m": 1.0 / cfg.true_counts_per_m,
                "friction_comp_fraction": 0.0,
            }
        )
        limits = DeviceLimits(
            travel_half_m=cfg.true_travel_m / 2.0, max_force_n=2.0 * cfg.identity.force_limit_n
        )
        hand_mass = cfg.person.hand_mass_kg if cfg.person is not None else 0.0
        seed_words = int(_seed(cfg.seed, 1).integers(2**31))
        self.robot = SimulatedRobot(seed_words, robot_params, limits, hand_mass, cfg.x0_m)
        self.robot.disable()
        self.human: SimulatedHuman | None = None
        if cfg.person is not None:
            target = cfg.target if cfg.target is not None else _Still(cfg.x0_m)
            self.human = SimulatedHuman(cfg.person, int(_seed(cfg.seed, 2).integers(2**31)), target)
        #: What the person sees as the box; the shell may set it (default: the handle).
        self.seen_box_m: float | None = None
        #: A known load on the handle (N, + toward +x): the weight or spring scale a technician
        #: applies when calibrating the force sensor's gain; the shell or a test sets it.
        self.known_load_n = 0.0
        #: ``hang_load_n``'s hand: when the rest on the +x stop began, and whether this rest
        #: has had its load already.
        self._rest_since_s: float | None = None
        self._rest_loaded = False
        self._rng_bytes = _seed(cfg.seed, 3)
        self._rng_frames = _seed(cfg.seed, 4)
        self._rate = 1.0 + knobs.clock_drift_ppm * 1e-6
        self._ticks = 0
        self._x_power_up = cfg.x0_m
        self._glitch = 0
        self._decoder = p.Decoder()
        self._out = bytearray()
        self._plugged = True
        self._held = b""
        self._bad_crc = "bad_crc" in knobs.violations
        self.frames_lost = 0
        self.bytes_corrupted = 0

    # -- time -------------------------------------------------------------------------------------
    def board_us(self, t_s: float) -> int:
        """The board's clock (µs) at true time ``t_s``."""
        return int(t_s * self._rate * 1e6)

    def tick_time_s(self, k: int) -> float:
        return k * TICK_US * 1e-6 / self._rate

    @property
    def t_s(self) -> float:
        """True time of the last tick run."""
        return self.tick_time_s(self._ticks)

    def plugged(self, t_s: float) -> bool:
        return not any(a <= t_s < a + d for a, d in self.config.knobs.unplugs)

    def stalled(self, t_s: float) -> bool:
        return any(a <= t_s < a + d for a, d in self.config.knobs.stalls)

    # -- bytes ------------------------------------------------------------------------------------
    def _corrupt(self, data: bytes) -> bytes:
        rate = self.config.knobs.corrupt_rate
        if rate <= 0.0 or not data:
            return data
        rng = self._rng_bytes
        hits = np.flatnonzero(rng.random(len(data)) < rate)
        if not len(hits):
            return data
        buf = bytearray(data)
        for i in hits:
            buf[i] ^= 1 << int(rng.integers(8))
        self.bytes_corrupted += len(hits)
        return bytes(buf)

    def receive(self, t_s: float, data: bytes) -> None:
        """Bytes from the host that arrived by true time ``t_s`` (after the ticks before it)."""
        self.advance(t_s)
        if not self.plugged(t_s):
            return  # an unplugged port carries nothing
        if self.stalled(t_s):
            # A hung microcontroller reads nothing: the bytes wait (in the host's USB buffer)
            # until it runs again.
            self._held += data
            return
        self._deliver(t_s, data)

    def _deliver(self, t_s: float, data: bytes) -> None:
        now_us = self.board_us(t_s)
        for msg in self._decoder.feed(self._corrupt(data)):
            if isinstance(msg, p.Info | p.State | p.Ack):
                continue  # the board's own messages echoed back: not for it
            for reply in self.firmware.receive(msg, now_us):
                self._send(reply)

    def _send(self, msg: p.DeviceMessage) -> None:
        if self._rng_frames.random() < self.config.knobs.frame_loss_rate:
            self.frames_lost += 1
            return
        frame = msg.encode()
        if self._bad_crc:
            payload = p.cobs_decode(frame[:-1])
            bad = payload[:-2] + bytes((payload[-2] ^ 0xFF, payload[-1]))
            frame = p.cobs_encode(bad) + b"\0"
        self._out += self._corrupt(frame)

    def link_lost(self) -> None:
        """The host closed the port (DTR dropped) or the cable went: what the firmware sees."""
        self.firmware.link_lost()
        self._out.clear()

    def take_output(self) -> bytes:
        """The bytes the board has sent since the last call."""
        out = bytes(self._out)
        self._out.clear()
        return out

    # -- the plant and the firmware's ticks --------------------------------------------------------
    def advance(self, t_s: float) -> None:
        """Run every control tick up to true time ``t_s``."""
        while self.tick_time_s(self._ticks + 1) <= t_s:
            self._tick()

    def _tick(self) -> None:
        cfg = self.config
        knobs = cfg.knobs
        self._ticks += 1
        t = self.tick_time_s(self._ticks)
        robot = self.robot
        fw = self.firmware
        plugged = self.plugged(t)
        if self._plugged and not plugged:
            fw.link_lost()
            self._out.clear()
        self._plugged = plugged
        if not self.stalled(t):
            if self._held:
                held, self._held = self._held, b""
                self._deliver(t, held)
            force, state = fw.tick(self._ticks * TICK_US, self._sample(t))
            # The motor's driver is powered only while the firmware renders something, so no
            # current flows into a motor that is meant to be off.
            if force != 0.0 or fw.lifecycle is Lifecycle.ACTIVE:
                robot.enable()
                robot.command_force(force)
            else:
                robot.disable()
            if state is not None and plugged:
                self._send(state)
        arm = 0.0
        if self.human is not None:
            box = self.seen_box_m if self.seen_box_m is not None else robot.x_m
            arm = self.human.step(t, robot.x_m, robot.v_m_s, box)
        for a, d, f in knobs.pushes:
            if a <= t < a + d:
                arm += f
        if self.known_load_n:
            arm += self.known_load_n
        if cfg.hang_load_n:
            arm += self._hung_load(t)
        robot.physics_step(arm)

    def _hung_load(self, t: float) -> float:
        """``BoardConfig.hang_load_n``'s technician: the load now (N), from where the carriage
        is and whether the motor is off."""
        lim = self.robot.limits.travel_half_m
        x = self.robot.x_m
        if x < lim - 2 * STOP_SWITCH_M:
            self._rest_loaded = False  # it left the stop: the next rest gets a load again
        if x < lim - STOP_SWITCH_M or self.firmware.lifecycle is Lifecycle.ACTIVE:
            self._rest_since_s = None
            return 0.0
        if self._rest_since_s is None:
            self._rest_since_s = t
        on = self._rest_since_s + HANG_AFTER_S
        if self._rest_loaded or t < on:
            return 0.0
        if t < on + HANG_FOR_S:
            return self.config.hang_load_n
        self._rest_loaded = True  # taken off; this stay on the stop has had its load
        return 0.0

    def _sample(self, t_s: float) -> Sample:
        cfg = self.config
        knobs = cfg.knobs
        x = self.robot.x_m
        if knobs.encoder_glitch is not None and t_s >= knobs.encoder_glitch[0]:
            self._glitch = knobs.encoder_glitch[1]
        count = math.floor((x - self._x_power_up) * cfg.true_counts_per_m) + self._glitch
        f_true = self.robot.read().handle_force_n
        offset = cfg.sensor_offset_n + knobs.sensor_drift_n_per_s * t_s
        ident = cfg.identity
        raw = round((cfg.sensor_gain * f_true + offset) / ident.sensor_n_per_count)
        full = ident.adc_full_scale
        raw = max(-full, min(full, raw))
        lim = cfg.true_travel_m / 2.0 - STOP_SWITCH_M
        return Sample(count, raw, x <= -lim, x >= lim)
