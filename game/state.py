"""The state a terminal publishes every T_net: what its partners' predictors see.

A ``NamedTuple`` rather than a dataclass because one is built per terminal per 10 ms and read
on every 1 ms tick; the wire encoding of it lives with the protocol.
"""

from __future__ import annotations

from typing import NamedTuple


class TerminalState(NamedTuple):
    sender: int
    seq: int
    #: Send time on the shared clock (the server clock in the networked system).
    t_sent_s: float
    #: The terminal's own proxy P_ii: the measured handle position and velocity.
    proxy_x_m: float
    proxy_v_m_s: float
    #: The terminal's replica O_i of the shared box.
    box_x_m: float
    box_v_m_s: float
    #: Measured handle force F_h.
    handle_force_n: float
    #: Safety flags (see ``devices.safety.Flag``).
    flags: int = 0
    #: Energy the terminal's hand has put into the shared box so far (J, cumulative, only
    #: grows): the budget of this terminal's terms at its partners under the passivity layer
    #: (``game.passivity``). 0 from a terminal that does not account it.
    energy_in_j: float = 0.0
