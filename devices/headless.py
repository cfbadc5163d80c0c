"""The headless experiment runner: n simulated terminals + a link emulator, in virtual time.

One trial = n simulated people on n simulated robots, each robot driven by its own
:class:`~devices.terminal.Terminal`, all linked through per-directed-link emulators at 100 Hz,
and a referee (target, falling items, score) watching the mean box. Virtual time: the loop runs
as fast as the CPU allows and is bit-for-bit repeatable for a seed.

The trial is a :class:`~devices.trial_session.TrialSession` over the rig :func:`build_rig` makes
from the config's :class:`~game.trial_plan.TrialPlan` (root seed layout, ``game.seeds``); this
module adds the 1 kHz log and the analysis (:func:`game.trial_metrics.trial_metrics`, plus the
remote-copy metrics only a headless trial can see).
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
from devices.terminal import CHANNELS, Terminal
from devices.trial_session import PersonOnRobot, Plant, Rig, TrialSession
from game import metrics
from game.catching import CatchField, CatchSpec
from game.conditions import Condition
from game.deadband import DeadbandParams
from game.latency import Link, LinkProfile
from game.params import T_LOC_S, WorldParams
from game.seeds import SeedLayout
from game.state import TerminalState
from game.trajectory import Trajectory
from game.trial_metrics import (
    MOVEMENT_FS_HZ,
    WARMUP_S,
    HandTrack,
    analysed,
    movement_report,
    trial_metrics,
)
from game.trial_plan import TrialPlan
from predictors.ilmp import ILMPOptions
from predictors.registry import load_bundle


@dataclass(frozen=True)
class TrialConfig:
    """A headless trial as the CLI, the benchmarks and the dataset ask for it: the game's
    :class:`~game.trial_plan.TrialPlan` (:attr:`plan`, made from these fields with the root seed
    layout) and who plays it — the population drawn or the people given, the robots' parameters
    and the ILMP model file."""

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
    world: WorldParams = field(default_factory=WorldParams)
    robot: RobotParams = field(default_factory=RobotParams)
    #: ILMP model file (default: the shipped model); a path so configs stay picklable.
    model_path: str | None = None
    #: ILMP runtime switches for ablations (guard off, damper velocity lag); None = as shipped.
    ilmp_options: ILMPOptions | None = None
    #: The remote couplings under long delay: "gain" (the delay gain schedule) or "passivity"
    #: (the paper's gains with the time-domain passivity layer, game.passivity).
    channel: str = "gain"
    #: A perceptual deadband on every terminal's state stream (None: a state every T_net).
    deadband: DeadbandParams | None = None
    #: The game's side of this trial (derived from the fields above).
    plan: TrialPlan = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        object.__setattr__(self, "plan", self.plan_for(self.seed))
        if not self.seconds > WARMUP_S:
            raise ValueError(f"seconds must exceed the {WARMUP_S:g}-s warm-up")
        if self.people is not None and len(self.people) != self.users:
            raise ValueError("people must have one entry per user")
        if self.channel not in CHANNELS:
            raise ValueError(f"channel must be one of {', '.join(CHANNELS)}, not {self.channel!r}")

    def plan_for(self, seed: int) -> TrialPlan:
        """This trial's plan with the root seed ``seed`` (pinned population/target seeds stay)."""
        return TrialPlan(
            condition=self.condition,
            users=self.users,
            resistance_n=self.resistance_n,
            predictor=self.predictor,
            seconds=self.seconds,
            trajectory=self.trajectory,
            seeds=SeedLayout.root(seed, self.users, self.population_seed, self.trajectory_seed),
            link=self.link,
            pair_links=self.pair_links,
            world=self.world,
        )

    def describe(self) -> dict[str, Any]:
        seeds = self.plan.seeds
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
            "population_seed": seeds.population,
            "trajectory_seed": seeds.trajectory,
            "population": self.population,
            "trajectory": self.trajectory,
        }
        if self.channel != "gain":
            d["channel"] = self.channel
        if self.deadband is not None:
            d["deadband"] = asdict(self.deadband)
        if self.predictor == "ilmp":
            d["model"] = self.model_path or "default"
            if self.ilmp_options is not None:
                d["ilmp_options"] = asdict(self.ilmp_options)
        return d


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


@dataclass(kw_only=True)
class HeadlessRig(Rig):
    """A headless trial's rig: simulated people on simulated robots, the links, the referee."""

    robots: list[SimulatedRobot]
    target: Trajectory
    field: CatchField


def build_rig(config: TrialConfig, seed: int | None = None) -> HeadlessRig:
    """Everything one headless trial steps, seeded by the root layout (``game.seeds``)."""
    plan = config.plan if seed is None else config.plan_for(seed)
    seeds = plan.seeds
    dt = T_LOC_S
    n = plan.users
    people = (
        list(config.people)
        if config.people is not None
        else sample_group(_population_seed(seeds), size=n, kind=config.population)
    )
    target = plan.target()
    world = plan.world_params()
    x0 = target.position(0.0)
    robots = [
        SimulatedRobot(seeds.robot[i], config.robot, hand_mass_kg=people[i].hand_mass_kg, x0_m=x0)
        for i in range(n)
    ]
    humans = [SimulatedHuman(people[i], seeds.human[i], target, dt_s=dt) for i in range(n)]
    model = load_bundle(config.model_path) if plan.predictor == "ilmp" else None
    terminals = [
        Terminal(
            i,
            n,
            robots[i],
            world,
            plan.condition,
            plan.predictor,
            x0_m=x0,
            target=target,
            model=model,
            ilmp_options=config.ilmp_options,
            channel=config.channel,
            deadband=config.deadband,
        )
        for i in range(n)
    ]
    links: dict[tuple[int, int], Link[TerminalState]] = {
        (i, j): Link(p, seeds.link(i, j)) for (i, j), p in plan.link_profiles().items()
    }
    plants: list[Plant] = [PersonOnRobot(r, h) for r, h in zip(robots, humans, strict=True)]
    return HeadlessRig(
        terminals=terminals,
        plants=plants,
        links=links,
        robots=robots,
        target=target,
        field=CatchField(
            CatchSpec(box_half_width_m=world.box_half_width_m), target, seeds.catch_field
        ),
    )


