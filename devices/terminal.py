"""The terminal step: one robot terminal's 1 kHz haptic loop as a sans-IO object.

Each tick: read the device; bring every remote proxy copy P_ji and remote box replica up to "now"
through its predictor; fade out partners whose data went stale; step the local environment E_i
(eq. 1–4); render the reaction of the local coupling through the safety layer. Every T_net it
returns the state to publish. Packets from partners come in through :meth:`receive` — from the
headless runner's link emulator, or from the device agent's network process.
"""

from __future__ import annotations

from typing import Final

from devices.interface import HapticDevice
from devices.safety import Flag, RemoteFade, SafetyLayer, delay_gain
from game.conditions import Condition
from game.deadband import DeadbandParams, PerceptualDeadband
from game.params import T_NET_S, WorldParams
from game.passivity import ROOM_CHANNELS, HandPort, PassivityPort
from game.state import TerminalState
from game.trajectory import Trajectory
from game.world import LocalEnvironment, RemoteTerm
from predictors.base import Channel, MotionPredictor
from predictors.ilmp import ILMPOptions, ILMPredictor, PlanWire, TrajectoryWindow
from predictors.model_file import ModelBundle
from predictors.registry import make_predictor

_tuple_new = tuple.__new__
# The STALE_REMOTE bit as plain ints: ``IntFlag`` arithmetic costs µs on every 1 ms tick.
_STALE: Final = int(Flag.STALE_REMOTE)
_NOT_STALE: Final = ~_STALE
#: How the remote couplings meet a long delay: a room's channel (game.passivity.ROOM_CHANNELS:
#: the delay gain schedule, §3.2, or the passivity layer, §3.3), or "none" (the paper's gains
#: unprotected: only for measuring what the other two buy; a room never runs it).
CHANNELS: Final = (*ROOM_CHANNELS, "none")
#: A partner packet's ILMP plans: (proxy channel, box channel).
PlanPair = tuple[PlanWire, PlanWire]


