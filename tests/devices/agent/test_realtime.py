"""Real-time requests of the loop process: the decisions against fake OSes, then the real thing.

The fakes grant or refuse each call as told and record what was asked; the real-OS tests check
that what a grant says matches what the kernel reports, whatever this machine grants.
"""

from __future__ import annotations

import argparse
import errno
import multiprocessing
import os
from typing import Any

import pytest

from devices.agent import messages as m
from devices.agent.cli import configure_parser
from devices.agent.config import AgentConfig
from devices.agent.device_spec import DeviceSpec
from devices.agent.loop_process import LoopConfig, loop_main
from devices.agent.realtime import (
    CAP_IPC_LOCK,
    EXIT_NO_REALTIME,
    MCL_CURRENT,
    MCL_FUTURE,
    NETWORK_NICE,
    GcPolicy,
    LinuxOs,
    RealtimeGrant,
    RealtimeRequest,
    Refusal,
    device_refusal,
    request_network_priority,
    request_realtime,
)
from devices.agent.runner import loop_config, run_agent

MIB = 2**20
PYTHON = "/opt/python/bin/python3.11"


class FakeOs:
    """Grants or refuses each request as told; records the calls made."""

    def __init__(
        self,
        *,
        fifo_errno: int | None = None,
        fifo_max: int = 99,
        rtprio: int = 0,
        nice_errno: int | None = None,
        nice_now: int = 0,
        rlimit_nice: int = 0,
        mlock_errno: int | None = None,
        memlock: int | None = None,
        mapped: int = 150 * MIB,
        caps: frozenset[int] = frozenset(),
        cpus: frozenset[int] = frozenset({0, 1}),
        affinity_errno: int | None = None,
    ) -> None:
        self.fifo_errno = fifo_errno
        self.fifo_max = fifo_max
        self.rtprio = rtprio
        self.nice_errno = nice_errno
        self.nice_now = nice_now
        self._rlimit_nice = rlimit_nice
        self.mlock_errno = mlock_errno
        self.memlock = memlock
        self.mapped = mapped
        self.caps = caps
        self.cpus = cpus
        self.affinity_errno = affinity_errno
        self.calls: list[tuple[Any, ...]] = []

    def fifo_max_priority(self) -> int:
        return self.fifo_max

    def set_fifo(self, priority: int) -> None:
        self.calls.append(("fifo", priority))
        # Like Linux: without CAP_SYS_NICE a priority up to RLIMIT_RTPRIO is allowed.
        if self.fifo_errno is not None and not (
            self.fifo_errno == errno.EPERM and 0 < priority <= self.rtprio
        ):
            raise OSError(self.fifo_errno, os.strerror(self.fifo_errno))

    def rlimit_rtprio(self) -> int:
        return self.rtprio

    def set_nice(self, nice: int) -> None:
        self.calls.append(("nice", nice))
        lowest = 20 - self._rlimit_nice
        if self.nice_errno is not None and nice < lowest:
            raise OSError(self.nice_errno, os.strerror(self.nice_errno))
        self.nice_now = nice

    def get_nice(self) -> int:
        return self.nice_now

    def rlimit_nice(self) -> int:
        return self._rlimit_nice

    def mlockall(self, flags: int) -> None:
        self.calls.append(("mlockall", flags))
        if self.mlock_errno is not None:
            raise OSError(self.mlock_errno, os.strerror(self.mlock_errno))

    def rlimit_memlock(self) -> int | None:
        return self.memlock

    def mapped_bytes(self) -> int:
        return self.mapped

    def has_capability(self, bit: int) -> bool:
        return bit in self.caps

    def usable_cpus(self) -> frozenset[int]:
        return self.cpus

    def set_affinity(self, cpus: frozenset[int]) -> None:
        self.calls.append(("affinity", cpus))
        if self.affinity_errno is not None:
            raise OSError(self.affinity_errno, os.strerror(self.affinity_errno))

    def python_path(self) -> str:
        return PYTHON

    def asked(self, what: str) -> list[tuple[Any, ...]]:
        return [c for c in self.calls if c[0] == what]


def grant_of(fake: FakeOs, **kw: Any) -> RealtimeGrant:
    return request_realtime(RealtimeRequest(**kw), fake)


def only(grant: RealtimeGrant, what: str) -> Refusal:
    found = [r for r in grant.refusals if r.what == what]
    assert len(found) == 1, grant.refusals
    return found[0]


