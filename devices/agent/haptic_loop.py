"""The device agent's 1 kHz loop as a sans-IO object: pipe messages and ticks in, messages out.

:class:`HapticLoop` owns one terminal's trials. The process around it (``loop_process``) feeds it
the network process's messages (:meth:`HapticLoop.handle`) and the deadline ticks
(:meth:`HapticLoop.tick`) with their *local* monotonic times; everything it says goes out through
``emit`` as a message of :mod:`devices.agent.messages`. Tests drive it in virtual time.

Time: server time = local + clock offset; game time = server time − ``start.t0``. Before game
time 0 (the countdown) the motor holds zero force; from 0 to ``seconds`` every tick mirrors the
headless runner: deliver partner packets → ``Terminal.step(game_t)`` → the device's world moves
one tick. A state the terminal publishes carries game time, so ``t0`` is added back before it
goes on the wire; a partner packet's server-clock ``t`` has ``t0`` taken off, and it arrives at
the current game time.

Safety (``docs/protocol.md``, normative):

* ``stop`` → ``Terminal.stop()`` at once (zero force, STOPPED), ack with the server time. A
  re-sent ``start`` of the stopped trial (a resume) keeps it stopped; only another trial re-arms.
* The link counts as down while the network process says so, while it has been silent for
  ``heartbeat_timeout_s`` (crashed or hung), and after a reconnect until the server re-sends the
  running trial's ``start``: the safety layer fades the motor to zero in 80 ms. If no ``start``
  comes within ``resume_timeout_s`` of the new welcome the trial is over on the server (say it
  restarted), and it ends here too, rather than resuming against a server that no longer runs it.

Which of these holds is one value, :class:`~devices.agent.loop_state.LoopState`, changed only
through its transition table (``_fire``); the report's "motors enabled" is read from it.

Its parts, by job: a start becomes a trial in :mod:`devices.agent.loop_trial`, the clock offset
is jumped or slewed in :mod:`devices.agent.loop_clock`, the once-a-second report is built in
:mod:`devices.agent.loop_report`, the warm-up's throwaway trial is
:mod:`devices.agent.loop_warm_up`. The tick stays here, in one function: it is the 1 kHz path,
and a call per part would cost on every tick.

Why one module of ~410 lines: :class:`HapticLoop` is one state machine whose message handlers
are each a few lines around one transition of its table; the parts above are modules already.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from pathlib import Path

from devices.agent import messages as m
from devices.agent.driver import DeviceDriver, device_flags, hardware_of
from devices.agent.lateness import LatenessStats
from devices.agent.loop_clock import LoopClock
from devices.agent.loop_report import loop_report
from devices.agent.loop_state import INITIAL, LoopEvent, LoopState, next_state
from devices.agent.loop_trial import (
    JOIN_AFTER_S,
    LoopTrial,
    build_trial,
    partner_state,
    same_trial,
    start_from_wire,
)
from devices.agent.loop_warm_up import warm_up
from devices.agent.trial_log import LogWriter
from devices.interface import HardwareId
from devices.terminal import Terminal
from game.params import T_LOC_S
from game.protocol import Start
from predictors.ilmp import PLAN_T_RX_AT
from predictors.model_file import ModelBundle
from predictors.registry import load_bundle

Emit = Callable[[m.FromLoop], None]
Status = Callable[[str], None]


class HapticLoop:
    def __init__(
        self,
        driver: DeviceDriver,
        emit: Emit,
        status: Status | None = None,
        warn: Status | None = None,
        *,
        log_dir: Path | None = None,
        device_text: str = "",
        period_s: float = T_LOC_S,
        heartbeat_timeout_s: float = 0.2,
        resume_timeout_s: float = 1.0,
        report_period_s: float = 1.0,
        offset_slew_per_tick_s: float = 1e-5,
        offset_jump_s: float = 0.005,
        model_path: str | None = None,
    ) -> None:
        self.driver = driver
        self._emit = emit
        self._status: Status = status or (lambda _text: None)
        #: For what an operator must see even with ``--quiet`` (STOP, refused trials, faults).
        self._warn: Status = warn or self._status
        self.period_s = period_s
        self.heartbeat_timeout_s = heartbeat_timeout_s
        self.resume_timeout_s = resume_timeout_s
        self.report_period_s = report_period_s
        self.device_text = device_text
        #: The hardware last told to the network process (sent again only if it changes).
        self._hardware: HardwareId | None = None
        self.model_path = model_path
        self.writer = LogWriter(log_dir) if log_dir is not None else None
        self.stats = LatenessStats()
        self.room = "room"
        #: Server − local clock, as applied (slewed toward the latest estimate during a trial).
        self._clock = LoopClock(offset_slew_per_tick_s, offset_jump_s)
        #: Trial, STOP latch and link in one value (:mod:`devices.agent.loop_state`).
        self._state: LoopState = INITIAL
        #: When a reconnect during a trial stops waiting for the re-sent start; ∞ unless resuming
        #: (so the tick's check is one comparison).
        self._resume_deadline_s = math.inf
        self._last_msg_s: float | None = None
        self._next_report_s: float | None = None
        self._trial: LoopTrial | None = None
        #: The start of the trial a STOP hit: a terminal rebuilt for it stays stopped.
        self._stopped_start: Start | None = None
        self._model: ModelBundle | None = None
        self.trials_ended = 0

    # -- state ----------------------------------------------------------------------------------
    @property
    def state(self) -> LoopState:
        return self._state

    @property
    def link_ok(self) -> bool:
        return self._state.link_ok

    @property
    def terminal(self) -> Terminal | None:
        return self._trial.terminal if self._trial is not None else None

    @property
    def trial(self) -> Start | None:
        return self._trial.start if self._trial is not None else None

    @property
    def offset_s(self) -> float:
        """Server − local clock, as applied now."""
        return self._clock.applied_s

    def server_time(self, t_local_s: float) -> float:
        return t_local_s + self._clock.applied_s

    # -- messages from the network process ------------------------------------------------------
    def handle(self, msg: m.ToLoopWire, now_s: float) -> None:
        """One message from the network process, read at local time ``now_s``.

        Off the pipe the message is a plain tuple: its fields are read by position under its
        tag (mypy types each one from its shape in :mod:`devices.agent.messages`).
        """
        self._last_msg_s = now_s
        if self._state.silent:
            self._status("network process heard from again")
            self._fire(LoopEvent.HEARD)
        match msg[0]:
            case m.HB:
                return
            case m.PARTNER:
                tr = self._trial
                if tr is not None:
                    tr.pending.append(
                        (now_s, partner_state(msg, tr.start.t0), msg[m.PARTNER_PLANS_AT])
                    )
            case m.STOP:
                self._on_stop(str(msg[1]), now_s)
            case m.START:
                self._on_start(start_from_wire(msg), now_s)
            case m.END:
                tr = self._trial
                if tr is not None and tr.start.trial == int(msg[1]):
                    self._finish(str(msg[2]))
            case m.LINK:
                self._on_link(bool(msg[1]), now_s)
            case m.OFFSET:
                tr = self._trial
                self._clock.estimate(float(msg[1]), tr is not None and tr.stepping)
            case m.WELCOME:
                self.room = str(msg[1])
            case m.QUIT:
                pass  # the loop process's own business (it exits): nothing for the trial
            case _:
                m.unhandled(msg)

    def _fire(self, event: LoopEvent) -> None:
        """Take ``event`` (an event the state cannot take raises); the terminal follows the link."""
        state = self._state = next_state(self._state, event)
        if not state.resuming:
            self._resume_deadline_s = math.inf
        self._apply_link()

    def _on_stop(self, reason: str, now_s: float) -> None:
        tr = self._trial
        if tr is not None:
            tr.terminal.stop()
            self._stopped_start = tr.start
        self._fire(LoopEvent.STOP)
        self.driver.hold()
        self._emit(m.Stopped(m.STOPPED, self.server_time(now_s)))
        self._warn(f"STOP from the server ({reason}): motors off")

    def _on_link(self, ok: bool, now_s: float) -> None:
        state = self._state
        if not ok:
            if state.in_trial and (state.link_ok or state.resuming):
                self._status("link lost: motor fading to zero")
            self._fire(LoopEvent.LINK_DOWN)
        else:
            if state.in_trial:
                # Back online mid-trial: the server re-sends the trial's start if it still runs it.
                self._resume_deadline_s = now_s + self.resume_timeout_s
            self._fire(LoopEvent.LINK_UP)

    def _on_start(self, s: Start, now_s: float) -> None:
        tr = self._trial
        if tr is not None and same_trial(tr.start, s):
            # The server re-sent the running trial after a reconnect: carry on with this terminal.
            if self._state.resuming:
                self._status(f"trial {s.trial}: resumed")
            self._fire(LoopEvent.RESUMED)
            return
        if tr is not None:
            self._finish("superseded")
        # A STOP latches for the trial it hit (even one that ended here); any other start drops it.
        latched = self._stopped_start is not None and same_trial(s, self._stopped_start)
        if not latched:
            self._stopped_start = None
        self._fire(LoopEvent.START_LATCHED if latched else LoopEvent.START_NEW)
        g_now = self.server_time(now_s) - s.t0
        if g_now >= s.seconds:
            self._status(f"trial {s.trial}: already over on the local clock; not joining")
            return
        try:
            self._trial = build_trial(
                self.driver, s, g_now, now_s, model=self._ilmp_model, stopped=latched,
                record=self.writer is not None, room=self.room, device_text=self.device_text,
            )  # fmt: skip
        except Exception as exc:  # a start the terminal cannot run must not end the loop
            self.driver.hold()
            self._warn(f"trial {s.trial}: cannot run it: {exc}")
            return
        self._fire(LoopEvent.TRIAL_BUILT)
        hw = hardware_of(self.driver)  # known once the device was armed (a board: handshake)
        if hw is not None and hw != self._hardware:
            self._hardware = hw
            self._emit(m.Hardware(m.HARDWARE, *hw))
        what = (
            f"joined at game time {g_now:.2f} s"
            if g_now > JOIN_AFTER_S
            else f"starts in {-g_now:.2f} s"
        )
        self._status(
            f"trial {s.trial}: {what} ({s.condition}, {s.users} user(s), slot {s.slot}, "
            f"{s.predictor}, R={s.resistance_n:g} N, {s.seconds:g} s)"
        )

    def _ilmp_model(self) -> ModelBundle:
        """The ILMP's model, loaded at the first trial that needs it and kept for the next."""
        if self._model is None:
            self._model = load_bundle(self.model_path)
        return self._model

    def _finish(self, reason: str) -> None:
        """The current trial is over: motors to zero, save its log, tell the network process."""
        tr = self._trial
        if tr is None:
            return
        self._trial = None
        self._fire(LoopEvent.TRIAL_ENDED)
        self.driver.hold()
        n = tr.start.trial
        where = ""
        rec = tr.recorder
        if rec is not None and self.writer is not None and len(rec):
            rec.meta["end_reason"] = reason
            path = self.writer.path_for(self.room, n, tr.start.slot)
            self.writer.save(rec, path)
            where = f"; log {path}"
        self.trials_ended += 1
        self._emit(m.Ended(m.ENDED, n, reason))
        self._status(f"trial {n}: end ({reason}){where}")

    def _apply_link(self) -> None:
        tr = self._trial
        if tr is None:
            return
        ok = self._state.link_ok
        if ok and not tr.link_ok:
            tr.terminal.safety.link_restored()
        elif not ok and tr.link_ok:
            tr.terminal.safety.link_lost()
        tr.link_ok = ok

    # -- ticks ----------------------------------------------------------------------------------
    def tick(self, t_local_s: float, lateness_s: float) -> None:
        """The tick whose deadline is ``t_local_s``; it actually runs ``lateness_s`` later."""
        self.stats.add(lateness_s)
        clock = self._clock
        if clock.target_s != clock.applied_s:
            clock.slew()  # toward a better estimate, during a trial (devices.agent.loop_clock)
        last = self._last_msg_s
        if last is None:
            self._last_msg_s = t_local_s
        elif t_local_s - last > self.heartbeat_timeout_s and not self._state.silent:
            self._warn(
                f"no word from the network process for {self.heartbeat_timeout_s * 1e3:.0f} ms: "
                "link lost"
            )
            self._fire(LoopEvent.SILENCE)
        if t_local_s >= self._resume_deadline_s:
            self._warn("the server did not resume the trial after the reconnect")
            self._finish("link_lost")
        nxt = self._next_report_s
        if nxt is None:
            self._next_report_s = t_local_s + self.report_period_s
        elif t_local_s >= nxt:
            self._report()
            nxt += self.report_period_s
            self._next_report_s = nxt if nxt > t_local_s else t_local_s + self.report_period_s

        tr = self._trial
        if tr is None:
            self.driver.hold()
            return
        s = tr.start
        g = t_local_s + clock.applied_s - s.t0
        if g >= s.seconds:
            tr.stepping = False
            self._finish("complete")
            return
        term = tr.terminal
        session = tr.session
        pending = tr.pending
        # A packet read after a stall arrived some time during it; it is handed over at the
        # first catch-up substep it could have reached (not before it was sent), at the latest
        # at the substep of its reading.
        if pending:
            horizon = t_local_s + self.period_s
            rec = tr.recorder
            while pending:
                t_rx, pkt, plans = pending[0]
                if pkt.t_sent_s <= g or t_rx <= horizon:
                    pending.popleft()
                    session.deliver(0, pkt, g, plans)
                    if rec is not None:
                        judged = g if plans is None else plans[0][PLAN_T_RX_AT]
                        rec.received(g, pkt.sender, pkt.seq, judged)
                else:
                    break
        if g < 0.0:
            tr.stepping = False
            self.driver.hold()  # countdown: zero force (partners are heard already)
            return
        tr.stepping = True
        guard = tr.guard
        guard.now_s = t_local_s + lateness_s  # when this tick's command really goes out
        st = session.step(g)[0]  # the terminal's step, then the driver's world moves one tick
        t0 = s.t0
        if st is not None:
            self._emit(
                m.State(
                    m.STATE,
                    st.seq,
                    st.t_sent_s + t0,
                    st.proxy_x_m,
                    st.proxy_v_m_s,
                    st.box_x_m,
                    st.box_v_m_s,
                    st.handle_force_n,
                    st.flags,
                    st.energy_in_j,
                )
            )
        world = term.world
        rec = tr.recorder
        if rec is not None:
            r = term.last_reading
            safety = term.safety
            rec.add(
                g,
                g + t0,
                lateness_s,
                guard.sent_n,
                r.handle_force_n,
                r.position_m,
                r.velocity_m_s,
                world.x_m,
                tr.link_ok,
                safety.stopped,
                safety.flags,  # a plain int already (devices.safety): no int() per tick
                term.copy_weight,
                term.copy_proxy_x,
            )

    def skipped(self, n_ticks: int) -> None:
        """The scheduler skipped ``n_ticks`` (an overrun)."""
        self.stats.skipped(n_ticks)

    def _report(self) -> None:
        flags = device_flags(self.driver)  # once a second: the board's side of safety
        self._emit(loop_report(self.stats.take_window(), self._trial, self._state, flags))

    def warm_up(self) -> None:
        """Run the trial machinery once on a throwaway simulated terminal before the first tick
        (:mod:`devices.agent.loop_warm_up`): its first calls do not stall the first real trial."""
        warm_up(self.period_s, record=self.writer is not None)

    # -- the end --------------------------------------------------------------------------------
    def shutdown(self, reason: str = "exit") -> None:
        """Motors off for good; the running trial's log is saved; waits for the log writer."""
        tr = self._trial
        if tr is not None:
            tr.terminal.stop()
            self._fire(LoopEvent.STOP)
            self._finish(reason)
        self.driver.shutdown()
        if self.writer is not None:
            self.writer.join()
            for err in self.writer.errors:
                self._warn(err)
