"""Start one device agent: the loop process (spawned) and the network process (this one).

:func:`run_agent` is the programmatic entry point (``haptinet agent`` and tests use it): it
blocks until the agent stops and returns the exit code — 0 when asked to stop (SIGINT/SIGTERM,
``exit_after_trials``), 1 when the loop process died, 2 when the server refused the agent
(``auth``, ``version``, ``replaced``), 3 when the loop refused to drive a real robot without
SCHED_FIFO and locked memory (:data:`~devices.agent.realtime.EXIT_NO_REALTIME`), 4 when there
was no server for ``give_up_after_s`` (:data:`~devices.agent.network.EXIT_NO_SERVER`).
"""

from __future__ import annotations

import asyncio
import contextlib
import multiprocessing
import sys

from devices.agent.config import AgentConfig
from devices.agent.loop_process import LoopConfig, loop_main
from devices.agent.network import NetworkAgent
from devices.agent.realtime import EXIT_NO_REALTIME, LinuxOs, request_network_priority


def loop_config(config: AgentConfig) -> LoopConfig:
    return LoopConfig(
        device=config.device,
        spin_s=config.spin_us * 1e-6,
        log_dir=str(config.log_dir) if config.log_dir is not None else None,
        realtime=config.realtime,
        cpu=config.cpu,
        allow_no_realtime=config.allow_no_realtime,
    )


def run_agent(config: AgentConfig) -> int:
    """Run the agent until it stops; returns its exit code (see the module docstring)."""
    # "spawn", not fork: the child must not inherit this process's asyncio loop, sockets or
    # threads; it starts clean and imports only what the 1 kHz loop needs.
    ctx = multiprocessing.get_context("spawn")
    parent_end, child_end = ctx.Pipe(duplex=True)
    proc = ctx.Process(
        target=loop_main,
        args=(child_end, loop_config(config)),
        name="haptinet-agent-loop",
        daemon=True,  # a backstop: multiprocessing terminates it if this process exits first
    )
    proc.start()
    child_end.close()
    # Only now: the loop process must not inherit this nice level (it asks for SCHED_FIFO).
    _nice, refusal = request_network_priority(config.realtime, LinuxOs())
    if refusal is not None:  # a warning, said once like the loop's refusals (even with --quiet)
        print(f"haptinet-agent: {refusal.message}", file=sys.stderr, flush=True)
    try:
        code = asyncio.run(NetworkAgent(config, parent_end, proc).run())
    finally:
        if proc.is_alive():
            proc.terminate()  # SIGTERM: the loop turns the motors off and saves its logs
            proc.join(3.0)
        with contextlib.suppress(OSError):
            parent_end.close()
    # The network process saw only "the loop process died"; the operator needs to know why.
    return EXIT_NO_REALTIME if proc.exitcode == EXIT_NO_REALTIME else code