# -- scheduling ---------------------------------------------------------------------------------
def test_everything_granted_for_a_simulated_agent_is_fifo_80_locked_and_unpinned() -> None:
    fake = FakeOs()
    g = grant_of(fake)
    assert (g.policy, g.priority, g.nice, g.memory_locked, g.cpu, g.cpus) == (
        "SCHED_FIFO", 80, None, True, None, 2,
    )  # fmt: skip
    assert g.refusals == ()
    assert fake.asked("fifo") == [("fifo", 80)]
    assert fake.asked("mlockall") == [("mlockall", MCL_CURRENT | MCL_FUTURE)]
    assert fake.asked("affinity") == []  # three sim agents on 2 cores must not pile up
    assert fake.asked("nice") == []
    assert g.describe() == "real-time: SCHED_FIFO 80, memory locked, not pinned (2 cpu(s))"


def test_the_priority_is_clipped_to_the_os_maximum() -> None:
    fake = FakeOs(fifo_max=49)
    assert grant_of(fake).priority == 49
    assert fake.asked("fifo") == [("fifo", 49)]


def test_eperm_with_an_rtprio_limit_gets_fifo_at_that_limit() -> None:
    fake = FakeOs(fifo_errno=errno.EPERM, rtprio=50)
    g = grant_of(fake)
    assert (g.policy, g.priority) == ("SCHED_FIFO", 50)
    assert fake.asked("fifo") == [("fifo", 80), ("fifo", 50)]
    assert g.refusals == ()


def test_eperm_without_rtprio_falls_back_to_nice_and_says_how_to_grant_it() -> None:
    fake = FakeOs(fifo_errno=errno.EPERM, rtprio=0)
    g = grant_of(fake)
    assert (g.policy, g.priority, g.nice) == ("SCHED_OTHER", 0, -10)
    assert fake.asked("nice") == [("nice", -10)]
    msg = only(g, "SCHED_FIFO").message
    assert msg.startswith("SCHED_FIFO refused (RLIMIT_RTPRIO is 0, no CAP_SYS_NICE)")
    assert "at nice -10 instead" in msg
    assert "rtprio 90" in msg and "/etc/security/limits.conf" in msg
    assert f"setcap cap_sys_nice,cap_ipc_lock+ep {PYTHON}" in msg
    assert "LimitRTPRIO=90" in msg and "LimitMEMLOCK=infinity" in msg
    assert g.describe() == "real-time: SCHED_OTHER nice -10, memory locked, not pinned (2 cpu(s))"


def test_a_refused_nice_falls_back_to_what_rlimit_nice_allows() -> None:
    # RLIMIT_NICE 25: nice down to 20 - 25 = -5 is allowed, -10 is not.
    fake = FakeOs(fifo_errno=errno.EPERM, nice_errno=errno.EACCES, rlimit_nice=25)
    g = grant_of(fake)
    assert g.nice == -5
    assert fake.asked("nice") == [("nice", -10), ("nice", -5)]
    assert "at nice -5 instead (nice -10 refused too)" in only(g, "SCHED_FIFO").message


def test_no_nice_either_runs_at_normal_priority_and_says_so() -> None:
    fake = FakeOs(fifo_errno=errno.EPERM, nice_errno=errno.EACCES, rlimit_nice=0)
    g = grant_of(fake)
    assert (g.policy, g.nice) == ("SCHED_OTHER", None)
    assert "at normal priority (nice -10 refused too)" in only(g, "SCHED_FIFO").message
    assert g.describe().startswith("real-time: SCHED_OTHER, memory locked")


def test_a_fifo_refusal_that_is_not_eperm_names_the_error() -> None:
    fake = FakeOs(fifo_errno=errno.EINVAL, rtprio=90)
    g = grant_of(fake)
    assert not g.fifo
    assert fake.asked("fifo") == [("fifo", 80)]  # EINVAL: no lower priority would help
    assert only(g, "SCHED_FIFO").message.startswith("SCHED_FIFO refused (EINVAL: ")


# -- memory ---------------------------------------------------------------------------------
def test_a_small_memlock_limit_is_not_tried_and_the_refusal_says_how_to_lift_it() -> None:
    fake = FakeOs(memlock=8 * MIB)
    g = grant_of(fake)
    assert not g.memory_locked
    assert fake.asked("mlockall") == []  # MCL_FUTURE would make a later allocation fail
    msg = only(g, "mlockall").message
    assert msg.startswith("memory not locked (RLIMIT_MEMLOCK is 8 MiB, the loop process maps ")
    assert "memlock unlimited" in msg and "LimitMEMLOCK=infinity" in msg
    assert "cap_ipc_lock" in msg
    assert g.fifo and g.describe() == (
        "real-time: SCHED_FIFO 80, memory not locked, not pinned (2 cpu(s))"
    )


