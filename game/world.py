"""The local environment E_i of one terminal, on pymunk (paper: Methods, eq. 1–4).

E_i holds the terminal's own proxy P_ii (the measured handle), a copy P_ji of every remote proxy
(received, delayed, compensated by a predictor upstream) and the local replica O_i of the shared
box. The box is a pymunk body stepped at a fixed 1 ms; the forces on it are computed here from
the coupling laws in :mod:`game.coupling`, so the same class renders the haptics in a terminal and
scores a trial in the headless runner.
"""

from __future__ import annotations

from collections.abc import Sequence

import pymunk

from game.conditions import Condition
from game.coupling import coulomb_friction, end_stop_force, sync_force, task_force
from game.params import WorldParams

#: A remote term as the world consumes it: position, velocity, fade weight in [0, 1].
RemoteTerm = tuple[float, float, float]


class LocalEnvironment:
    """E_i: the box replica O_i and the couplings that act on it."""

    def __init__(
        self,
        params: WorldParams,
        n_users: int,
        condition: Condition = Condition.HAPTIC,
        x0_m: float = 0.0,
    ) -> None:
        if n_users < 1:
            raise ValueError("a local environment needs at least one user")
        self.params = params
        self.n_users = n_users
        self.condition = condition
        # Visual co-op and Solo: the box feels only its own proxy (solo haptics).
        self.coupled = condition.coupled and n_users > 1
        self.space = pymunk.Space()
        self.space.gravity = (0.0, 0.0)
        self.box = pymunk.Body(params.box_mass_kg, float("inf"))
        self.box.position = (x0_m, 0.0)
        shape = pymunk.Poly.create_box(self.box, (2 * params.box_half_width_m, 0.04))
        self.space.add(self.box, shape)
        self.x_m = x0_m
        self.v_m_s = 0.0
        #: Optional external load on the box (F_env), N.
        self.external_force_n = 0.0
        # Last step's terms, for logging and tests.
        self.local_coupling_n = 0.0
        self.task_force_n = 0.0
        self.sync_force_n = 0.0
        self.friction_n = 0.0

    def step(
        self,
        local_x_m: float,
        local_v_m_s: float,
        remote_proxies: Sequence[RemoteTerm] = (),
        remote_boxes: Sequence[RemoteTerm] = (),
    ) -> float:
        """Advance the box by one fixed step; return F_vc(i→o,i), the local coupling force.

        The force to render on the local handle is its reaction, −F_vc(i→o,i) (DESIGN §3).
        """
        p = self.params
        # pymunk (Chipmunk) moves positions with the *old* velocity, then updates velocities
        # from the forces. Evaluating the forces at the position the box will have after this
        # step, x + v·dt, makes the pair symplectic Euler — explicit Euler would slowly pump
        # energy into the stiff end stops and couplings.
        v_o = self.v_m_s
        x_o = self.x_m + v_o * p.dt_s
        k = p.k_vc_n_per_m
        b = p.b_vc_n_s_per_m
        # Eq. 1 for the local proxy; evaluated before the step so that the force on the box and
        # the reaction on the hand are the same number (action = reaction).
        f_local = k * (local_x_m - x_o) + b * (local_v_m_s - v_o)
        f_task = f_local
        f_sync = 0.0
        if self.coupled:
            # Eq. 2: Σ_j F_vc(j→o,i) over the remote proxies; eq. 3: replica synchronisation.
            f_task += task_force(k, b, remote_proxies, x_o, v_o)
            f_sync = sync_force(
                p.k_sync_n_per_m, p.b_sync_n_s_per_m, remote_boxes, x_o, v_o, self.n_users
            )
        # F_env without the dry friction: viscous term, end stops, external load.
        f_env = (
            -p.viscous_n_s_per_m * v_o
            + end_stop_force(x_o, v_o, p.box_limit_m, p.wall_k_n_per_m, p.wall_b_n_s_per_m)
            + self.external_force_n
        )
        f_other = f_task + f_sync + f_env
        m = p.box_mass_kg
        dt = p.dt_s
        friction = coulomb_friction(
            p.resistance_n, p.friction_v_eps_m_s, v_o + f_other / m * dt, m, dt
        )
        # Eq. 4: M ẍ_o,i = F_task + F_sync + F_env, integrated by pymunk (semi-implicit Euler).
        self.box.force = (f_other + friction, 0.0)
        self.space.step(dt)
        self.x_m = self.box.position.x
        self.v_m_s = self.box.velocity.x
        self.local_coupling_n = f_local
        self.task_force_n = f_task
        self.sync_force_n = f_sync
        self.friction_n = friction
        return f_local

    @property
    def kinetic_energy_j(self) -> float:
        return 0.5 * self.params.box_mass_kg * self.v_m_s * self.v_m_s
