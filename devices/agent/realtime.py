"""What a real-time loop asks of the OS, and what it got: SCHED_FIFO, locked memory, a core, gc.

:func:`request_realtime` makes the requests through a :class:`RealtimeOs` (the real one is
:class:`LinuxOs`; tests pass fakes that grant or refuse) and returns a :class:`RealtimeGrant`:
what was obtained, and one :class:`Refusal` per request the OS refused, each carrying the
sentence an operator needs to grant it. :func:`device_refusal` is the rule for a real robot;
:class:`GcPolicy` keeps the garbage collector out of the ticks. Everything here but
:class:`LinuxOs` is pure.

The requests, in order:

* **Scheduling**: ``SCHED_FIFO`` at :data:`DEFAULT_PRIORITY` (80: above the kernel's threaded
  interrupt handlers at 50, below its watchdogs at 99), clipped to the highest the OS allows;
  when refused for lack of rights but ``RLIMIT_RTPRIO`` allows a lower priority, that one. When
  SCHED_FIFO is refused altogether, nice :data:`FALLBACK_NICE` as a fallback (or the lowest
  ``RLIMIT_NICE`` allows): a higher share of the CPU, though no guarantee against a busy machine.
* **Memory**: ``mlockall(MCL_CURRENT | MCL_FUTURE)``, so no tick waits on a page fault. With a
  finite ``RLIMIT_MEMLOCK`` smaller than the process's mappings plus
  :data:`MEMLOCK_HEADROOM_BYTES` (and no ``CAP_IPC_LOCK``) it is not even tried: MCL_FUTURE would
  then turn a later allocation into a MemoryError in the middle of a trial.
* **A core**: the rule is that the loop is pinned only when it can have a core to itself —
  ``--cpu N`` pins it to core N (any device kind; the operator knows the machine), and a real
  robot (one terminal per PC) on a PC with ≥ 2 usable cores is pinned to the highest-numbered
  one (core 0 takes most interrupts and housekeeping). A simulated agent is never pinned on its
  own: three of them on a 2-core machine would otherwise pile up on the same core.

The network process (which carries the partners' packets to the loop and the loop's states to the
server) asks for less: nice :data:`NETWORK_NICE` under ``auto``, through
:func:`request_network_priority`. On a busy PC a packet waiting behind other programs reaches the
loop late, and a late partner fades out of the coupling.

Threads the loop process starts later (the trial-log writer) inherit its policy; they run
between trials, briefly, and block on file I/O.

Why one module of ~480 lines: each request's rule, its refusal sentence and the
:class:`LinuxOs` call that grants it are read together when a PC's rights are set up.
"""

from __future__ import annotations

import ctypes
import ctypes.util
import errno
import gc
import os
import resource
import sys
from dataclasses import dataclass, field
from typing import Final, Protocol

#: The SCHED_FIFO priority asked for (1–99 on Linux).
DEFAULT_PRIORITY: Final = 80
#: The nice level asked for when SCHED_FIFO is refused.
FALLBACK_NICE: Final = -10
#: The nice level the network process asks for under ``auto``: above ordinary programs, below
#: the loop's own fallback.
NETWORK_NICE: Final = -5
#: A finite RLIMIT_MEMLOCK must cover the current mappings plus this much growth.
MEMLOCK_HEADROOM_BYTES: Final = 256 * 2**20
MCL_CURRENT: Final = 1
MCL_FUTURE: Final = 2
#: Exit code of the loop process (and of ``haptinet agent``) when a real robot is refused
#: for want of real-time rights.
EXIT_NO_REALTIME: Final = 3
REALTIME_MODES: Final = ("auto", "off")
#: Linux capability bits (``/proc/self/status`` CapEff).
CAP_IPC_LOCK: Final = 14
CAP_SYS_NICE: Final = 23

