"""The headless experiment runner: n simulated terminals + a link emulator, in virtual time.

One trial = n simulated people on n simulated robots, each robot driven by its own
:class:`~devices.terminal.Terminal`, all linked through per-directed-link emulators at 100 Hz,
and a referee (target, falling items, score) watching the mean box. Virtual time: the loop runs
as fast as the CPU allows and is bit-for-bit repeatable for a seed.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import asdict, dataclass, field
from typing import Any

import numpy as np

from devices.people.human import SimulatedHuman
from devices.people.params import PersonParams
from devices.people.population import sample_group
from devices.simulated_robot import RobotParams, SimulatedRobot
from devices.terminal import Terminal
from game import metrics
from game.catching import CatchField, CatchSpec
from game.conditions import Condition
from game.latency import Link, LinkProfile
from game.params import T_LOC_S, WorldParams
from game.state import TerminalState
from game.trajectory import Trajectory, make_trajectory
from predictors.registry import load_bundle


@dataclass(frozen=True)
class TrialConfig:
    condition: Condition = Condition.HAPTIC
    users: int = 3
    resistance_n: float = 10.0
    predictor: str = "cvmp"
    link: LinkProfile = field(default_factory=LinkProfile)
    #: Per-pair links (i, j, profile), both directions, overriding ``link`` — e.g. the paper's
    #: three intercity links A–B, A–C, B–C in one triad.
    pair_links: tuple[tuple[int, int, LinkProfile], ...] = ()
    seconds: float = 20.0
    #: Root seed; population, trajectory, robots and links derive theirs from it unless given.
    seed: int = 1
    population_seed: int | None = None
    trajectory_seed: int | None = None
    population: str = "healthy"
    trajectory: str = "multisine"
    #: Explicit people (overrides the population draw); must have ``users`` entries.
    people: tuple[PersonParams, ...] | None = None
    #: Samples before this are not analysed: people start from rest, remote terms ramp in.
    warmup_s: float = 1.0
    world: WorldParams = field(default_factory=WorldParams)
    robot: RobotParams = field(default_factory=RobotParams)
    #: ILMP model file (default: the shipped model); a path so configs stay picklable.
    model_path: str | None = None

    def __post_init__(self) -> None:
        if self.users < 1:
            raise ValueError("users must be ≥ 1")
        if self.condition is Condition.SOLO and self.users != 1:
            raise ValueError("the solo condition has exactly one user")
        if not self.seconds > self.warmup_s:
            raise ValueError(f"seconds must exceed the {self.warmup_s:g}-s warm-up")
        if self.resistance_n < 0 or not math.isfinite(self.resistance_n):
            raise ValueError("resistance must be a finite force ≥ 0 N")
        if self.people is not None and len(self.people) != self.users:
            raise ValueError("people must have one entry per user")

    def describe(self) -> dict[str, Any]:
        pop_seed, traj_seed, _ = self._seeds()
        d: dict[str, Any] = {
            "condition": self.condition.value,
            "users": self.users,
            "resistance_n": self.resistance_n,
            "predictor": self.predictor,
            "link": asdict(self.link),
            **(
                {"pair_links": [[i, j, asdict(p)] for i, j, p in self.pair_links]}
                if self.pair_links
                else {}
            ),
            "seconds": self.seconds,
            "seed": self.seed,
            "population_seed": pop_seed,
            "trajectory_seed": traj_seed,
            "population": self.population,
            "trajectory": self.trajectory,
        }
        if self.predictor == "ilmp":
            d["model"] = self.model_path or "default"
        return d

    def _seeds(self) -> tuple[int, int, list[int]]:
        ss = np.random.SeedSequence(self.seed)
        children = [int(c.generate_state(1)[0]) for c in ss.spawn(4 + 4 * self.users)]
        pop = self.population_seed if self.population_seed is not None else children[0] % 2**31
        traj = self.trajectory_seed if self.trajectory_seed is not None else children[1] % 2**31
        return pop, traj, children[2:]


@dataclass
class TrialLog:
    """1 kHz arrays of one trial (analysed and plotted by the benchmarks)."""

    dt_s: float
    t_s: np.ndarray
    target_x: np.ndarray
    box_x: np.ndarray
    box_v: np.ndarray
    hand_x: np.ndarray  # (samples, users) measured proxy positions
    handle_force: np.ndarray  # (samples, users)
    command_force: np.ndarray  # (samples, users)
    replica_x: np.ndarray  # (samples, users)
    #: copy_x[(i, j)]: terminal i's compensated copy of user j's proxy (NaN before data).
    copy_x: dict[tuple[int, int], np.ndarray]
    energy_j: np.ndarray
    #: Every state packet each terminal published (100 Hz), per user — what partners received.
    packets: list[list[TerminalState]] = field(default_factory=list)


@dataclass
class TrialResult:
    config: TrialConfig
    metrics: dict[str, Any]
    log: TrialLog | None = None


ProgressFn = Callable[[float], None]


def run_trial(
    config: TrialConfig, *, keep_log: bool = False, progress: ProgressFn | None = None
) -> TrialResult:
    """Run one trial in virtual time and return its metrics (and, if asked, its 1 kHz log)."""
    dt = T_LOC_S
    n = config.users
    pop_seed, traj_seed, seeds = config._seeds()
    people = (
        list(config.people)
        if config.people is not None
        else sample_group(pop_seed, size=n, kind=config.population)
    )
    target: Trajectory = make_trajectory(config.trajectory, traj_seed, config.seconds + 5.0)
    world = config.world.with_resistance(config.resistance_n)
    x0 = target.position(0.0)
    robots = [
        SimulatedRobot(seeds[4 * i], config.robot, hand_mass_kg=people[i].hand_mass_kg, x0_m=x0)
        for i in range(n)
    ]
    humans = [SimulatedHuman(people[i], seeds[4 * i + 1], target, dt_s=dt) for i in range(n)]
    model = load_bundle(config.model_path) if config.predictor == "ilmp" else None
    terminals = [
        Terminal(
            i,
            n,
            robots[i],
            world,
            config.condition,
            config.predictor,
            x0_m=x0,
            target=target,
            model=model,
        )
        for i in range(n)
    ]
    profiles = {(i, j): config.link for i in range(n) for j in range(n) if i != j}
    for i, j, profile in config.pair_links:
        profiles[(i, j)] = profiles[(j, i)] = profile
    links: dict[tuple[int, int], Link[TerminalState]] = {
        (i, j): Link(p, seeds[4 * i + 2] ^ (j * 7919)) for (i, j), p in profiles.items()
    }
    field_ = CatchField(CatchSpec(box_half_width_m=world.box_half_width_m), target, seeds[3 + 0])

    steps = round(config.seconds / dt)
    t_log: list[float] = []
    target_log: list[float] = []
    box_log: list[float] = []
    boxv_log: list[float] = []
    hand_log: list[list[float]] = [[] for _ in range(n)]
    force_log: list[list[float]] = [[] for _ in range(n)]
    cmd_log: list[list[float]] = [[] for _ in range(n)]
    replica_log: list[list[float]] = [[] for _ in range(n)]
    copy_log: dict[tuple[int, int], list[float]] = {k: [] for k in links}
    energy_log: list[float] = []
    packet_log: list[list[TerminalState]] = [[] for _ in range(n)]
    pairs = [(i, s, j) for i in range(n) for s, j in enumerate(terminals[i].remotes)]
    link_items = list(links.items())
    inv_n = 1.0 / n
    nan = math.nan
    report_every = max(1, steps // 40)
    max_cmd = 0.0

    for k in range(steps):
        t = k * dt
        for (_src, dst), link in link_items:
            for arrived in link.deliver(t):
                terminals[dst].receive(arrived, t)
        for i in range(n):
            pkt = terminals[i].step(t)
            if pkt is not None:
                packet_log[i].append(pkt)
                for j in range(n):
                    if j != i:
                        links[(i, j)].send(t, pkt)
        box_sum = 0.0
        boxv_sum = 0.0
        energy = 0.0
        for i in range(n):
            term = terminals[i]
            robot = robots[i]
            w = term.world
            f_arm = humans[i].step(t, robot.x_m, robot.v_m_s, w.x_m)
            robot.physics_step(f_arm)
            r = term.last_reading
            hand_log[i].append(r.position_m)
            force_log[i].append(r.handle_force_n)
            c = term.last_command_n
            cmd_log[i].append(c)
            if c > max_cmd:
                max_cmd = c
            elif -c > max_cmd:
                max_cmd = -c
            replica_log[i].append(w.x_m)
            box_sum += w.x_m
            boxv_sum += w.v_m_s
            m_r = robot.params.moving_mass_kg + robot.hand_mass_kg
            energy += w.kinetic_energy_j + 0.5 * m_r * robot.v_m_s * robot.v_m_s
        for i, s, j in pairs:
            term = terminals[i]
            copy_log[(i, j)].append(term.copy_proxy_x[s] if term.copy_weight[s] > 0.0 else nan)
        box_x = box_sum * inv_n
        field_.step(t, dt, box_x)
        t_log.append(t)
        target_log.append(target.position(t))
        box_log.append(box_x)
        boxv_log.append(boxv_sum * inv_n)
        energy_log.append(energy)
        if progress is not None and k % report_every == 0:
            progress(k / steps)
    if progress is not None:
        progress(1.0)

    log = TrialLog(
        dt_s=dt,
        t_s=np.asarray(t_log),
        target_x=np.asarray(target_log),
        box_x=np.asarray(box_log),
        box_v=np.asarray(boxv_log),
        hand_x=np.asarray(hand_log).T,
        handle_force=np.asarray(force_log).T,
        command_force=np.asarray(cmd_log).T,
        replica_x=np.asarray(replica_log).T,
        copy_x={k: np.asarray(v) for k, v in copy_log.items()},
        energy_j=np.asarray(energy_log),
        packets=packet_log,
    )
    result_metrics = analyse(config, log, field_, terminals, max_cmd)
    return TrialResult(config, result_metrics, log if keep_log else None)


def analyse(
    config: TrialConfig,
    log: TrialLog,
    field_: CatchField,
    terminals: list[Terminal],
    max_command_n: float,
) -> dict[str, Any]:
    """The metrics of one trial, as the ``--json`` output documents them."""
    a = log.t_s >= config.warmup_s
    n = config.users
    forces = log.handle_force[a]
    applied = metrics.applied_force_n(forces)
    steady = metrics.steady_mask(log.box_v, log.dt_s)[a]
    R = config.resistance_n
    steady_force = metrics.resultant_force_n(forces[steady]) if steady.any() else float("nan")
    pos_err: list[float] = []
    overshoot: list[float] = []
    for (_i, j), cx in log.copy_x.items():
        true_x = log.hand_x[a, j]
        pos_err.append(metrics.copy_error_mm(cx[a], true_x))
        overshoot.append(metrics.reversal_overshoot_mm(cx[a], true_x, log.dt_s))
    replica_spread = (
        float(np.mean(np.max(log.replica_x[a], axis=1) - np.min(log.replica_x[a], axis=1)) * 1e3)
        if n > 1
        else 0.0
    )
    out: dict[str, Any] = {
        "config": config.describe(),
        "score": round(field_.score, 6),
        "caught": field_.caught,
        "dropped": field_.dropped,
        "tracking_mae_cm": metrics.tracking_mae_cm(log.box_x[a], log.target_x[a]),
        "applied_force_n": applied,
        "resultant_force_n": metrics.resultant_force_n(forces),
        "steady_resultant_force_n": steady_force,
        "steady_fraction": float(np.mean(steady)),
        "force_error_vs_target_pct": (
            metrics.force_error_pct(steady_force, R) if R > 0 and steady.any() else None
        ),
        "normalised_effort": metrics.normalised_effort(applied, R) if R > 0 else None,
        "position_error_mm": float(np.mean(pos_err)) if pos_err else None,
        "reversal_overshoot_mm": float(np.mean(overshoot)) if overshoot else None,
        "replica_spread_mm": replica_spread,
        "max_rendered_force_n": max_command_n,
        "max_energy_j": float(np.max(log.energy_j)),
        "predictor_stats": predictor_stats(terminals),
        "safety": {
            "clipped_ticks": sum(t.safety.clipped_ticks for t in terminals),
            "faults": sum(t.safety.faults for t in terminals),
            "stale_fade_outs": sum(f.fade_outs for t in terminals for f in t.fades),
        },
    }
    rounded: dict[str, Any] = _rounded(out)
    return rounded


def predictor_stats(terminals: list[Terminal]) -> dict[str, Any]:
    """ILMP guard counters over all remote copies (zeros for NMP and CVMP)."""
    preds = [p for t in terminals for p in (*t.proxy_predictors, *t.box_predictors)]
    made = sum(getattr(p, "predictions", 0) for p in preds)
    saturated = sum(getattr(p, "saturated", 0) for p in preds)
    return {
        "predictions": made,
        "guard_saturated": saturated,
        "fallbacks": sum(getattr(p, "fallbacks", 0) for p in preds),
        "guard_saturated_rate": saturated / made if made else 0.0,
    }


def _rounded(value: Any) -> Any:
    """Round floats to 6 significant decimals so the JSON is stable and readable."""
    if isinstance(value, float):
        if not math.isfinite(value):
            return None
        return round(value, 6)
    if isinstance(value, dict):
        return {k: _rounded(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [_rounded(v) for v in value]
    return value
