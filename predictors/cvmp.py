"""CVMP — constant-velocity motion predictor: latest position + latest velocity × age."""

from __future__ import annotations

from game.state import TerminalState
from predictors.base import Channel

#: Beyond this age an extrapolation is held: a stale partner is faded out by the terminal
#: anyway, and an unbounded ramp would only push the box into the end stop.
MAX_EXTRAPOLATION_S = 0.25


def extrapolation_age(age_s: float, max_age_s: float = MAX_EXTRAPOLATION_S) -> float:
    """The age to extrapolate a received state over: never negative, held after ``max_age_s``."""
    if age_s < 0.0:
        return 0.0
    return max_age_s if age_s > max_age_s else age_s


class ConstantVelocityPredictor:
    name = "cvmp"

    def __init__(self, channel: Channel, max_age_s: float = MAX_EXTRAPOLATION_S) -> None:
        self.channel = channel
        #: channel_state's choice, made once: the fields observe reads (a call less per packet).
        self._proxy = channel is Channel.PROXY
        self.max_age_s = max_age_s
        self._x = 0.0
        self._v = 0.0
        self._t_sent = -1.0e300
        self._have = False

    def observe(self, packet: TerminalState, t_received_s: float) -> None:
        t_sent = packet.t_sent_s
        if t_sent >= self._t_sent:
            self._t_sent = t_sent
            if self._proxy:  # channel_state(packet, self.channel), written out
                self._x, self._v = packet.proxy_x_m, packet.proxy_v_m_s
            else:
                self._x, self._v = packet.box_x_m, packet.box_v_m_s
            self._have = True

    def predict(self, t_s: float) -> tuple[float, float] | None:
        if not self._have:
            return None
        # extrapolation_age, written out (this runs per partner and channel every 1 ms tick).
        age = t_s - self._t_sent
        if age < 0.0:
            age = 0.0
        elif age > self.max_age_s:
            age = self.max_age_s
        return self._x + self._v * age, self._v

    def reset(self) -> None:
        self._have = False
        self._t_sent = -1.0e300