GRANT_HOWTO: Final = (
    "To grant it: add '@haptinet - rtprio 90' and '@haptinet - memlock unlimited' to "
    "/etc/security/limits.conf (for the operator's group) and log in again; or "
    "'sudo setcap cap_sys_nice,cap_ipc_lock+ep {python}'; or run the agent from a systemd "
    "unit with LimitRTPRIO=90 and LimitMEMLOCK=infinity."
)

NICE_HOWTO: Final = (
    "To grant it: add '@haptinet - nice {nice}' to /etc/security/limits.conf (for the "
    "operator's group) and log in again; or 'sudo setcap cap_sys_nice+ep {python}'; or run the "
    "agent from a systemd unit with LimitNICE={nice}."
)


class RealtimeOs(Protocol):
    """The OS calls the requests need (a fake in tests). Calls raise OSError when refused."""

    def fifo_max_priority(self) -> int: ...

    def set_fifo(self, priority: int) -> None: ...

    def rlimit_rtprio(self) -> int:
        """The soft RLIMIT_RTPRIO (0: none without CAP_SYS_NICE)."""
        ...

    def set_nice(self, nice: int) -> None: ...

    def get_nice(self) -> int: ...

    def rlimit_nice(self) -> int:
        """The soft RLIMIT_NICE: the lowest nice allowed is 20 − this."""
        ...

    def mlockall(self, flags: int) -> None: ...

    def rlimit_memlock(self) -> int | None:
        """The soft RLIMIT_MEMLOCK in bytes; ``None``: unlimited."""
        ...

    def mapped_bytes(self) -> int:
        """The process's mapped memory (VmSize), what MCL_CURRENT must lock."""
        ...

    def has_capability(self, bit: int) -> bool: ...

    def usable_cpus(self) -> frozenset[int]: ...

    def set_affinity(self, cpus: frozenset[int]) -> None: ...

    def python_path(self) -> str: ...


@dataclass(frozen=True)
class RealtimeRequest:
    #: ``auto``: ask for SCHED_FIFO, mlockall (and a core, by the rule above); ``off``: ask for
    #: nothing but an explicit ``cpu``.
    mode: str = "auto"
    #: A real robot (any device kind but ``sim``): pinned automatically, held to
    #: :func:`device_refusal`.
    real_device: bool = False
    #: ``--cpu N``: pin the loop to core N.
    cpu: int | None = None
    priority: int = DEFAULT_PRIORITY
    nice: int = FALLBACK_NICE

    def __post_init__(self) -> None:
        if self.mode not in REALTIME_MODES:
            raise ValueError(f"realtime mode must be one of {', '.join(REALTIME_MODES)}")
        if self.cpu is not None and self.cpu < 0:
            raise ValueError(f"cpu must be ≥ 0, got {self.cpu}")
        if not 1 <= self.priority <= 99:
            raise ValueError(f"SCHED_FIFO priority must be in 1..99, got {self.priority}")


@dataclass(frozen=True)
class Refusal:
    #: ``SCHED_FIFO``, ``mlockall`` or ``cpu``.
    what: str
    #: What happened and what to do, for the operator.
    message: str


@dataclass(frozen=True)
class RealtimeGrant:
    mode: str = "auto"
    #: ``SCHED_FIFO`` or ``SCHED_OTHER``.
    policy: str = "SCHED_OTHER"
    #: The SCHED_FIFO priority (0 under SCHED_OTHER).
    priority: int = 0
    #: The nice level set as the fallback (``None``: not changed).
    nice: int | None = None
    memory_locked: bool = False
    #: The core the loop is pinned to (``None``: not pinned).
    cpu: int | None = None
    #: Cores the process may use.
    cpus: int = 1
    refusals: tuple[Refusal, ...] = field(default=())

    @property
    def fifo(self) -> bool:
        return self.policy == "SCHED_FIFO"

    def describe(self) -> str:
        """One line, e.g. ``real-time: SCHED_FIFO 80, memory locked, cpu 1``."""
        if self.fifo:
            sched = f"SCHED_FIFO {self.priority}"
        elif self.nice is not None:
            sched = f"SCHED_OTHER nice {self.nice}"
        else:
            sched = "SCHED_OTHER"
        memory = "memory locked" if self.memory_locked else "memory not locked"
        cpu = f"cpu {self.cpu}" if self.cpu is not None else f"not pinned ({self.cpus} cpu(s))"
        head = "real-time" if self.mode == "auto" else "real-time off (--realtime off)"
        return f"{head}: {sched}, {memory}, {cpu}"