def test_a_small_memlock_limit_is_no_obstacle_with_cap_ipc_lock() -> None:
    fake = FakeOs(memlock=8 * MIB, caps=frozenset({CAP_IPC_LOCK}))
    assert grant_of(fake).memory_locked
    assert len(fake.asked("mlockall")) == 1


def test_a_memlock_limit_above_the_mappings_plus_headroom_is_tried() -> None:
    fake = FakeOs(memlock=4096 * MIB, mapped=150 * MIB)
    assert grant_of(fake).memory_locked


def test_a_failing_mlockall_is_reported_with_its_error() -> None:
    fake = FakeOs(mlock_errno=errno.ENOMEM)
    g = grant_of(fake)
    assert not g.memory_locked
    assert only(g, "mlockall").message.startswith("memory not locked (mlockall failed: ENOMEM: ")


def test_everything_refused_gives_one_refusal_per_request() -> None:
    fake = FakeOs(fifo_errno=errno.EPERM, nice_errno=errno.EPERM, mlock_errno=errno.EPERM)
    g = grant_of(fake, real_device=True, cpu=None)
    assert sorted(r.what for r in g.refusals) == ["SCHED_FIFO", "mlockall"]
    assert g.cpu == 1  # the core is still taken: it does not need rights


# -- cores ------------------------------------------------------------------------------------
@pytest.mark.parametrize(
    ("cpus", "pinned"),
    [
        (frozenset({0}), None),  # one core: nothing to have to itself
        (frozenset({0, 1}), 1),
        (frozenset({0, 1, 2, 3}), 3),
        (frozenset({2, 5}), 5),  # an affinity mask that excludes core 0
    ],
)
def test_a_real_robot_takes_the_highest_core_when_it_has_two_or_more(
    cpus: frozenset[int], pinned: int | None
) -> None:
    fake = FakeOs(cpus=cpus)
    g = grant_of(fake, real_device=True)
    assert g.cpu == pinned
    assert g.cpus == len(cpus)
    assert fake.asked("affinity") == ([] if pinned is None else [("affinity", frozenset({pinned}))])
    assert g.refusals == ()


@pytest.mark.parametrize("cpus", [frozenset({0, 1}), frozenset(range(8))])
def test_a_simulated_agent_is_never_pinned_on_its_own(cpus: frozenset[int]) -> None:
    fake = FakeOs(cpus=cpus)
    assert grant_of(fake, real_device=False).cpu is None
    assert fake.asked("affinity") == []


def test_an_explicit_cpu_pins_any_device_even_with_realtime_off() -> None:
    fake = FakeOs()
    g = grant_of(fake, mode="off", cpu=0)
    assert g.cpu == 0
    assert fake.asked("affinity") == [("affinity", frozenset({0}))]
    assert g.describe() == "real-time off (--realtime off): SCHED_OTHER, memory not locked, cpu 0"


def test_a_cpu_that_is_not_usable_is_refused_with_the_usable_ones() -> None:
    fake = FakeOs(cpus=frozenset({0, 1}))
    g = grant_of(fake, cpu=7)
    assert g.cpu is None
    assert fake.asked("affinity") == []
    assert only(g, "cpu").message == (
        "--cpu 7 is not a core this process may use (usable: 0,1); the loop runs unpinned. "
        "Name one of those cores."
    )


def test_a_failing_setaffinity_is_reported() -> None:
    fake = FakeOs(affinity_errno=errno.EINVAL)
    g = grant_of(fake, real_device=True)
    assert g.cpu is None
    assert only(g, "cpu").message.startswith("pinning the loop to cpu 1 failed (EINVAL: ")


def test_realtime_off_asks_for_nothing() -> None:
    fake = FakeOs()
    g = grant_of(fake, mode="off", real_device=True)
    assert fake.calls == []
    assert (g.fifo, g.memory_locked, g.cpu, g.refusals) == (False, False, None, ())
    assert g.describe() == (
        "real-time off (--realtime off): SCHED_OTHER, memory not locked, not pinned (2 cpu(s))"
    )