def _population_seed(seeds: SeedLayout) -> int:
    if seeds.population is None:
        raise ValueError(f"the {seeds.layout} layout has no population seed")
    return seeds.population


def run_trial(
    config: TrialConfig, *, keep_log: bool = False, progress: ProgressFn | None = None
) -> TrialResult:
    """Run one trial in virtual time and return its metrics (and, if asked, its 1 kHz log)."""
    dt = T_LOC_S
    n = config.users
    session = TrialSession(lambda seed: build_rig(config, seed))
    rig = session.reset()
    terminals, robots, target, field_ = rig.terminals, rig.robots, rig.target, rig.field

    steps = round(config.seconds / dt)
    t_log: list[float] = []
    target_log: list[float] = []
    box_log: list[float] = []
    boxv_log: list[float] = []
    hand_log: list[list[float]] = [[] for _ in range(n)]
    force_log: list[list[float]] = [[] for _ in range(n)]
    cmd_log: list[list[float]] = [[] for _ in range(n)]
    replica_log: list[list[float]] = [[] for _ in range(n)]
    copy_log: dict[tuple[int, int], list[float]] = {k: [] for k in rig.links}
    energy_log: list[float] = []
    packet_log: list[list[TerminalState]] = [[] for _ in range(n)]
    pairs = [(i, s, j) for i in range(n) for s, j in enumerate(terminals[i].remotes)]
    inv_n = 1.0 / n
    nan = math.nan
    report_every = max(1, steps // 40)
    max_cmd = 0.0

    for k in range(steps):
        t = k * dt
        published = session.step(t)
        box_sum = 0.0
        boxv_sum = 0.0
        energy = 0.0
        for i in range(n):
            pkt = published[i]
            if pkt is not None:
                packet_log[i].append(pkt)
            term = terminals[i]
            robot = robots[i]
            w = term.world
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
    # Each user's hand at the networked trials' 100 Hz (the packets carry the same encoder
    # reading), so the movement metrics are the referee's, computed the same way.
    every = max(1, round(1.0 / (MOVEMENT_FS_HZ * log.dt_s)))
    hands = [
        HandTrack(log.t_s[::every], log.hand_x[::every, j], log.target_x[::every])
        for j in range(config.users)
    ]
    m = trial_metrics(
        log.t_s,
        log.box_x,
        log.box_v,
        log.target_x,
        log.handle_force,
        log.dt_s,
        config.resistance_n,
        hands=hands,
    )
    if m is None:  # TrialConfig refuses trials that end within the warm-up
        raise ValueError(f"a {config.seconds:g}-s trial has no samples after the warm-up")
    a = analysed(log.t_s)
    n = config.users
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
        "tracking_mae_cm": m.tracking_mae_cm,
        "applied_force_n": m.applied_force_n,
        "resultant_force_n": m.resultant_force_n,
        "steady_resultant_force_n": m.steady_resultant_force_n,
        "steady_fraction": m.steady_fraction,
        "force_error_vs_target_pct": m.force_error_vs_target_pct,
        "normalised_effort": m.normalised_effort,
        # Per user, in slot order (game.movement; null where a measure cannot be computed).
        "movement": [movement_report(mv) for mv in (m.movement or [])],
        "position_error_mm": float(np.mean(pos_err)) if pos_err else None,
        "reversal_overshoot_mm": float(np.mean(overshoot)) if overshoot else None,
        "replica_spread_mm": replica_spread,
        "max_rendered_force_n": max_command_n,
        "max_energy_j": float(np.max(log.energy_j)),
        "predictor_stats": predictor_stats(terminals),
        **({"passivity": passivity_stats(terminals)} if terminals[0].ports else {}),
        **({"deadband": deadband_stats(terminals, config.seconds)} if config.deadband else {}),
        "safety": {
            "clipped_ticks": sum(t.safety.clipped_ticks for t in terminals),
            "faults": sum(t.safety.faults for t in terminals),
            "stale_fade_outs": sum(f.fade_outs for t in terminals for f in t.fades),
        },
    }
    rounded: dict[str, Any] = _rounded(out)
    return rounded


def passivity_stats(terminals: list[Terminal]) -> dict[str, Any]:
    """The passivity layer's books over every partner port of every terminal."""
    ports = [p for t in terminals for p in t.ports]
    steps = sum(p.steps for p in ports)
    return {
        # The energy margin: the worst a port ever delivered beyond its budget (0: never).
        "worst_generated_j": max((p.worst_generated_j for p in ports), default=0.0),
        "dissipated_j": sum(p.e_dissipated for p in ports),
        "delivered_j": sum(p.e_out for p in ports),
        "active_fraction": sum(p.active_steps for p in ports) / steps if steps else 0.0,
        "hand_reported_j": [t.hand.reported_j for t in terminals],
    }


def deadband_stats(terminals: list[Terminal], seconds: float) -> dict[str, Any]:
    """States offered and sent through the deadband, per terminal and second."""
    bands = [t.deadband for t in terminals if t.deadband is not None]
    offered = sum(b.offered for b in bands)
    sent = sum(b.sent for b in bands)
    return {
        "packets_per_s": sent / len(bands) / seconds if bands else 0.0,
        "sent_fraction": sent / offered if offered else 0.0,
    }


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