def _cpu_list(cpus: frozenset[int]) -> str:
    return ",".join(str(c) for c in sorted(cpus)) or "none"


def _mib(n: int) -> str:
    return f"{n / 2**20:.0f} MiB"


def request_realtime(req: RealtimeRequest, osapi: RealtimeOs) -> RealtimeGrant:
    """Ask ``osapi`` for what ``req`` says; the grant obtained, with a refusal per request."""
    refusals: list[Refusal] = []
    howto = GRANT_HOWTO.format(python=osapi.python_path())
    cpus = osapi.usable_cpus()

    policy, priority, nice = "SCHED_OTHER", 0, None
    locked = False
    if req.mode == "auto":
        priority, fifo_error = _request_fifo(req, osapi)
        if priority:
            policy = "SCHED_FIFO"
        else:
            nice, fallback = _request_nice(req, osapi)
            refusals.append(
                Refusal(
                    "SCHED_FIFO",
                    f"SCHED_FIFO refused ({fifo_error}): the 1 kHz loop runs {fallback} and "
                    f"shares the CPU with everything else on this PC. {howto}",
                )
            )
        locked, lock_error = _request_mlock(osapi)
        if not locked:
            refusals.append(
                Refusal(
                    "mlockall",
                    f"memory not locked ({lock_error}): a page fault can stall a tick by "
                    f"milliseconds. {howto}",
                )
            )

    cpu, cpu_refusal = _request_cpu(req, osapi, cpus)
    if cpu_refusal is not None:
        refusals.append(cpu_refusal)
    return RealtimeGrant(
        req.mode, policy, priority, nice, locked, cpu, max(1, len(cpus)), tuple(refusals)
    )


def _request_fifo(req: RealtimeRequest, osapi: RealtimeOs) -> tuple[int, str]:
    """The SCHED_FIFO priority obtained (0: refused) and, if refused, why."""
    try:
        want = min(req.priority, osapi.fifo_max_priority())
        osapi.set_fifo(want)
        return want, ""
    except OSError as exc:
        if exc.errno != errno.EPERM:
            return 0, _oserror(exc)
        limit = osapi.rlimit_rtprio()
        if 0 < limit < want:
            try:
                osapi.set_fifo(limit)
                return limit, ""
            except OSError as again:
                return 0, _oserror(again)
        caps = "CAP_SYS_NICE" if osapi.has_capability(CAP_SYS_NICE) else "no CAP_SYS_NICE"
        return 0, f"RLIMIT_RTPRIO is {limit}, {caps}"


def _request_nice(req: RealtimeRequest, osapi: RealtimeOs) -> tuple[int | None, str]:
    """The fallback: nice ``req.nice``, else the lowest RLIMIT_NICE allows; and a phrase."""
    return _lower_nice(req.nice, osapi, " instead")


def _lower_nice(want: int, osapi: RealtimeOs, instead: str = "") -> tuple[int | None, str]:
    """Nice ``want``, else the lowest RLIMIT_NICE allows (``None``: unchanged); and a phrase."""
    try:
        osapi.set_nice(want)
        return want, f"at nice {want}{instead}"
    except OSError:
        pass
    try:
        current = osapi.get_nice()
        lowest = 20 - osapi.rlimit_nice()
        if want < lowest < current:
            osapi.set_nice(lowest)
            return lowest, f"at nice {lowest}{instead} (nice {want} refused too)"
    except OSError:
        pass
    return None, f"at normal priority (nice {want} refused too)"


