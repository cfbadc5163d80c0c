"""The one interface every predictor honours, for remote proxies and remote box replicas alike."""

from __future__ import annotations

from enum import StrEnum
from typing import Protocol, runtime_checkable

from game.state import TerminalState


class Channel(StrEnum):
    """Which state of a partner's packet a predictor follows."""

    PROXY = "proxy"
    BOX = "box"


#: ``Channel.PROXY`` as a module global: reading it off the enum class is an unspecialised
#: attribute lookup in CPython 3.11, on every packet.
_PROXY = Channel.PROXY


def channel_state(packet: TerminalState, channel: Channel) -> tuple[float, float]:
    if channel is _PROXY:
        return packet.proxy_x_m, packet.proxy_v_m_s
    return packet.box_x_m, packet.box_v_m_s


@runtime_checkable
class MotionPredictor(Protocol):
    """Given the received states of one remote channel, return its state at "now".

    ``observe`` is called when a packet arrives; ``predict`` on every 1 ms tick with the local
    time on the same clock as ``packet.t_sent_s``, so ``t_s − t_sent_s`` is the packet's age
    (the measured delay t_d plus the time since it arrived). Before the first packet,
    ``predict`` returns ``None``.
    """

    name: str
    channel: Channel

    def observe(self, packet: TerminalState, t_received_s: float) -> None: ...

    def predict(self, t_s: float) -> tuple[float, float] | None: ...

    def reset(self) -> None: ...
