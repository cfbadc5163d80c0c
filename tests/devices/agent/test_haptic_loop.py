"""The loop's logic (``HapticLoop``) in virtual time: clocks, trials, safety, logs. No processes."""

from __future__ import annotations

from dataclasses import fields
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from devices.agent import messages as m
from devices.agent.device_spec import DeviceSpec
from devices.agent.haptic_loop import HapticLoop
from devices.agent.loop_trial import build_trial
from devices.agent.sim_driver import SimDriver
from devices.safety import Flag
from game.deadband import DeadbandParams
from game.protocol import Start
from game.trajectory import make_trajectory
from predictors.registry import load_bundle

MS = 0.001


class Harness:
    """One loop on a virtual local clock; the server clock is ``offset_s`` ahead of it."""

    def __init__(
        self,
        log_dir: Path | None = None,
        offset_s: float = 500.0,
        users: int = 1,
        spec: DeviceSpec | None = None,
    ) -> None:
        self.out: list[m.Msg] = []
        self.status: list[str] = []
        spec = spec or DeviceSpec()
        self.driver = SimDriver(spec)
        self.core = HapticLoop(
            self.driver,
            self.out.append,
            self.status.append,
            log_dir=log_dir,
            device_text=spec.describe(),
        )
        self.k = 0
        self.t_base = 20.0
        self.offset_s = offset_s
        self.heartbeat = True
        self.send(m.WELCOME, "R9", 0, users)
        self.send(m.OFFSET, offset_s)
        self.send(m.LINK, True)

    @property
    def t(self) -> float:
        return self.t_base + self.k * MS

    def server_now(self) -> float:
        return self.t + self.offset_s

    def send(self, *msg: Any) -> None:
        self.core.handle(tuple(msg), self.t)

    def start(self, countdown_s: float = 0.05, **kw: Any) -> Start:
        args: dict[str, Any] = dict(
            trial=1,
            seconds=2.0,
            condition="solo",
            users=1,
            slot=0,
            resistance_n=10.0,
            predictor="cvmp",
            trajectory="multisine",
            trajectory_seed=3,
            x0=0.0,
        )
        args.update(kw)
        s = Start(t0=self.server_now() + countdown_s, **args)
        self.resend(s)
        return s

    def resend(self, s: Start) -> None:
        self.send(m.START, *(getattr(s, f.name) for f in fields(s)))

    def run(self, seconds: float, each: Any = None) -> None:
        for _ in range(round(seconds / MS)):
            self.k += 1
            if self.heartbeat and self.k % 25 == 0:
                self.send(m.HB)
            if each is not None:
                each(self)
            self.core.tick(self.t, 0.0)

    def sent(self, tag: str) -> list[m.Msg]:
        return [x for x in self.out if x[0] == tag]

    def flush_logs(self) -> None:
        assert self.core.writer is not None
        self.core.writer.join()

    @property
    def command_n(self) -> float:
        term = self.core.terminal
        assert term is not None
        return term.last_command_n


def test_states_carry_server_time_and_partner_packets_are_aged_on_game_time() -> None:
    h = Harness(users=2)
    s = h.start(condition="haptic", users=2, slot=0)

    def partner(h: Harness) -> None:
        if h.k % 10 == 0:  # a still partner whose packets are 30 ms old on arrival
            now = h.server_now()
            h.send(m.PARTNER, 1, h.k, now - 0.030, 0.0, 0.0, 0.0, 0.0, 0.0, 0, 0.0, None)

    before = len(h.out)
    h.run(1.01, partner)
    term = h.core.terminal
    assert term is not None
    assert term.delay_s[0] == pytest.approx(0.030, abs=1e-9)
    assert term.copy_weight[0] > 0.99
    states = [x for x in h.out[before:] if x[0] == m.STATE]
    assert 95 <= len(states) <= 97  # 100 Hz from game time 0 (after a 50-ms countdown)
    assert [x[1] for x in states] == list(range(1, len(states) + 1))
    # The state's t is the tick on the server clock: game time + t0.
    last_t = states[-1][2]
    assert s.t0 <= last_t <= h.server_now()
    assert h.server_now() - last_t < 0.010
    report = h.sent(m.REPORT)[-1]
    assert len(report) == 8 and report[5] == pytest.approx(30.0, abs=0.01) and report[7] is True


