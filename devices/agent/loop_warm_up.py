"""The loop's warm-up: one throwaway trial through the trial path before the first real tick.

First calls import lazily, fill caches and allocate (the first trial build took 6 ms against
1 ms after); done here, before the loop's first deadline, they do not stall the first real trial.
The throwaway trial is built and stepped by the same code as a real one
(:func:`~devices.agent.loop_trial.build_trial`: the plan read from a ``start``, its target from
``game.trial_plan.trial_trajectory``, a terminal behind the wall-clock slew limit, a
:class:`~devices.trial_session.TrialSession` delivering partner packets and stepping), on a
simulated person and robot of its own: whatever the agent drives, no real device moves here.
"""

from __future__ import annotations

from typing import Final

from devices.agent.loop_trial import LoopTrial, build_trial
from game.protocol import Start
from game.state import TerminalState
from predictors.model_file import ModelBundle

#: Ticks of the throwaway trial, a partner packet every 10 of them: enough for every branch of a
#: tick (delivery, prediction, rendering, the log row) to have run.
WARM_TICKS: Final = 30


def _no_model() -> ModelBundle:
    raise AssertionError("the warm-up trial uses the CVMP, which needs no model")


def warm_up(period_s: float, record: bool) -> LoopTrial:
    """Build and step a 2-user haptic trial on a simulated robot; ``record``: its log too.

    Returns the throwaway trial (its robot off), for a test to see what it ran."""
    from devices.agent.device_spec import DeviceSpec
    from devices.agent.sim_driver import SimDriver

    driver = SimDriver(DeviceSpec(seed=1, member=0, group=2), dt_s=period_s)
    start = Start(
        trial=0, t0=0.0, seconds=2.0, condition="haptic", users=2, slot=0, resistance_n=10.0,
        predictor="cvmp", trajectory="multisine", trajectory_seed=1, x0=0.0,
    )  # fmt: skip
    tr = build_trial(
        driver, start, 0.0, 0.0, model=_no_model, stopped=False, record=record, room="warm-up",
        device_text="",
    )  # fmt: skip
    session, term, guard, rec = tr.session, tr.terminal, tr.guard, tr.recorder
    for k in range(WARM_TICKS):
        t = k * period_s
        if k % 10 == 0:
            session.deliver(0, TerminalState(1, k, t, 0.0, 0.0, 0.0, 0.0, 0.0), t)
        guard.now_s = t
        session.step(t)
        if rec is not None:
            r = term.last_reading
            rec.add(
                t, t, 0.0, guard.sent_n, r.handle_force_n, r.position_m, r.velocity_m_s,
                term.world.x_m, True, False, int(term.safety.flags), term.copy_weight,
                term.copy_proxy_x,
            )  # fmt: skip
    if rec is not None:
        rec.arrays()
    driver.shutdown()
    return tr