def request_network_priority(mode: str, osapi: RealtimeOs) -> tuple[int | None, Refusal | None]:
    """The network process's request: nice :data:`NETWORK_NICE` under ``auto`` (nothing under
    ``off``). Returns the nice level set (``None``: unchanged) and the refusal, if any."""
    if mode != "auto":
        return None, None
    nice, phrase = _lower_nice(NETWORK_NICE, osapi)
    if nice == NETWORK_NICE:
        return nice, None
    howto = NICE_HOWTO.format(nice=NETWORK_NICE, python=osapi.python_path())
    return nice, Refusal(
        "nice",
        f"the network process runs {phrase}: on a busy PC partners' packets can reach the "
        f"loop late. {howto}",
    )


def _request_mlock(osapi: RealtimeOs) -> tuple[bool, str]:
    limit = osapi.rlimit_memlock()
    if limit is not None and not osapi.has_capability(CAP_IPC_LOCK):
        need = osapi.mapped_bytes() + MEMLOCK_HEADROOM_BYTES
        if limit < need:
            return False, (
                f"RLIMIT_MEMLOCK is {_mib(limit)}, the loop process maps {_mib(need)} with room "
                "to grow; not tried, as a later allocation would fail"
            )
    try:
        osapi.mlockall(MCL_CURRENT | MCL_FUTURE)
        return True, ""
    except OSError as exc:
        return False, f"mlockall failed: {_oserror(exc)}"


def _request_cpu(
    req: RealtimeRequest, osapi: RealtimeOs, cpus: frozenset[int]
) -> tuple[int | None, Refusal | None]:
    want = req.cpu
    if want is None:
        if req.mode != "auto" or not req.real_device or len(cpus) < 2:
            return None, None
        want = max(cpus)
    elif want not in cpus:
        return None, Refusal(
            "cpu",
            f"--cpu {want} is not a core this process may use (usable: {_cpu_list(cpus)}); "
            "the loop runs unpinned. Name one of those cores.",
        )
    try:
        osapi.set_affinity(frozenset({want}))
    except OSError as exc:
        return None, Refusal(
            "cpu", f"pinning the loop to cpu {want} failed ({_oserror(exc)}); it runs unpinned."
        )
    return want, None


def _oserror(exc: OSError) -> str:
    if exc.errno is not None:
        return f"{errno.errorcode.get(exc.errno, exc.errno)}: {os.strerror(exc.errno)}"
    return str(exc) or type(exc).__name__


def device_refusal(
    grant: RealtimeGrant, real_device: bool, device_text: str, allow_no_realtime: bool
) -> str | None:
    """Why a real robot must not run on ``grant`` (``None``: it may).

    A stalled tick on a real robot holds the last force on a patient's arm; SCHED_FIFO and locked
    memory are what keep ticks from stalling, so a real robot runs without them only when the
    operator says so explicitly. A simulated device (``sim``) only warns.
    """
    if not real_device or allow_no_realtime:
        return None
    checks = (("SCHED_FIFO", grant.fifo), ("locked memory", grant.memory_locked))
    missing = [what for what, ok in checks if not ok]
    if not missing:
        return None
    why = "--realtime off" if grant.mode == "off" else "refused by the OS, see above"
    return (
        f"refusing to drive the real robot {device_text!r} without {' and '.join(missing)} "
        f"({why}): a stalled tick would hold a stale force on the patient's arm. Grant the "
        "rights (or use --realtime auto), or pass --allow-no-realtime to run it anyway; the "
        "motors were never enabled."
    )