class Terminal:
    # Slots: an instance has 30 attributes, and CPython 3.11 keeps an instance's attributes in
    # its class's shared key table only up to 29 (fewer for each instance made), so every
    # terminal got a full dict of its own and each of the ~25 attribute reads in a 1 ms step a
    # dict probe (LOAD_ATTR_WITH_HINT); a slot is a fixed offset.
    __slots__ = (
        "_have_delay", "_ilmp", "_last_handle_x", "_n_remotes", "_send_every", "_slot",
        "_until_send", "box_predictors", "channel", "copy_box_x", "copy_proxy_x", "copy_weight",
        "deadband", "delay_gain", "delay_s", "device", "dt_s", "fades", "hand", "index",
        "last_command_n", "last_reading", "n_users", "ports", "proxy_predictors",
        "rejected_packets", "remotes", "safety", "seq", "world",
    )  # fmt: skip

    def __init__(
        self,
        index: int,
        n_users: int,
        device: HapticDevice,
        world_params: WorldParams,
        condition: Condition = Condition.HAPTIC,
        predictor: str = "cvmp",
        t_net_s: float = T_NET_S,
        stale_after_s: float = 0.1,
        x0_m: float = 0.0,
        target: Trajectory | None = None,
        model: ModelBundle | None = None,
        world_kernel: str = "fast",
        ilmp_options: ILMPOptions | None = None,
        channel: str = "gain",
        deadband: DeadbandParams | None = None,
    ) -> None:
        if not 0 <= index < n_users:
            raise ValueError(f"terminal index {index} outside 0..{n_users - 1}")
        self.index = index
        self.n_users = n_users
        self.device = device
        self.world = LocalEnvironment(world_params, n_users, condition, x0_m, world_kernel)
        dt = world_params.dt_s
        self.dt_s = dt
        self.remotes = [j for j in range(n_users) if j != index]
        self._slot = {j: s for s, j in enumerate(self.remotes)}
        # The target is known to every terminal; the ILMP reads its window around each packet.
        window = TrajectoryWindow(target) if target is not None else None
        self.proxy_predictors: list[MotionPredictor] = [
            make_predictor(
                predictor, Channel.PROXY, target=window, model=model, ilmp_options=ilmp_options
            )
            for _ in self.remotes
        ]
        self.box_predictors: list[MotionPredictor] = [
            make_predictor(
                predictor, Channel.BOX, target=window, model=model, ilmp_options=ilmp_options
            )
            for _ in self.remotes
        ]
        self._n_remotes = len(self.remotes)
        # The same predictors, typed for plans made elsewhere (ILMP only; empty otherwise).
        proxy_ilmp = [p for p in self.proxy_predictors if isinstance(p, ILMPredictor)]
        box_ilmp = [p for p in self.box_predictors if isinstance(p, ILMPredictor)]
        self._ilmp: tuple[list[ILMPredictor], list[ILMPredictor]] | None = (
            (proxy_ilmp, box_ilmp) if proxy_ilmp and len(proxy_ilmp) == self._n_remotes else None
        )
        self.fades = [RemoteFade(stale_after_s=stale_after_s, dt_s=dt) for _ in self.remotes]
        self.safety = SafetyLayer(device.limits, dt_s=dt)
        self._send_every = max(1, round(t_net_s / dt))
        #: Ticks before the next published state (0: this one).
        self._until_send = 0
        self.seq = 0
        #: The compensated copies used this tick (x of P_ji and of O_j), for logs and plots.
        self.copy_proxy_x = [0.0] * len(self.remotes)
        self.copy_box_x = [0.0] * len(self.remotes)
        self.copy_weight = [0.0] * len(self.remotes)
        #: Measured one-way delay t_d per partner (smoothed over packets) and the gain it sets.
        self.delay_s = [0.0] * len(self.remotes)
        self.delay_gain = [1.0] * len(self.remotes)
        self._have_delay = [False] * len(self.remotes)
        self.last_command_n = 0.0
        self.last_reading = device.read()
        self.rejected_packets = 0
        # The remote couplings under long delay (docs/design.md §3.2–3.3): "gain" turns them
        # down by (50 ms/t_d)² beyond 50 ms; "passivity" keeps the paper's gains and holds each
        # partner's terms passive instead (game.passivity).
        if channel not in CHANNELS:
            raise ValueError(f"unknown channel {channel!r}; choose one of: {', '.join(CHANNELS)}")
        self.channel = channel
        self.ports: list[PassivityPort] = (
            [PassivityPort() for _ in self.remotes] if channel == "passivity" else []
        )
        #: What this terminal's hand has put into the shared box (sent in its packets).
        self.hand = HandPort()
        #: The perceptual deadband on the published states (game.deadband), if the room has one.
        self.deadband = PerceptualDeadband(deadband, world_params) if deadband is not None else None
        self._last_handle_x = self.last_reading.position_m

    def receive(self, packet: TerminalState, t_s: float, plans: PlanPair | None = None) -> None:
        """A partner's state arrived at local time ``t_s``.

        ``plans``: the ILMP's (proxy, box) plans for this packet, made in the device agent's
        network process (``devices.agent.partner_plans``); the predictors then follow them
        instead of running their MLPs in this tick. Without them (headless, or any other
        predictor) each predictor observes the packet itself.
        """
        slot = self._slot.get(packet.sender)
        if slot is None:
            # Our own echo or a stranger: never let it act on the box.
            self.rejected_packets += 1
            return
        if plans is not None and self._ilmp:
            self._ilmp[0][slot].apply(plans[0])
            self._ilmp[1][slot].apply(plans[1])
        else:
            self.proxy_predictors[slot].observe(packet, t_s)
            self.box_predictors[slot].observe(packet, t_s)
        self.fades[slot].mark_received(t_s)
        if self.ports:
            self.ports[slot].on_remote_energy(packet.energy_in_j)
        age = t_s - packet.t_sent_s
        if self._have_delay[slot]:
            # Smoothed over ~10 packets: jitter must not make the coupling gain flicker.
            self.delay_s[slot] += 0.1 * (age - self.delay_s[slot])
        else:
            self.delay_s[slot] = age
            self._have_delay[slot] = True
        if self.channel != "none":
            self.delay_gain[slot] = delay_gain(self.delay_s[slot])

    def stop(self) -> None:
        """STOP: motors off now (the dashboard's button, or the agent's own watchdog)."""
        self.safety.stop()
        self.device.disable()

    def step(self, t_s: float) -> TerminalState | None:
        reading = self.device.read()
        self.last_reading = reading
        world = self.world
        any_stale = False
        ports = self.ports
        if ports:
            # The hand's work on its coupling over the last step: the force held since the last
            # tick times the handle's displacement (game.passivity.HandPort).
            x_h = reading.position_m
            self.hand.book(world.local_coupling_n, x_h - self._last_handle_x)
            self._last_handle_x = x_h
            dx = world.v_m_s * self.dt_s  # this step's move: the held forces' work
            for port in ports:
                port.book(dx)
        if self._n_remotes:
            proxies: list[RemoteTerm] = []
            boxes: list[RemoteTerm] = []
            fades = self.fades
            proxy_predictors = self.proxy_predictors
            box_predictors = self.box_predictors
            gains = self.delay_gain
            for s in range(self._n_remotes):
                fade = fades[s].update(t_s)
                p = proxy_predictors[s].predict(t_s)
                b = box_predictors[s].predict(t_s)
                if p is None or b is None:
                    any_stale = True
                    if ports:
                        ports[s].idle()
                    continue
                if fade < 1.0:
                    any_stale = True
                w = fade * gains[s]
                px, pv = p
                bx, bv = b
                w_p = w
                if ports:
                    # The proxy copy at the paper's gain, cut to what the partner's hand energy
                    # pays for (prediction first, passivity as the safety net); the replica sync
                    # (eq. 3) keeps the gain schedule: it must bring replicas together even
                    # when no hand does work (docs/design.md §3.3).
                    w_p = fade
                    if w_p > 0.0:
                        f, dx_next = world.proxy_force(px, pv, w_p)
                        w_p *= ports[s].limit(f, dx_next)
                    else:
                        ports[s].idle()
                self.copy_proxy_x[s] = px
                self.copy_box_x[s] = bx
                self.copy_weight[s] = w_p
                if w_p > 0.0:
                    proxies.append((px, pv, w_p))
                if w > 0.0:
                    boxes.append((bx, bv, w))
            f_local = world.step(reading.position_m, reading.velocity_m_s, proxies, boxes)
        else:
            f_local = world.step(reading.position_m, reading.velocity_m_s)
        safety = self.safety
        if any_stale and world.coupled:
            safety.flags |= _STALE
        else:
            safety.flags &= _NOT_STALE
        # The motor renders the reaction of the local coupling: F_dev,i = −F_vc(i→o,i).
        command = safety.filter(-f_local)
        self.device.command_force(command)
        self.last_command_n = command
        # Every T_net (from the first tick on): a countdown, where ``tick % every`` cost a generic
        # integer modulo in every 1 ms tick.
        until = self._until_send
        if until:
            self._until_send = until - 1
            return None
        self._until_send = self._send_every - 1
        # TerminalState(...) with every field, built as the NamedTuple's own __new__ builds it,
        # without that Python-level call (half the cost of a state, 100 a second per terminal).
        state = _tuple_new(
            TerminalState,
            (
                self.index,
                self.seq + 1,
                t_s,
                reading.position_m,
                reading.velocity_m_s,
                world.x_m,
                world.v_m_s,
                reading.handle_force_n,
                int(safety.flags),
                self.hand.reported_j,
            ),
        )
        deadband = self.deadband
        if deadband is not None and not deadband.decide(state):
            return None  # nothing a partner could feel: their predictor carries on
        self.seq += 1
        return state
