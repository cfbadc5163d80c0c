"""CVMP — constant-velocity motion predictor: latest position + latest velocity × age."""

from __future__ import annotations

from game.state import TerminalState
from predictors.base import Channel, channel_state


class ConstantVelocityPredictor:
    name = "cvmp"

    def __init__(self, channel: Channel, max_age_s: float = 0.25) -> None:
        self.channel = channel
        #: Beyond this age the extrapolation is held: a stale partner is faded out by the
        #: terminal anyway, and an unbounded ramp would only push the box into the end stop.
        self.max_age_s = max_age_s
        self._x = 0.0
        self._v = 0.0
        self._t_sent = -1.0e300
        self._have = False

    def observe(self, packet: TerminalState, t_received_s: float) -> None:
        if packet.t_sent_s >= self._t_sent:
            self._t_sent = packet.t_sent_s
            self._x, self._v = channel_state(packet, self.channel)
            self._have = True

    def predict(self, t_s: float) -> tuple[float, float] | None:
        if not self._have:
            return None
        age = t_s - self._t_sent
        if age < 0.0:
            age = 0.0
        elif age > self.max_age_s:
            age = self.max_age_s
        return self._x + self._v * age, self._v

    def reset(self) -> None:
        self._have = False
        self._t_sent = -1.0e300