@pytest.mark.parametrize("kw", [{"mode": "on"}, {"cpu": -1}, {"priority": 0}, {"priority": 100}])
def test_bad_requests_are_refused(kw: dict[str, Any]) -> None:
    with pytest.raises(ValueError):
        RealtimeRequest(**kw)


# -- the real-robot rule ----------------------------------------------------------------------
FULL = RealtimeGrant("auto", "SCHED_FIFO", 80, None, True, 1, 2)
NO_FIFO = RealtimeGrant("auto", "SCHED_OTHER", 0, -10, True, 1, 2)
NO_LOCK = RealtimeGrant("auto", "SCHED_FIFO", 80, None, False, 1, 2)
NOTHING = RealtimeGrant("auto", "SCHED_OTHER", 0, None, False, None, 2)
OFF = RealtimeGrant("off", "SCHED_OTHER", 0, None, False, None, 2)


@pytest.mark.parametrize("grant", [FULL, NO_FIFO, NO_LOCK, NOTHING, OFF])
def test_a_simulated_device_is_never_refused(grant: RealtimeGrant) -> None:
    assert device_refusal(grant, False, "sim:seed=1,group=3,population=healthy", False) is None


@pytest.mark.parametrize("grant", [FULL, NO_FIFO, NO_LOCK, NOTHING, OFF])
def test_the_override_lets_a_real_robot_run(grant: RealtimeGrant) -> None:
    assert device_refusal(grant, True, "serial:/dev/ttyUSB0", True) is None


@pytest.mark.parametrize(
    ("grant", "missing", "why"),
    [
        (FULL, None, ""),
        (NO_FIFO, "without SCHED_FIFO (", "refused by the OS"),
        (NO_LOCK, "without locked memory (", "refused by the OS"),
        (NOTHING, "without SCHED_FIFO and locked memory (", "refused by the OS"),
        (OFF, "without SCHED_FIFO and locked memory (", "--realtime off"),
    ],
)
def test_a_real_robot_is_refused_without_fifo_or_locked_memory(
    grant: RealtimeGrant, missing: str | None, why: str
) -> None:
    text = device_refusal(grant, True, "serial:/dev/ttyUSB0", False)
    if missing is None:
        assert text is None
        return
    assert text is not None
    assert text.startswith("refusing to drive the real robot 'serial:/dev/ttyUSB0' " + missing)
    assert why in text
    assert "--allow-no-realtime" in text
    assert "motors were never enabled" in text


# -- the garbage collector --------------------------------------------------------------------
def test_gc_collects_fully_when_idle_at_a_low_rate() -> None:
    p = GcPolicy(idle_period_s=1.0)
    assert p.decide(10.0, False, 0, (0, 0, 0)) == 2  # the first idle wake
    assert p.decide(10.5, False, 0, (5000, 0, 0)) is None
    assert p.decide(10.999, False, 0, (5000, 0, 0)) is None
    assert p.decide(11.0, False, 0, (5000, 0, 0)) == 2
    # Ten minutes idle, woken every 7 ms: a full collection at the first wake a second after
    # the last one, never sooner and never later, and nothing else.
    times = [11.0 + k * 0.007 for k in range(1, 85_715)]
    collected = [t for t in times if p.decide(t, False, 0, (0, 0, 0)) == 2]
    gaps = [b - a for a, b in zip([11.0, *collected], collected, strict=False)]
    assert len(gaps) > 500
    assert all(1.0 <= gap < 1.007 + 1e-9 for gap in gaps)
    assert p.collections[:2] == [0, 0]


def test_gc_stays_out_of_a_trial_until_its_backstop_and_collects_when_it_ends() -> None:
    p = GcPolicy(idle_period_s=1.0, young_limit=10_000, middle_limit=10)
    assert p.decide(0.0, True, 0, (9_999, 9, 0)) is None
    assert p.decide(100.0, True, 0, (9_999, 9, 0)) is None  # however long: time is no trigger
    assert p.decide(100.0, True, 0, (10_000, 0, 0)) == 0
    assert p.decide(100.0, True, 0, (10_000, 10, 0)) == 1
    assert p.decide(100.0, True, 0, (0, 10, 5)) == 1
    # The trial ended (the counter moved): a full collection at the next wake, even if the next
    # trial is already set up.
    assert p.decide(100.1, True, 1, (0, 0, 0)) == 2
    assert p.decide(100.2, True, 1, (0, 0, 0)) is None
    assert p.decide(100.3, False, 1, (0, 0, 0)) is None  # idle, but collected 0.2 s ago
    assert p.decide(101.1, False, 1, (0, 0, 0)) == 2
    assert p.collections == [1, 2, 2]


