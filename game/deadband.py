"""A perceptual deadband on the state stream: send a state only when a partner could feel the
difference (issue 15; Hinterseer & Steinbach; Kammerl et al. 2010 for the predictive form).

Every T_net the terminal has a state to publish. The receiver brings the last state it got up to
"now" by extrapolation (at the least CVMP), so the sender asks what the receiver would have
without this packet — the last *sent* state at constant velocity — and what that error would do
to the force the partner feels through it:

* the partner's coupling to this proxy (eq. 1): k_vc·|Δx| + b_vc·|Δv|;
* the partner's sync to this replica (eq. 3): k_sync·|Δx̂_o| + b_sync·|Δv̂_o|;
* the handle force itself (an input of the ILMP and of the referee's force figures): |ΔF_h|;

each against a Weber threshold ``k``·|F_h| + ``floor_n`` (the force the hand is pushing with is
what the couplings around it carry). A state also goes when ``max_interval_s`` has passed — the
stale fade (100 ms), the clock estimates and the passivity layer's energy all need one that
often — and when the safety flags change.

Sans-IO: :meth:`PerceptualDeadband.decide` takes the state (its time inside) and remembers what it
let through. IEEE 1918.1.1 would call this a perceptual, predictive, sample-based codec.
"""

from __future__ import annotations

from dataclasses import dataclass

from game.params import WorldParams
from game.state import TerminalState

#: The maximum interval is judged this much early. A networked terminal's game clock is the
#: server's, slewed toward each new estimate by up to 10 µs a tick (the agent's loop clock), so
#: five 10-ms publications can span 49.95 ms of game time: judged exactly, the interval would
#: end at the sixth, 60 ms after the last state. A tick of slack keeps it at the fifth.
CLOCK_SLACK_S = 1e-3


@dataclass(frozen=True)
class DeadbandParams:
    #: Weber fraction of force (10 %: the just-noticeable difference of hand forces).
    k: float = 0.1
    #: Absolute floor (N): a change this small goes unfelt whatever the force.
    floor_n: float = 0.3
    #: Never longer than this without a state (half the 100-ms stale threshold).
    max_interval_s: float = 0.05

    @classmethod
    def for_predictor(cls, predictor: str) -> DeadbandParams:
        """The room's thresholds for the predictor its receivers run (docs/design.md §3.4).

        What a state left out costs is the receiver's prediction error until the next one, so
        the receivers' predictor sets how much may go unsent. The ILMP carries a hand between
        states well enough that a quarter of the hand's force (and 1.5 N) goes unsent with a
        triad's resultant force within half a point of sending every state, 75 % fewer states
        at 30 ms, on two cohorts (rooms of six: +1.3 and +0.5 points; bench/README.md,
        deadband thresholds).
        CVMP's and NMP's extrapolations do not (CVMP +10 points there): they keep the 10 %
        Weber fraction and the 0.3-N floor.
        """
        if predictor == "ilmp":
            return cls(k=0.25, floor_n=1.5)
        return cls()

    def __post_init__(self) -> None:
        if not (0.0 <= self.k < 1.0):
            raise ValueError(f"the Weber fraction k must be in [0, 1), not {self.k}")
        if self.floor_n < 0.0:
            raise ValueError("the deadband's force floor must be ≥ 0")
        if not (0.0 < self.max_interval_s <= 0.1):
            raise ValueError("max_interval_s must be in (0, 0.1] s (the stale threshold)")


class PerceptualDeadband:
    def __init__(
        self, params: DeadbandParams | None = None, world: WorldParams | None = None
    ) -> None:
        self.params = params or DeadbandParams()
        w = world or WorldParams()
        self._k_vc, self._b_vc = w.k_vc_n_per_m, w.b_vc_n_s_per_m
        self._k_s, self._b_s = w.k_sync_n_per_m, w.b_sync_n_s_per_m
        self._last: TerminalState | None = None
        self.offered = 0
        self.sent = 0

    def decide(self, state: TerminalState) -> bool:
        """Whether to send ``state`` (its ``t_sent_s`` is now); remembers a state it lets go."""
        self.offered += 1
        last = self._last
        if last is None or self._perceptible(last, state):
            self._last = state
            self.sent += 1
            return True
        return False

    def _perceptible(self, last: TerminalState, now: TerminalState) -> bool:
        p = self.params
        age = now.t_sent_s - last.t_sent_s
        if age >= p.max_interval_s - CLOCK_SLACK_S or now.flags != last.flags:
            return True
        threshold = p.k * abs(now.handle_force_n) + p.floor_n
        # What the receiver has without this packet: the last one at constant velocity.
        dx = abs(last.proxy_x_m + last.proxy_v_m_s * age - now.proxy_x_m)
        dv = abs(now.proxy_v_m_s - last.proxy_v_m_s)
        if self._k_vc * dx + self._b_vc * dv > threshold:
            return True
        dx = abs(last.box_x_m + last.box_v_m_s * age - now.box_x_m)
        dv = abs(now.box_v_m_s - last.box_v_m_s)
        if self._k_s * dx + self._b_s * dv > threshold:
            return True
        return abs(now.handle_force_n - last.handle_force_n) > threshold
