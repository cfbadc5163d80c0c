"""Time-domain passivity for the delayed couplings of eq. 1–2 (docs/design.md §3.3).

A partner j reaches terminal i's box replica O_i only through the network: its proxy copy P_ji
(eq. 1–2) and its replica copy (eq. 3), both late by the link's delay. A delayed spring-damper is
not passive: it can hand the box more energy than the partner's hand ever put in, and with
relaxed arms that shows as a limit cycle. This module keeps each partner's proxy term passive.
(The replica sync, eq. 3, stays on the delay gain schedule: its job is to remove disagreement
between replicas that no hand pays for; under a budget of hand energy it left the replicas of
relaxed arms 95 mm apart, docs/design.md §3.3.)

* **Observer** (Ryu & Hannaford 2002): per partner, the energy its term has delivered to O_i
  (``e_out``) and the energy O_i has pushed back into it (``e_reflected``), each booked as the
  work of the force that was *held* over the step, f(k−1)·(x(k) − x(k−1)): the displacement the
  box makes in a step is known when the step starts (symplectic Euler moves it with the velocity
  it has), so nothing is approximated as f·v·dt and no sampling artefact creates energy.
* **Budget** with energy reflection (Panzirsch, Ryu & Ferre 2019): what the partner's terms may
  deliver is the energy the partner's hand has put into the shared box (``e_remote``, its
  cumulative input, sent in its state packets and only ever growing, so a late, lost or reordered
  packet can only understate it) plus what O_i has stored in these same terms (a spring pushed
  in by the box may push back). Budget = e_remote + e_reflected − e_out ≥ 0 is passivity.
* **Tank** (Franken et al. 2011, the two-layer approach's bounded energy tank): the budget is
  held to at most ``tank_cap_j``; what the partner's hand puts in beyond it is forfeited. Energy
  banked while the hands pushed steadily would otherwise be there to spend all at once later, on
  a delayed spring pulling the box the wrong way: with the cap, rooms of active people at
  100–150 ms reach the force limit far less often (docs/design.md §3.3 has the sweep).
* **Controller** (Ryu & Hannaford 2002; Artigas et al. 2010 for the bookkeeping): before a step,
  if the partner's force over the predicted displacement would need more than the budget, the
  force is scaled down to what the budget pays for (never reversed, never amplified: the scale is
  in [0, 1], the equivalent of a damper that dissipates exactly the excess). A prediction error
  can still overdraw a step; that deficit is booked and the next steps pay it back first.

Prediction comes first, passivity is the safety net: the ports see the predicted copies' forces.

Sans-IO and deterministic: plain floats in, plain floats out.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Final, Literal

#: How a room's remote couplings meet a long delay, as a therapist picks it and the ``start``
#: message carries it: "gain", the delay gain schedule (docs/design.md §3.2), or "passivity",
#: the paper's gains held passive by this module (§3.3).
RoomChannel = Literal["gain", "passivity"]
ROOM_CHANNELS: Final[tuple[RoomChannel, ...]] = ("gain", "passivity")
#: The most energy a partner's terms may hold in store (J). Swept on the channel benchmark's
#: cohort at 100 and 150 ms (docs/design.md §3.3): 0.2 J had the fewest trials at the force limit
#: (1 J and no cap let more through, 0.05 J cut the ILMP's force fidelity).
TANK_CAP_J: Final = 0.2


@dataclass
class PassivityPort:
    """The observer and controller for one partner's terms at one terminal."""

    #: The budget's ceiling (J; ``math.inf``: no tank, the plain energy-reflection books).
    tank_cap_j: float = TANK_CAP_J
    #: Energy the partner's hand has put in, as last received (J; only grows).
    e_remote: float = 0.0
    #: Energy the partner's terms have delivered to the box (J).
    e_out: float = 0.0
    #: Energy the box has pushed back into the partner's terms (J): the reflection store.
    e_reflected: float = 0.0
    #: Energy the controller has dissipated (J): what the terms would have delivered beyond it.
    e_dissipated: float = 0.0
    #: Energy forfeited to the tank's cap (J): received or reflected, never to be delivered.
    e_forfeit: float = 0.0
    #: Worst overdraw of the budget seen (J; 0 = never generated). The budget is never more than
    #: e_remote + e_reflected − e_out, so neither is this overdraw less than the plain one.
    worst_generated_j: float = 0.0
    #: Steps on which the controller cut the force, and all steps seen.
    active_steps: int = 0
    steps: int = 0
    #: The force held over the current step (N, after the controller).
    _held_n: float = 0.0

    def on_remote_energy(self, e_j: float) -> None:
        """The partner's cumulative input energy from a packet; a smaller (older) one is ignored."""
        if e_j > self.e_remote:
            self.e_remote = e_j
            self._spill()

    @property
    def budget_j(self) -> float:
        return self.e_remote + self.e_reflected - self.e_out - self.e_forfeit

    def _spill(self) -> None:
        """Forfeit what the budget holds beyond the tank's cap."""
        over = self.budget_j - self.tank_cap_j
        if over > 0.0:
            self.e_forfeit += over

    def book(self, dx_m: float) -> None:
        """The box moves ``dx_m`` this step under the force held since the last one: its work."""
        w = self._held_n * dx_m
        if w > 0.0:
            self.e_out += w
            over = -self.budget_j
            if over > self.worst_generated_j:
                self.worst_generated_j = over
        elif w < 0.0:
            self.e_reflected -= w
            self._spill()

    def limit(self, force_n: float, dx_next_m: float) -> float:
        """The scale in [0, 1] for the partner's ``force_n`` over a step predicted to move the box
        ``dx_next_m``; the scaled force is held until the next :meth:`book`."""
        self.steps += 1
        w = force_n * dx_next_m
        scale = 1.0
        if w > 0.0:
            budget = self.budget_j
            if w > budget:
                scale = budget / w if budget > 0.0 else 0.0
                self.e_dissipated += w * (1.0 - scale)
                self.active_steps += 1
        self._held_n = force_n * scale
        return scale

    def idle(self) -> None:
        """The partner's terms act on nothing this step (stale, faded out, not yet heard)."""
        self._held_n = 0.0


class HandPort:
    """The energy a terminal's hand puts into the shared box, as its partners may spend it.

    The hand does work F·Δx on its local coupling over each step (the coupling's force
    F_vc(i→o,i) held over the step times the handle's displacement; the motor renders −F on the
    hand). Positive work is input; negative work is the world handing energy back to the arm.
    What is reported (:attr:`reported_j`, in the state packets) is the input *after the hand's
    own outputs are paid* (Ryu & Preusche 2007's input energy, with the debt-first rule of the
    energy-reflection scheme): an arm that is only being shaken (its net work ≤ 0) grants its
    partners nothing new, so a limit cycle driven through relaxed arms finds no energy to feed
    on, while a hand that pushes the box against the task grants what it does. The report only
    grows, so a lost or reordered packet can only understate it.
    """

    def __init__(self) -> None:
        self.reported_j = 0.0
        #: Energy handed back to the arm and not yet paid for by later input (J, ≥ 0).
        self.debt_j = 0.0
        #: Plain totals of positive and negative work (J), for the books.
        self.input_j = 0.0
        self.output_j = 0.0

    def book(self, force_n: float, dx_m: float) -> None:
        w = force_n * dx_m
        if w > 0.0:
            self.input_j += w
            debt = self.debt_j
            if w <= debt:
                self.debt_j = debt - w
            else:
                self.debt_j = 0.0
                self.reported_j += w - debt
        elif w < 0.0:
            self.output_j -= w
            self.debt_j -= w
