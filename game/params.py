"""Physical constants of the shared virtual environment (paper: Methods, eq. 1–4).

SI units inside; names carry units where a number crosses a boundary. Where each value comes from
is in ``docs/design.md`` §3.1. The coupled room is held stable with these values, with people in
the loop and without, at delays from 0 to 100 ms, by ``tests/test_headless.py``
(``test_the_coupled_room_stays_bounded_with_people_in_the_loop``,
``test_a_perturbed_room_settles_instead_of_oscillating``); the force laws themselves by
``tests/game/test_coupling.py``.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

#: Rail travel of the robot terminal (paper: 600 mm, anthropometric arm length).
RAIL_HALF_LENGTH_M = 0.30
#: Local haptic loop period T_loc (paper: 1 ms) and network period T_net (paper: 10 ms).
T_LOC_S = 0.001
T_NET_S = 0.010
#: Task resistance levels of the paper's force-rendering experiment (Fig. 1B).
RESISTANCE_LEVELS_N = (4.0, 10.0, 20.0)


@dataclass(frozen=True)
class WorldParams:
    """Parameters of one local environment E_i."""

    box_mass_kg: float = 1.0
    #: Virtual coupling proxy → box, eq. 1. The dampers are twice the starting 20 N·s/m:
    #: with people in the loop, 20 let 2-user rooms at 50 ms (NMP) burst into ±30-N, 4-Hz
    #: vibrations; 40 halves their energy, and in steady strokes (no relative motion) it costs
    #: no force. ``tests/test_headless.py`` holds every delay 0–100 ms to account.
    k_vc_n_per_m: float = 800.0
    b_vc_n_s_per_m: float = 40.0
    #: Synchronisation coupling between box replicas, eq. 3.
    k_sync_n_per_m: float = 400.0
    b_sync_n_s_per_m: float = 40.0
    #: Task resistance R of F_env: smooth Coulomb friction −R·tanh(v/v_ε).
    resistance_n: float = 10.0
    friction_v_eps_m_s: float = 0.005
    #: A small viscous term of F_env. Kept small on purpose: it adds b·|v| to the force the users
    #: must produce and so shows up directly as force-rendering error against R.
    viscous_n_s_per_m: float = 0.02
    #: Rail end stops: stiff spring-damper walls at ±(rail half length − box half width).
    wall_k_n_per_m: float = 20000.0
    wall_b_n_s_per_m: float = 100.0
    rail_half_length_m: float = RAIL_HALF_LENGTH_M
    box_half_width_m: float = 0.03
    dt_s: float = T_LOC_S

    def with_resistance(self, resistance_n: float) -> WorldParams:
        return replace(self, resistance_n=resistance_n)

    @property
    def box_limit_m(self) -> float:
        """Largest |x| of the box centre before it touches an end stop."""
        return self.rail_half_length_m - self.box_half_width_m
