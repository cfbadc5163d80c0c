"""The device agent: one per robot terminal, two processes (docs/design.md §2, docs/protocol.md).

* The **network process** (:mod:`devices.agent.network`, asyncio + ``websockets``) speaks the
  wire protocol to the server: hello/welcome, clock sync, relay, reconnect.
* The **loop process** (:mod:`devices.agent.loop_process`) runs the terminal's 1 kHz haptic loop
  to absolute deadlines with ride-through catch-up (:mod:`devices.agent.schedule`); its logic is
  the sans-IO :class:`~devices.agent.haptic_loop.HapticLoop`.
* They talk over a multiprocessing Pipe in small tuples (:mod:`devices.agent.messages`).
* The hardware sits behind :class:`~devices.agent.driver.DeviceDriver`; ``--device sim`` is a
  simulated person on a simulated robot (:mod:`devices.agent.sim_driver`).
* Each trial's 1 kHz log is one ``.npz`` (:mod:`devices.agent.trial_log`).

Entry points: :func:`devices.agent.runner.run_agent` (blocking), ``devices.agent.cli`` for
``haptinet agent``, and ``python -m devices.agent``.
"""