def test_countdown_holds_zero_force_and_the_terminal_starts_at_game_time_zero(
    tmp_path: Path,
) -> None:
    h = Harness(tmp_path)
    h.start(countdown_s=0.3, seconds=0.5)
    h.run(0.25)
    assert not h.sent(m.STATE)
    assert h.driver.robot is not None and h.driver.robot._command_n == 0.0
    h.run(0.6)
    assert h.sent(m.ENDED) == [(m.ENDED, 1, "complete")]
    h.flush_logs()
    with np.load(tmp_path / "trial-R9-1-slot0.npz") as log:
        t = log["t_game_s"]
        assert 0.0 <= t[0] < MS
        assert len(t) == 500
        assert np.allclose(np.diff(t), MS)
        assert str(log["room"]) == "R9" and int(log["trial"]) == 1
        assert str(log["end_reason"]) == "complete" and str(log["device"]).startswith("sim:")
        assert log["link_ok"].dtype == np.uint8 and np.all(log["link_ok"] == 1)


def test_stop_acks_with_server_time_and_zeroes_the_motor_until_another_trial() -> None:
    h = Harness()
    s = h.start(seconds=5.0)
    h.run(0.6)
    assert abs(h.command_n) > 0.5
    t_stop = h.server_now()
    h.send(m.STOP, "therapist")
    assert h.sent(m.STOPPED) == [(m.STOPPED, pytest.approx(t_stop))]
    h.run(0.2)
    assert h.command_n == 0.0
    assert h.sent(m.STATE)[-1][8] & Flag.STOPPED
    h.resend(s)  # a resume of the stopped trial does not re-arm it
    h.run(0.3)
    assert h.command_n == 0.0
    assert h.sent(m.REPORT)[-1][7] is False
    h.start(trial=2, seconds=5.0)
    h.run(0.6)
    assert abs(h.command_n) > 0.1


def test_link_loss_fades_to_zero_in_80_ms_and_the_resent_start_resumes() -> None:
    h = Harness()
    s = h.start(seconds=5.0)
    h.run(0.8)
    term = h.core.terminal
    h.send(m.LINK, False)
    cmds = []
    h.run(0.1, lambda h: cmds.append(h.command_n))
    # cmds[i] is the command i ticks after the loss
    assert abs(cmds[1]) > 0.1
    assert all(abs(c) < 1e-20 for c in cmds[80:])
    assert np.max(np.abs(np.diff(cmds))) <= 2.0 + 1e-9
    h.send(m.LINK, True)  # reconnected: still faded until the server resumes the trial
    h.run(0.2)
    assert h.command_n == 0.0
    h.resend(s)
    h.run(0.3)
    assert h.core.terminal is term  # the same terminal carries on
    assert abs(h.command_n) > 0.1
    assert not (term is not None and term.safety.flags & Flag.LINK_LOST)


def test_a_trial_the_server_does_not_resume_ends_after_1_s(tmp_path: Path) -> None:
    h = Harness(tmp_path)
    h.start(seconds=10.0)
    h.run(0.5)
    h.send(m.LINK, False)
    h.run(0.3)
    h.send(m.LINK, True)
    h.run(0.99)
    assert not h.sent(m.ENDED)
    h.run(0.02)
    assert h.sent(m.ENDED) == [(m.ENDED, 1, "link_lost")]
    assert h.core.terminal is None
    h.flush_logs()
    with np.load(tmp_path / "trial-R9-1-slot0.npz") as log:
        assert str(log["end_reason"]) == "link_lost"
        assert np.all(log["command_n"][-100:] == 0.0)


def test_a_silent_network_process_counts_as_a_lost_link() -> None:
    h = Harness()
    h.start(seconds=5.0)
    h.run(0.5)
    h.heartbeat = False
    cmds = []
    h.run(0.4, lambda h: cmds.append(h.command_n))
    assert abs(cmds[150]) > 0.1  # still fine 150 ms into the silence
    assert all(abs(c) < 1e-20 for c in cmds[200 + 80 + 2 :])  # lost at 200 ms, 0 80 ms later
    assert any("no word from the network process" in s for s in h.status)
    h.heartbeat = True
    h.run(0.2)
    assert abs(h.command_n) > 0.1


