"""NMP — no motion predictor: the latest received state, as it is (the paper's baseline)."""

from __future__ import annotations

from game.state import TerminalState
from predictors.base import Channel, channel_state


class NoPredictor:
    name = "nmp"

    def __init__(self, channel: Channel) -> None:
        self.channel = channel
        self._state: tuple[float, float] | None = None
        self._t_sent = -1.0e300

    def observe(self, packet: TerminalState, t_received_s: float) -> None:
        # A late packet overtaken by a newer one (a reordering link) must not move us back.
        if packet.t_sent_s >= self._t_sent:
            self._t_sent = packet.t_sent_s
            self._state = channel_state(packet, self.channel)

    def predict(self, t_s: float) -> tuple[float, float] | None:
        return self._state

    def reset(self) -> None:
        self._state = None
        self._t_sent = -1.0e300