# -- the real OS -------------------------------------------------------------------------------
def _child_request(conn: Any, mode: str) -> None:
    grant = request_realtime(RealtimeRequest(mode), LinuxOs())
    policy = os.sched_getscheduler(0)
    priority = os.sched_getparam(0).sched_priority
    with open("/proc/self/status", encoding="ascii") as f:
        locked_kib = next(int(line.split()[1]) for line in f if line.startswith("VmLck:"))
    conn.send((grant, policy, priority, locked_kib, os.getpriority(os.PRIO_PROCESS, 0)))
    conn.close()


def _in_child(mode: str) -> tuple[RealtimeGrant, int, int, int, int]:
    ctx = multiprocessing.get_context("spawn")
    parent, child = ctx.Pipe()
    proc = ctx.Process(target=_child_request, args=(child, mode))
    proc.start()
    child.close()
    try:
        assert parent.poll(60.0), "the child did not answer"
        result: tuple[RealtimeGrant, int, int, int, int] = parent.recv()
    finally:
        proc.join(10.0)
    assert proc.exitcode == 0
    return result


def test_a_real_request_reports_what_the_kernel_granted() -> None:
    grant, policy, priority, locked_kib, nice = _in_child("auto")
    if grant.fifo:
        assert policy == os.SCHED_FIFO
        assert priority == grant.priority > 0
        assert not [r for r in grant.refusals if r.what == "SCHED_FIFO"]
    else:
        assert policy == os.SCHED_OTHER
        assert only(grant, "SCHED_FIFO").message
        assert nice == (grant.nice if grant.nice is not None else 0)
    assert (locked_kib > 0) == grant.memory_locked
    assert grant.memory_locked or only(grant, "mlockall").message
    assert grant.cpu is None  # not a real robot, no --cpu: never pinned


def test_realtime_off_leaves_the_process_as_it_was() -> None:
    grant, policy, priority, locked_kib, _nice = _in_child("off")
    assert (policy, priority, locked_kib) == (os.SCHED_OTHER, 0, 0)
    assert not grant.fifo and not grant.memory_locked and grant.refusals == ()


# -- the loop process --------------------------------------------------------------------------
def _run_loop(config: LoopConfig, quit_after_ready: bool) -> tuple[list[m.Msg], int | None]:
    ctx = multiprocessing.get_context("spawn")
    parent, child = ctx.Pipe(duplex=True)
    proc = ctx.Process(target=loop_main, args=(child, config), daemon=True)
    proc.start()
    child.close()
    got: list[m.Msg] = []
    try:
        while parent.poll(60.0):
            try:
                msg = parent.recv()
            except EOFError:
                break
            got.append(msg)
            if msg[0] == m.READY and quit_after_ready:
                parent.send((m.QUIT,))
    finally:
        proc.join(20.0)
        if proc.is_alive():
            proc.kill()
            proc.join()
    return got, proc.exitcode


def test_a_real_robot_without_realtime_is_not_driven_and_exits_3() -> None:
    # "serial" has no driver yet: reaching make_driver would end in a different error (exit 1).
    config = LoopConfig(device=DeviceSpec(kind="serial"), realtime="off")
    got, code = _run_loop(config, quit_after_ready=False)
    assert code == EXIT_NO_REALTIME
    assert not [x for x in got if x[0] in (m.READY, m.SUMMARY)]
    warnings = [x[1] for x in got if x[0] == m.STATUS and x[2]]
    assert len(warnings) == 1
    assert warnings[0].startswith("refusing to drive the real robot 'serial:")


def test_a_simulated_loop_reports_its_grant_once_and_in_its_summary() -> None:
    got, code = _run_loop(LoopConfig(device=DeviceSpec()), quit_after_ready=True)
    assert code == 0
    tags = [x[0] for x in got]
    assert m.READY in tags and tags[-1] == m.SUMMARY
    grants = [x[1] for x in got if x[0] == m.STATUS and x[1].startswith("real-time")]
    assert len(grants) == 1
    assert got[-1][-1] == grants[0]
    # Every refusal was said before the loop was ready, once each, as a warning.
    ready_at = tags.index(m.READY)
    warned_at = [i for i, x in enumerate(got) if x[0] == m.STATUS and x[2]]
    warnings = [got[i][1] for i in warned_at]
    assert len(set(warnings)) == len(warnings)
    assert all(i < ready_at for i in warned_at)
    if "SCHED_FIFO " in grants[0]:
        assert not any(w.startswith("SCHED_FIFO refused") for w in warnings)
    else:
        assert sum(w.startswith("SCHED_FIFO refused") for w in warnings) == 1