def test_end_from_the_server_ends_the_trial_and_the_motor_rests() -> None:
    h = Harness()
    h.start(seconds=5.0)
    h.run(0.5)
    h.send(m.END, 7, "complete")  # another trial's end: ignored
    assert h.core.terminal is not None
    h.send(m.END, 1, "aborted")
    assert h.sent(m.ENDED) == [(m.ENDED, 1, "aborted")]
    h.run(0.1)
    assert h.core.terminal is None
    assert h.driver.robot is not None and h.driver.robot._command_n == 0.0


def test_a_late_joiner_starts_with_its_handle_and_box_on_the_target(tmp_path: Path) -> None:
    h = Harness(tmp_path)
    s = Start(3, h.server_now() - 1.0, 4.0, "solo", 1, 0, 10.0, "cvmp", "multisine", 5, 0.0)
    h.resend(s)
    target = make_trajectory("multisine", 5, 9.0)
    assert h.driver.robot is not None
    assert h.driver.robot.x_m == pytest.approx(target.position(1.0), abs=1e-9)
    term = h.core.terminal
    assert term is not None and term.world.x_m == pytest.approx(target.position(1.0), abs=1e-5)
    assert any("joined at game time 1.00 s" in x for x in h.status)
    h.run(0.1)
    h.core.shutdown()
    with np.load(tmp_path / "trial-R9-3-slot0.npz") as log:
        assert log["t_game_s"][0] == pytest.approx(1.001, abs=1e-6)
        assert str(log["end_reason"]) == "exit"
    assert h.driver.robot is not None and not h.driver.robot.enabled


def test_a_better_clock_offset_is_slewed_in_during_a_trial_and_jumped_before() -> None:
    h = Harness()
    h.start(countdown_s=0.5, seconds=5.0)
    h.send(m.OFFSET, h.offset_s + 0.002)  # countdown: a jump
    assert h.core.offset_s == pytest.approx(h.offset_s + 0.002)
    h.run(0.6)
    h.send(m.OFFSET, h.offset_s + 0.003)  # running: 1 ms more, slewed at 10 µs per tick
    assert h.core.offset_s == pytest.approx(h.offset_s + 0.002)
    h.run(0.05)
    assert h.core.offset_s == pytest.approx(h.offset_s + 0.0025)
    h.run(0.06)
    assert h.core.offset_s == pytest.approx(h.offset_s + 0.003)
    h.send(m.OFFSET, h.offset_s + 1.0)  # a new server clock: a jump
    assert h.core.offset_s == pytest.approx(h.offset_s + 1.0)


def test_catch_up_substeps_hand_over_a_packet_when_it_could_first_have_arrived() -> None:
    h = Harness(users=2)
    s = h.start(countdown_s=0.0, condition="haptic", users=2, seconds=5.0)
    h.run(0.5)
    # A 12-ms stall: the packet is read at the wake, sent 5 ms into the stall.
    wake = h.t + 0.012
    g_sent = h.t + 0.005 + h.offset_s - s.t0
    h.core.handle((m.PARTNER, 1, 1, g_sent + s.t0, 0.0, 0.0, 0.0, 0.0, 0.0, 0, 0.0, None), wake)
    term = h.core.terminal
    assert term is not None
    arrivals = []
    for _ in range(12):
        h.k += 1
        h.core.tick(h.t, wake - h.t)
        arrivals.append(term.fades[0].last_rx_s)
    first = next(i for i, a in enumerate(arrivals) if np.isfinite(a))
    g_first = h.t - (11 - first) * MS + h.offset_s - s.t0
    assert g_first >= g_sent - 1e-9 and g_first - g_sent < MS
    assert arrivals[first] == pytest.approx(g_first)


