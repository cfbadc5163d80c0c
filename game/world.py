"""The local environment E_i of one terminal (paper: Methods, eq. 1–4).

E_i holds the terminal's own proxy P_ii (the measured handle), a copy P_ji of every remote proxy
(received, delayed, compensated by a predictor upstream) and the local replica O_i of the shared
box. The box is a rigid body stepped at a fixed 1 ms; the forces on it are computed here from
the coupling laws in :mod:`game.coupling`, so the same class renders the haptics in a terminal and
scores a trial in the headless runner.

Two kernels integrate the box, selected by ``kernel``:

* ``"pymunk"`` — the reference: a pymunk (Chipmunk) body in a space of its own.
* ``"fast"`` (the default) — Chipmunk's integrator for this one body written out in Python floats:
  a free body (no contacts, gravity 0, damping 1) moves under ``cpBodyUpdatePosition`` and
  ``cpBodyUpdateVelocity`` alone, and those are a handful of double operations. Doing them in the
  same order gives the same numbers bit for bit (``tests/game/test_world_kernel.py``) at a
  fraction of a pymunk ``Space.step``, which is most of a 1 kHz tick's cost otherwise.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any, Final

from game.conditions import Condition
from game.coupling import (
    coulomb_friction,
    end_stop_force,
    sync_force,
    task_force,
    virtual_coupling_force,
)
from game.params import WorldParams

#: A remote term as the world consumes it: position, velocity, fade weight in [0, 1].
RemoteTerm = tuple[float, float, float]

KERNELS: Final = ("fast", "pymunk")


class LocalEnvironment:
    """E_i: the box replica O_i and the couplings that act on it."""

    def __init__(
        self,
        params: WorldParams,
        n_users: int,
        condition: Condition = Condition.HAPTIC,
        x0_m: float = 0.0,
        kernel: str = "fast",
    ) -> None:
        if n_users < 1:
            raise ValueError("a local environment needs at least one user")
        if kernel not in KERNELS:
            raise ValueError(
                f"unknown world kernel {kernel!r}; choose one of: {', '.join(KERNELS)}"
            )
        self.params = params
        self.n_users = n_users
        self.condition = condition
        self.kernel = kernel
        # Visual co-op and Solo: the box feels only its own proxy (solo haptics).
        self.coupled = condition.coupled and n_users > 1
        # The parameters the step reads, held as plain attributes: a frozen dataclass lookup (and
        # the ``box_limit_m`` property) on every 1 ms tick is measurable; the values are the same.
        self._dt = params.dt_s
        self._k = params.k_vc_n_per_m
        self._b = params.b_vc_n_s_per_m
        self._k_sync = params.k_sync_n_per_m
        self._b_sync = params.b_sync_n_s_per_m
        self._viscous = params.viscous_n_s_per_m
        self._limit = params.box_limit_m
        self._wall_k = params.wall_k_n_per_m
        self._wall_b = params.wall_b_n_s_per_m
        self._resistance = params.resistance_n
        self._v_eps = params.friction_v_eps_m_s
        self._m = params.box_mass_kg
        # Chipmunk keeps 1/m and multiplies by it (cpBody.m_inv); so does the fast kernel.
        self._m_inv = 1.0 / params.box_mass_kg
        #: The reference kernel's pymunk space and body (None with the fast kernel).
        self.space: Any = None
        self.box: Any = None
        if kernel == "pymunk":
            import pymunk

            self.space = pymunk.Space()
            self.space.gravity = (0.0, 0.0)
            self.box = pymunk.Body(params.box_mass_kg, float("inf"))
            self.box.position = (x0_m, 0.0)
            shape = pymunk.Poly.create_box(self.box, (2 * params.box_half_width_m, 0.04))
            self.space.add(self.box, shape)
            self.x_m = float(self.box.position.x)
        else:
            # cpBodySetPosition adds the position to the (zero) centre-of-gravity offset.
            self.x_m = 0.0 + x0_m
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

        The force to render on the local handle is its reaction, −F_vc(i→o,i).

        This is the fast kernel: :meth:`step_reference` with the force laws of
        :mod:`game.coupling` written out in place (a call per law costs more than its
        arithmetic at 1 kHz) and Chipmunk's integrator for a free body in plain floats. Every
        operation is the reference's, in its order, so both give the same bits.
        """
        if self.box is not None:
            return self.step_reference(local_x_m, local_v_m_s, remote_proxies, remote_boxes)
        dt = self._dt
        # Forces at the position the box will have after this step (see step_reference).
        v_o = self.v_m_s
        x_o = self.x_m + v_o * dt
        k = self._k
        b = self._b
        # Eq. 1 for the local proxy (action = reaction on the hand).
        f_local = k * (local_x_m - x_o) + b * (local_v_m_s - v_o)
        f_task = f_local
        f_sync = 0.0
        if self.coupled:
            # Eq. 2: Σ_j w_j·F_vc(j→o,i) over the remote proxies (coupling.task_force).
            total = 0.0
            for x_p, v_p, w in remote_proxies:
                total += w * (k * (x_p - x_o) + b * (v_p - v_o))
            f_task += total
            # Eq. 3: the mean pull of the remote replicas (coupling.sync_force; n_users ≥ 2 here).
            k_s = self._k_sync
            b_s = self._b_sync
            total = 0.0
            for x_r, v_r, w in remote_boxes:
                total += w * (k_s * (x_r - x_o) + b_s * (v_r - v_o))
            f_sync = total / (self.n_users - 1)
        # F_env without the dry friction: viscous term, end stops (coupling.end_stop_force: a
        # one-sided spring-damper beyond ±limit), external load.
        lim = self._limit
        if x_o > lim:
            wall = -self._wall_k * (x_o - lim) - self._wall_b * v_o
            if not wall < 0.0:
                wall = 0.0
        elif x_o < -lim:
            wall = -self._wall_k * (x_o + lim) - self._wall_b * v_o
            if not wall > 0.0:
                wall = 0.0
        else:
            wall = 0.0
        f_env = -self._viscous * v_o + wall + self.external_force_n
        f_other = f_task + f_sync + f_env
        # Dry friction −R·tanh(v/v_ε), capped at what stops the box within the step
        # (coupling.coulomb_friction), on the velocity the box would reach without it.
        m = self._m
        v_free = v_o + f_other / m * dt
        if v_free == 0.0:
            friction = 0.0
        else:
            speed = abs(v_free)
            friction = self._resistance * math.tanh(speed / self._v_eps)
            stop = m * speed / dt
            if friction > stop:
                friction = stop
            if v_free > 0.0:
                friction = -friction
        # Eq. 4: M ẍ_o,i = F_task + F_sync + F_env. cpBodyUpdatePosition: p += (v + v_bias)·dt,
        # v_bias = 0 without contacts; then cpBodyUpdateVelocity: v = v·damping + (g + f·m_inv)·dt
        # with damping = 1ⁿ = 1 and g = 0. The zero terms stay: they decide the sign of a zero.
        self.x_m += (v_o + 0.0) * dt
        self.v_m_s = v_o + (0.0 + (f_other + friction) * self._m_inv) * dt
        self.local_coupling_n = f_local
        self.task_force_n = f_task
        self.sync_force_n = f_sync
        self.friction_n = friction
        return f_local

    def proxy_force(self, x_p: float, v_p: float, w: float) -> tuple[float, float]:
        """(force on the box, the displacement it is held over) of one remote proxy copy's
        term (eq. 1 with weight ``w``) at the point :meth:`step` evaluates it (x + v·dt). For
        the passivity layer (:mod:`game.passivity`), which needs the force before the step.

        The force set now moves the box in the *next* step, by (v + a·dt)·dt; the term's own
        share of a is counted (f/M), the other terms' not: at rest the force's own work is then
        f²·dt²/M > 0, twice the kinetic energy it gives, never zero.
        """
        dt = self._dt
        v_o = self.v_m_s
        f = w * virtual_coupling_force(self._k, self._b, x_p, v_p, self.x_m + v_o * dt, v_o)
        return f, (v_o + f * self._m_inv * dt) * dt

    def step_reference(
        self,
        local_x_m: float,
        local_v_m_s: float,
        remote_proxies: Sequence[RemoteTerm] = (),
        remote_boxes: Sequence[RemoteTerm] = (),
    ) -> float:
        """:meth:`step` as the equations read: the laws of :mod:`game.coupling`, then pymunk.

        The reference the fast kernel is held to; used by ``step`` with ``kernel="pymunk"``.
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
        # Eq. 4: M ẍ_o,i = F_task + F_sync + F_env, integrated by Chipmunk (semi-implicit Euler):
        # by pymunk with the reference kernel, in the same float operations without it.
        force = f_other + friction
        box = self.box
        if box is None:
            self.x_m += (v_o + 0.0) * dt
            self.v_m_s = v_o + (0.0 + force * self._m_inv) * dt
        else:
            box.force = (force, 0.0)
            self.space.step(dt)
            self.x_m = box.position.x
            self.v_m_s = box.velocity.x
        self.local_coupling_n = f_local
        self.task_force_n = f_task
        self.sync_force_n = f_sync
        self.friction_n = friction
        return f_local

    @property
    def kinetic_energy_j(self) -> float:
        return 0.5 * self.params.box_mass_kg * self.v_m_s * self.v_m_s