# -- the options -------------------------------------------------------------------------------
def _parse(*argv: str) -> argparse.Namespace:
    p = argparse.ArgumentParser(prog="haptinet agent")
    configure_parser(p)
    return p.parse_args(["--token", "t", *argv])


def test_the_realtime_options_reach_the_loop_process() -> None:
    args = _parse("--realtime", "off", "--cpu", "0", "--allow-no-realtime")
    config = AgentConfig(
        token=args.token,
        realtime=args.realtime,
        cpu=args.cpu,
        allow_no_realtime=args.allow_no_realtime,
    )
    lc = loop_config(config)
    assert (lc.realtime, lc.cpu, lc.allow_no_realtime) == ("off", 0, True)
    defaults = loop_config(AgentConfig(token="t"))
    assert (defaults.realtime, defaults.cpu, defaults.allow_no_realtime) == ("auto", None, False)
    d = _parse()
    assert (d.realtime, d.cpu, d.allow_no_realtime) == ("auto", None, False)


@pytest.mark.parametrize(
    ("argv", "error"),
    [
        (["--realtime", "on"], "invalid choice: 'on'"),
        (["--cpu", "x"], "not a core number"),
        (["--cpu", "-1"], "must be ≥ 0"),
        (["--cpu", "4096"], "core 4096 is not usable here (usable: "),
    ],
)
def test_bad_realtime_options_are_argument_errors(
    argv: list[str], error: str, capsys: pytest.CaptureFixture[str]
) -> None:
    with pytest.raises(SystemExit) as info:
        _parse(*argv)
    assert info.value.code == 2
    assert error in capsys.readouterr().err


def test_help_explains_the_realtime_rule_and_exit_code_3(
    capsys: pytest.CaptureFixture[str],
) -> None:
    with pytest.raises(SystemExit):
        _parse("--help")
    text = capsys.readouterr().out
    assert "--allow-no-realtime" in text and "--realtime {auto,off}" in text
    assert "3 a real robot without SCHED_FIFO or locked memory" in text
    assert "haptinet doctor" in text


def test_the_agent_exits_3_when_its_real_robot_is_refused(
    capsys: pytest.CaptureFixture[str],
) -> None:
    # Nothing listens on the server address: the refusal comes before any connection matters.
    config = AgentConfig(
        token="t", server="ws://127.0.0.1:9", device=DeviceSpec(kind="serial"), realtime="off"
    )
    assert run_agent(config) == EXIT_NO_REALTIME
    err = capsys.readouterr().err
    assert "refusing to drive the real robot 'serial:" in err


def test_the_network_process_asks_for_nice_minus_5_under_auto_and_nothing_under_off() -> None:
    fake = FakeOs()
    assert request_network_priority("auto", fake) == (NETWORK_NICE, None)
    assert fake.asked("nice") == [("nice", -5)]
    off = FakeOs()
    assert request_network_priority("off", off) == (None, None)
    assert off.asked("nice") == []


def test_a_refused_network_nice_is_said_with_how_to_grant_it() -> None:
    fake = FakeOs(nice_errno=errno.EACCES, rlimit_nice=0)
    nice, refusal = request_network_priority("auto", fake)
    assert nice is None and refusal is not None and refusal.what == "nice"
    assert refusal.message.startswith(
        "the network process runs at normal priority (nice -5 refused too)"
    )
    assert "'@haptinet - nice -5'" in refusal.message and "LimitNICE=-5" in refusal.message
    assert f"setcap cap_sys_nice+ep {PYTHON}" in refusal.message


def test_a_partly_refused_network_nice_takes_what_rlimit_nice_allows() -> None:
    # RLIMIT_NICE 22: down to nice -2 is allowed.
    fake = FakeOs(nice_errno=errno.EACCES, rlimit_nice=22)
    nice, refusal = request_network_priority("auto", fake)
    assert nice == -2 and fake.asked("nice") == [("nice", -5), ("nice", -2)]
    assert refusal is not None and "at nice -2 (nice -5 refused too)" in refusal.message
