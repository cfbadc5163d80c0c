"""The loop's once-a-second report: how late its ticks ran and how the trial's link is doing.

A pure function of the last window's lateness, the running trial (if any) and the loop's safety
state; :class:`~devices.agent.haptic_loop.HapticLoop` emits what it returns.
"""

from __future__ import annotations

import math

from devices.agent import messages as m
from devices.agent.lateness import WindowStats
from devices.agent.loop_state import LoopState
from devices.agent.loop_trial import LoopTrial
from devices.safety import Flag


def loop_report(
    w: WindowStats, tr: LoopTrial | None, state: LoopState, device_flags: int = 0
) -> m.Report:
    """The ``report`` of window ``w``: lateness in ms, mean partner delay (−1: none heard),
    the safety flags (the terminal's, or the loop's own between trials, with the hardware's
    ``device_flags``: a board's fault, its lost port, stale states), and whether the motors are
    enabled right now."""
    delay_ms = -1.0
    enabled = False
    if tr is not None:
        term = tr.terminal
        delays = [term.delay_s[i] for i, f in enumerate(term.fades) if math.isfinite(f.last_rx_s)]
        if delays:
            delay_ms = 1e3 * sum(delays) / len(delays)
        flags = int(term.safety.flags)
        # Armed with the link up (the state), rendering (game time ≥ 0), the device enabled.
        enabled = tr.stepping and state.motors_may_run and term.device.enabled
    else:
        flags = int(
            (Flag.STOPPED if state.stopped else Flag.NONE)
            | (Flag.NONE if state.link_ok else Flag.LINK_LOST)
        )
    flags |= device_flags
    return m.Report(
        m.REPORT,
        w.p50_s * 1e3,
        w.p99_s * 1e3,
        w.max_s * 1e3,
        w.late_ticks,
        delay_ms,
        flags,
        enabled,
    )
