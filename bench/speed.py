"""``haptinet bench speed`` — CPU per terminal tick, and the virtual-time speed-up of a trial."""

from __future__ import annotations

import argparse
import time
from typing import Any

from bench.common import machine_info, publish
from devices.headless import TrialConfig, run_trial
from devices.simulated_robot import SimulatedRobot
from devices.terminal import Terminal
from game.conditions import Condition
from game.params import WorldParams
from game.state import TerminalState
from game.trajectory import make_trajectory
from game.world import LocalEnvironment


def terminal_tick_us(ticks: int = 20000) -> float:
    """CPU µs of one ``Terminal.step`` in a 3-user haptic room (2 remotes, CVMP, packets in)."""
    robot = SimulatedRobot(seed=1)
    term = Terminal(0, 3, robot, WorldParams(), predictor="cvmp")
    t0 = time.process_time()
    for k in range(ticks):
        t = k * 0.001
        if k % 10 == 0:
            for j in (1, 2):
                term.receive(TerminalState(j, k, t - 0.03, 0.01, 0.1, 0.0, 0.1, 1.0), t)
        term.step(t)
        robot.physics_step(1.0)
    return (time.process_time() - t0) / ticks * 1e6 - _robot_us(ticks)


def _robot_us(ticks: int) -> float:
    robot = SimulatedRobot(seed=1)
    t0 = time.process_time()
    for _ in range(ticks):
        robot.physics_step(1.0)
    return (time.process_time() - t0) / ticks * 1e6


def world_step_us(kernel: str, ticks: int = 20000) -> float:
    """CPU µs of one ``LocalEnvironment.step`` of a 3-user haptic box on ``kernel``.

    The fast kernel and the pymunk reference are measured on the same inputs in the same run;
    ``tests/game/test_world_kernel.py`` holds them to the same bits.
    """
    env = LocalEnvironment(WorldParams(), 3, Condition.HAPTIC, kernel=kernel)
    proxies = [(0.01, 0.1, 1.0), (-0.01, 0.05, 1.0)]
    boxes = [(0.001, 0.0, 1.0), (-0.001, 0.0, 1.0)]
    t0 = time.process_time()
    for k in range(ticks):
        env.step(0.02 * ((k % 200) - 100) / 100.0, 0.1, proxies, boxes)
    return (time.process_time() - t0) / ticks * 1e6


def ilmp_call_us(calls: int = 2000) -> tuple[float, float]:
    """CPU µs of one ILMP packet update (features + MLP + guard + rollout), and of one tick."""
    from predictors.base import Channel
    from predictors.ilmp import TrajectoryWindow
    from predictors.registry import make_predictor

    target = make_trajectory("multisine", 1, 60.0)
    pred = make_predictor("ilmp", Channel.PROXY, target=TrajectoryWindow(target))
    packets = [
        TerminalState(1, k, k * 0.01, target.position(k * 0.01), target.velocity(k * 0.01),
                      target.position(k * 0.01 - 0.02), target.velocity(k * 0.01), 5.0)
        for k in range(calls + 10)
    ]  # fmt: skip
    for p in packets[:10]:
        pred.observe(p, p.t_sent_s + 0.05)
    t0 = time.process_time()
    for p in packets[10:]:
        pred.observe(p, p.t_sent_s + 0.05)
    per_call = (time.process_time() - t0) / calls * 1e6
    t0 = time.process_time()
    last = packets[-1].t_sent_s
    for k in range(20000):
        pred.predict(last + 0.05 + (k % 10) * 0.001)
    per_tick = (time.process_time() - t0) / 20000 * 1e6
    return per_call, per_tick


def trial_cpu_s(seconds: float = 20.0) -> float:
    config = TrialConfig(users=3, seconds=seconds, predictor="cvmp")
    t0 = time.process_time()
    run_trial(config)
    return time.process_time() - t0


def run(args: argparse.Namespace) -> int:
    tick = min(terminal_tick_us() for _ in range(args.repeat))
    cpu = min(trial_cpu_s() for _ in range(args.repeat))
    ilmp = min(ilmp_call_us() for _ in range(args.repeat))
    box_fast = min(world_step_us("fast") for _ in range(args.repeat))
    box_pymunk = min(world_step_us("pymunk") for _ in range(args.repeat))
    result: dict[str, Any] = {
        "benchmark": "speed",
        "command": f"haptinet bench speed --repeat {args.repeat}",
        "machine": machine_info(),
        "terminal_tick_us": round(tick, 2),
        "trial_3users_20s_cpu_s": round(cpu, 3),
        "virtual_time_speedup": round(20.0 / cpu, 2),
        "ilmp_update_us": round(ilmp[0], 2),
        "ilmp_tick_us": round(ilmp[1], 3),
        "world_step_us": {"fast": round(box_fast, 2), "pymunk": round(box_pymunk, 2)},
        "budget": {"terminal_tick_us": 50.0, "trial_3users_20s_cpu_s": 2.0, "ilmp_update_us": 20.0},
    }

    def table() -> None:
        print(f"terminal tick (Terminal.step, 3-user room):   {tick:7.2f} µs  (budget 50)")
        print(f"3-user 20-s trial, CPU:                        {cpu:7.3f} s   (budget 2.0)")
        print(f"virtual-time speed-up:                         {20.0 / cpu:7.2f} ×")
        print(f"ILMP update (features, MLP, guard, rollout):   {ilmp[0]:7.2f} µs  (budget 20)")
        print(f"ILMP state read each 1-ms tick:                {ilmp[1]:7.3f} µs")
        print(
            f"box step, fast kernel / pymunk reference:      {box_fast:7.2f} / {box_pymunk:.2f} µs"
        )

    publish("speed", result, args.out, args.json, None, table)
    return 0
