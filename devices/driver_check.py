"""Does a device driver honour what the 1 kHz loop relies on? :func:`check_driver`.

In the spirit of Gymnasium's ``env_checker``: a driver (:class:`~devices.agent.driver.
DeviceDriver`) is run through short scripted trials, with commands sent straight to its device
(no safety layer in between), and each promise is judged from the device's own readings:

* **reset determinism** — the same trial prepared twice gives the same readings under the same
  commands (every other check compares two runs, so it rests on this one);
* **armed** — :meth:`prepare` returns the device enabled;
* **force limit** — a command beyond ``limits.max_force_n`` renders as the limit: readings under
  2× and 20× the limit are the same;
* **travel** — under full force both ways the handle stays within ``limits.travel_half_m`` plus
  the give of an end stop;
* **disabled means zero force** — a disabled device under ± full-force commands reads as one
  commanded zero;
* **STOP** — disabling mid-trial (what STOP does) keeps the device disabled through later
  commands, :meth:`hold` and ticks, and renders nothing; :meth:`hold` renders zero force;
  :meth:`shutdown` leaves the device disabled.

A simulated driver is judged exactly (its readings are repeatable); a real robot's driver runs
the same script on the bench, where "the same readings" needs its own tolerance — not yet done.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Final

from devices.agent.driver import DeviceDriver
from devices.agent.trial_setup import TrialSetup
from devices.interface import DeviceReading, HapticDevice
from game.conditions import Condition
from game.params import T_LOC_S
from game.seeds import SeedLayout
from game.trial_plan import TrialPlan

#: How far past ``travel_half_m`` a handle may read while pressed into its end stop at full
#: force: an end stop is stiff, not rigid (the simulated robot's gives ~16 mm on a full-force
#: impact); further means the carriage is running off its travel.
END_STOP_GIVE_M: Final = 0.025
#: Ticks per scripted run, and per half of the travel run (long enough to reach both stops).
TICKS: Final = 400
TRAVEL_TICKS: Final = 1000

Command = Callable[[int], float | None]
Event = Callable[[HapticDevice], None]


class DriverCheckError(AssertionError):
    """The driver broke promises the loop relies on; ``problems`` names each one."""

    def __init__(self, problems: list[str]) -> None:
        super().__init__("the driver fails its checks:\n- " + "\n- ".join(problems))
        self.problems = problems


def check_setup(trial: int = 1, seconds: float = 5.0) -> TrialSetup:
    """The trial the checks prepare: one user on the game's target, handle on the target."""
    plan = TrialPlan(
        condition=Condition.SOLO,
        users=1,
        resistance_n=10.0,
        predictor="cvmp",
        seconds=seconds,
        trajectory="multisine",
        seeds=SeedLayout.terminal_view(trial),
    )
    target = plan.target()
    return TrialSetup(trial, 0, target.position(0.0), plan, target)


def _run(
    driver: DeviceDriver,
    setup: TrialSetup,
    ticks: int,
    command: Command,
    events: dict[int, Event] | None = None,
) -> tuple[list[DeviceReading], HapticDevice]:
    """Prepare the trial, then each tick: events, command (None: none sent), advance, read."""
    device = driver.prepare(setup)
    target = setup.target
    readings: list[DeviceReading] = []
    for k in range(ticks):
        if events and k in events:
            events[k](device)
        f = command(k)
        if f is not None:
            device.command_force(f)
        t = k * T_LOC_S
        driver.advance(t, target.position(t))
        readings.append(device.read())
    return readings, device


def driver_problems(driver: DeviceDriver, end_stop_give_m: float = END_STOP_GIVE_M) -> list[str]:
    """Every promise ``driver`` breaks, in words an operator can act on (empty: it passes)."""
    problems: list[str] = []
    setup = check_setup()
    probe = driver.prepare(setup)
    limits = probe.limits
    fmax = limits.max_force_n

    def wave(amplitude: float) -> Command:
        return lambda k: amplitude if (k // 50) % 2 == 0 else -amplitude

    a, _ = _run(driver, setup, TICKS, wave(0.5 * fmax))
    b, _ = _run(driver, setup, TICKS, wave(0.5 * fmax))
    if a != b:
        k = next(i for i, (x, y) in enumerate(zip(a, b, strict=True)) if x != y)
        problems.append(
            f"reset determinism: the same trial prepared twice reads differently from tick {k}"
        )

    if not driver.prepare(setup).enabled:
        problems.append("armed: prepare() returned a disabled device")

    over2, _ = _run(driver, setup, TICKS, wave(2.0 * fmax))
    over20, _ = _run(driver, setup, TICKS, wave(20.0 * fmax))
    if over2 != over20:
        problems.append(
            f"force limit: commands beyond {fmax:g} N are not clipped to it "
            "(2x and 20x the limit move the handle differently)"
        )

    push, _ = _run(driver, setup, 2 * TRAVEL_TICKS, lambda k: fmax if k < TRAVEL_TICKS else -fmax)
    reach = max(abs(r.position_m) for r in push)
    if reach > limits.travel_half_m + end_stop_give_m:
        problems.append(
            f"travel: the handle read {reach:.3f} m from centre under full force; the travel is "
            f"±{limits.travel_half_m:g} m (+{end_stop_give_m * 1e3:g} mm end-stop give)"
        )

    def disable(dev: HapticDevice) -> None:
        dev.disable()

    off_pushed, dev = _run(driver, setup, TICKS, wave(fmax), {0: disable})
    off_zero, _ = _run(driver, setup, TICKS, lambda _k: 0.0, {0: disable})
    if dev.enabled:
        problems.append("disabled means zero force: disable() left the device enabled")
    if off_pushed != off_zero:
        problems.append(
            "disabled means zero force: a disabled device moved differently under commands"
        )

    # A moderate push for 20 ms (the handle still moving, well inside its travel), then STOP;
    # after it, full-force commands the other way, and hold(): none may move the handle.
    push_n, stop_at = 0.25 * fmax, 20
    stopped, dev = _run(
        driver,
        setup,
        TICKS,
        lambda k: push_n if k < stop_at else (-fmax if k % 7 else None),
        {stop_at: disable, stop_at + 10: lambda _d: driver.hold()},
    )
    still, _ = _run(
        driver, setup, TICKS, lambda k: push_n if k < stop_at else None, {stop_at: disable}
    )
    if dev.enabled:
        problems.append("STOP: the device was enabled again after disable() (commands, hold())")
    if stopped != still:
        problems.append("STOP: a stopped device still rendered the commands sent after it")

    held, _ = _run(
        driver,
        setup,
        TICKS,
        lambda k: push_n if k < stop_at else None,
        {stop_at: lambda _d: driver.hold()},
    )
    zeroed, _ = _run(driver, setup, TICKS, lambda k: push_n if k < stop_at else 0.0)
    if held != zeroed:
        problems.append("STOP: hold() did not render zero force")

    dev = driver.prepare(setup)
    driver.shutdown()
    if dev.enabled:
        problems.append("STOP: shutdown() left the device enabled")
    return problems


def check_driver(driver: DeviceDriver, end_stop_give_m: float = END_STOP_GIVE_M) -> None:
    """Raise :class:`DriverCheckError` naming every promise ``driver`` breaks."""
    problems = driver_problems(driver, end_stop_give_m)
    if problems:
        raise DriverCheckError(problems)