def test_ticks_replayed_after_a_stall_do_not_step_the_motor_faster_than_its_limit(
    tmp_path: Path,
) -> None:
    # The simulated person pushes hard against the resisted box; then the process stalls for
    # 30 ms and the loop replays the 30 missed ticks within 0.3 ms of wall time. What reaches
    # the motor may change by 2000 N/s of wall time (the device's limit), however many ticks the
    # burst holds; the safety layer's own per-tick limit would have allowed 30 × 2 N.
    h = Harness(tmp_path)
    h.start(countdown_s=0.0, seconds=3.0, resistance_n=20.0)
    h.run(1.0)
    stall_end = h.t + 0.030
    for i in range(30):
        h.k += 1
        h.core.tick(h.t, stall_end + 1e-5 * i - h.t)  # run 10 µs apart, 0–29 ms late
    h.run(0.5)
    h.send(m.END, 1, "complete")
    h.flush_logs()
    with np.load(tmp_path / "trial-R9-1-slot0.npz") as log:
        cmd, lateness, t_local = log["command_n"], log["lateness_s"], log["t_game_s"]
    ran_at = t_local + lateness  # game time and local time differ by a constant here
    step = np.abs(np.diff(cmd))
    wall = np.minimum(np.diff(ran_at), 0.001)
    assert np.all(step <= 2000.0 * wall * (1 + 1e-6) + 1e-9)
    assert np.max(np.abs(cmd)) > 2.0  # the motor was rendering force around the stall


def test_a_start_the_terminal_cannot_run_is_refused_without_a_crash() -> None:
    h = Harness()
    h.start(predictor="telepathy")
    assert h.core.terminal is None
    assert any("cannot run it" in x and "telepathy" in x for x in h.status)
    h = Harness(spec=DeviceSpec(group=2))
    h.start(slot=2, users=3, condition="haptic")
    assert h.core.terminal is None
    assert any("sim:group=3" in x for x in h.status)
    h.run(0.1)  # ticks on, motors at rest
    assert h.sent(m.REPORT) == []  # (first report after 1 s)


def test_the_hardwares_own_flags_reach_the_report_in_and_between_trials() -> None:
    # A board's latched fault (or its lost port) is the driver's to know: the once-a-second
    # report carries it beside the terminal's safety flags, so the lobby and dashboard show it.
    h = Harness()
    h.driver.device_flags = lambda: int(Flag.FAULT)  # type: ignore[attr-defined]
    h.run(1.01)  # idle: the loop's own flags
    idle = h.sent(m.REPORT)[-1]
    assert idle[6] & Flag.FAULT and not idle[6] & Flag.LINK_LOST
    h.start()
    h.run(1.01)  # in a trial: the terminal's flags
    assert h.sent(m.REPORT)[-1][6] & Flag.FAULT
    h.driver.device_flags = lambda: 0  # type: ignore[attr-defined]
    h.run(1.0)
    assert not h.sent(m.REPORT)[-1][6] & Flag.FAULT


def test_the_loop_says_which_hardware_it_drives_once_armed_and_again_only_if_it_changes() -> None:
    h = Harness(spec=DeviceSpec(seed=4, member=1, group=2))
    h.run(0.1)
    assert h.sent(m.HARDWARE) == []  # nothing armed yet: nothing to say
    h.start(trial=1, seconds=0.5)
    # Said at the start (during the countdown), with the unit the spec makes.
    assert h.sent(m.HARDWARE) == [(m.HARDWARE, "sim", "seed=4,member=1", "", "")]
    h.run(0.7)
    h.start(trial=2, seconds=0.5)
    h.run(0.7)
    assert len(h.sent(m.HARDWARE)) == 1  # the same hardware: not said again


@pytest.mark.parametrize("predictor", ["ilmp", "cvmp", "nmp"])
def test_a_deadband_start_runs_the_rooms_thresholds_for_its_predictor(predictor: str) -> None:
    start = Start(1, 0.0, 2.0, "haptic", 3, 0, 10.0, predictor, "multisine", 7, 0.0,
                  channel="gain", deadband=True)  # fmt: skip
    trial = build_trial(
        SimDriver(DeviceSpec()), start, -0.3, 100.0, model=load_bundle, stopped=False,
        record=False, room="R1", device_text="sim",
    )  # fmt: skip
    band = trial.terminal.deadband
    assert band is not None and band.params == DeadbandParams.for_predictor(predictor)
    # The ILMP's receivers carry a hand further between states: its room leaves out more.
    assert (band.params.floor_n > DeadbandParams().floor_n) is (predictor == "ilmp")
