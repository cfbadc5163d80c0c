"""The ILMP's per-packet step for a trial's partners, made where the packets arrive.

In a 3-user ILMP room, the two MLPs each partner packet needs (proxy and box channel, eq. 5)
were most of the 1 kHz loop's tick: ~40 % of its CPU, once per packet, all of it in the tick
the packet is handed over. They need the packet and the target, nothing of the loop's state, so
the agent's network process runs them when the packet comes off the socket
(:meth:`PartnerPlans.plans`) and sends the two :class:`~predictors.ilmp.ILMPPlan`\\s down the
pipe with it; the loop's predictors only follow them (:meth:`ILMPredictor.apply`) and read the
state each tick. The predictor's numbers are the same as planning in the loop: one
:class:`~predictors.ilmp.ILMPredictor` per partner and channel makes the plans, with the same
model, target and guard the loop's terminal was built with (``tests/devices/agent/
test_partner_plans.py`` holds a planned terminal's forces equal to one that observes itself).
The one difference is the receive time the guard's fallback test uses: when the packet left the
socket here, up to a tick before the loop would have handed it over (longer after a stall); each
plan carries it (``ILMPPlan.t_rx_s``) for the trial log. See docs/design.md, "Where
the ILMP's network runs".

Sans-IO: times are arguments; nothing here reads a clock.
"""

from __future__ import annotations

import math

from game.protocol import Start
from game.state import TerminalState
from game.trial_plan import TrialPlan
from predictors.base import Channel
from predictors.ilmp import ILMPPlan, ILMPredictor, PlanWire, TrajectoryWindow
from predictors.model_file import ModelBundle
from predictors.registry import load_bundle, make_predictor


class PartnerPlans:
    """The planners of one trial: one ILMP per partner slot and channel."""

    def __init__(self, start: Start, model: ModelBundle | None = None) -> None:
        self.trial = start.trial
        self.t0_s = start.t0
        window = TrajectoryWindow(TrialPlan.from_start(start).target())
        bundle = model or load_bundle()
        self._planners: dict[int, tuple[ILMPredictor, ILMPredictor]] = {}
        for slot in range(start.users):
            if slot == start.slot:
                continue
            pair = (
                make_predictor("ilmp", Channel.PROXY, target=window, model=bundle),
                make_predictor("ilmp", Channel.BOX, target=window, model=bundle),
            )
            assert isinstance(pair[0], ILMPredictor) and isinstance(pair[1], ILMPredictor)
            self._planners[slot] = (pair[0], pair[1])
        #: Packets planned, and packets passed on without plans (own echo, old, unknown slot).
        self.planned = 0
        self.unplanned = 0

    @staticmethod
    def wanted(start: Start) -> bool:
        """Whether a trial of this start has ILMP partners to plan for."""
        return start.predictor.strip().lower() == "ilmp" and start.users > 1

    def same_trial(self, start: Start) -> bool:
        """A re-sent start of this trial (after a reconnect): keep the planners' histories."""
        return start.trial == self.trial and abs(start.t0 - self.t0_s) < 1e-6

    def plans(
        self, packet: TerminalState, t_received_s: float, offset_s: float
    ) -> tuple[PlanWire, PlanWire] | None:
        """The (proxy, box) plans of one partner packet, or None (the loop then observes it
        itself, or drops it as its terminal would).

        ``packet``: its send time on the server clock, as it came; ``t_received_s``: when it
        left the socket, local time; ``offset_s``: server − local, NaN before the clock is
        synced (the packet's age at receipt is then taken as 0).
        """
        pair = self._planners.get(packet.sender)
        if pair is None:
            self.unplanned += 1
            return None
        # Game time, as the loop puts it (loop_trial.partner_state: t − t0).
        g_sent = packet.t_sent_s - self.t0_s
        g_rx = t_received_s + offset_s - self.t0_s if math.isfinite(offset_s) else g_sent
        on_game_time = packet._replace(t_sent_s=g_sent)
        proxy = pair[0].plan(on_game_time, g_rx)
        box = pair[1].plan(on_game_time, g_rx)
        if proxy is None or box is None:
            self.unplanned += 1
            return None
        self.planned += 1
        return _wire(proxy), _wire(box)


def _wire(p: ILMPPlan) -> PlanWire:
    # A plain tuple on the pipe (devices.agent.messages: a NamedTuple pickles by its class).
    return (p.t0_s, p.x0_m, p.v0_m_s, p.knots_x, p.knots_v, p.trust, p.t_rx_s)