class GcPolicy:
    """When the loop process runs the garbage collector: between ticks, never inside one.

    The automatic collector is off for the whole run (it would fire inside whichever allocation
    crosses its threshold, mid-tick). Instead, after the ticks of a wake, :meth:`decide` names the
    generation to collect, if any: a full collection when a trial has ended (between trials) and
    every ``idle_period_s`` while no trial is set up, so a long idle run cannot grow; during a
    trial only the young generations, and only once ``young_limit`` objects have accumulated (a
    tick allocates almost no container objects, so that is rare: a backstop for long trials).
    """

    def __init__(
        self, idle_period_s: float = 1.0, young_limit: int = 10_000, middle_limit: int = 10
    ) -> None:
        self.idle_period_s = idle_period_s
        self.young_limit = young_limit
        self.middle_limit = middle_limit
        self._trials_ended = 0
        self._last_full_s: float | None = None
        self.collections = [0, 0, 0]

    def decide(
        self, now_s: float, in_trial: bool, trials_ended: int, counts: tuple[int, int, int]
    ) -> int | None:
        """The generation to collect now (2: full), or ``None``; counts: ``gc.get_count()``."""
        gen: int | None = None
        if trials_ended != self._trials_ended:
            self._trials_ended = trials_ended
            gen = 2
        elif not in_trial:
            if self._last_full_s is None or now_s - self._last_full_s >= self.idle_period_s:
                gen = 2
        elif counts[1] >= self.middle_limit:
            gen = 1
        elif counts[0] >= self.young_limit:
            gen = 0
        if gen == 2:
            self._last_full_s = now_s
        if gen is not None:
            self.collections[gen] += 1
        return gen


def start_gc_policy() -> GcPolicy:
    """Freeze what is alive now (modules, warm caches); take over from the automatic collector."""
    gc.collect()
    gc.freeze()  # a full collection walks only what the trials allocate from here on
    gc.disable()
    return GcPolicy()


class LinuxOs:
    """The real OS calls (Linux; elsewhere the calls raise OSError and count as refused)."""

    def fifo_max_priority(self) -> int:
        return os.sched_get_priority_max(os.SCHED_FIFO)

    def set_fifo(self, priority: int) -> None:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(priority))

    def rlimit_rtprio(self) -> int:
        soft, _hard = resource.getrlimit(resource.RLIMIT_RTPRIO)
        return 99 if soft == resource.RLIM_INFINITY else int(soft)

    def set_nice(self, nice: int) -> None:
        os.setpriority(os.PRIO_PROCESS, 0, nice)

    def get_nice(self) -> int:
        return os.getpriority(os.PRIO_PROCESS, 0)

    def rlimit_nice(self) -> int:
        soft, _hard = resource.getrlimit(resource.RLIMIT_NICE)
        return 40 if soft == resource.RLIM_INFINITY else int(soft)

    def mlockall(self, flags: int) -> None:
        path = ctypes.util.find_library("c")
        libc = ctypes.CDLL(path, use_errno=True)
        if libc.mlockall(ctypes.c_int(flags)) != 0:
            code = ctypes.get_errno()
            raise OSError(code, os.strerror(code))

    def rlimit_memlock(self) -> int | None:
        soft, _hard = resource.getrlimit(resource.RLIMIT_MEMLOCK)
        return None if soft == resource.RLIM_INFINITY else int(soft)

    def mapped_bytes(self) -> int:
        return _status_kib("VmSize") * 1024

    def has_capability(self, bit: int) -> bool:
        try:
            with open("/proc/self/status", encoding="ascii") as f:
                for line in f:
                    if line.startswith("CapEff:"):
                        return bool(int(line.split()[1], 16) >> bit & 1)
        except (OSError, ValueError):
            pass
        return False

    def usable_cpus(self) -> frozenset[int]:
        try:
            return frozenset(os.sched_getaffinity(0))
        except (AttributeError, OSError):
            return frozenset(range(os.cpu_count() or 1))

    def set_affinity(self, cpus: frozenset[int]) -> None:
        os.sched_setaffinity(0, cpus)

    def python_path(self) -> str:
        return os.path.realpath(sys.executable)


def _status_kib(key: str) -> int:
    try:
        with open("/proc/self/status", encoding="ascii") as f:
            for line in f:
                if line.startswith(key + ":"):
                    return int(line.split()[1])
    except (OSError, ValueError, IndexError):
        pass
    return 0
