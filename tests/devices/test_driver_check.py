"""``check_driver``: the simulated driver passes; a fake with each defect fails that check."""

from __future__ import annotations

import itertools
from dataclasses import dataclass
from pathlib import Path

import pytest

from devices.agent.device_spec import DeviceSpec
from devices.agent.sim_driver import SimDriver
from devices.agent.trial_setup import TrialSetup
from devices.driver_check import DriverCheckError, check_driver, driver_problems
from devices.interface import DeviceLimits, DeviceReading, HapticDevice

_draws = itertools.count()


@dataclass
class Defects:
    nondeterministic: bool = False
    starts_disabled: bool = False
    no_clip: bool = False
    no_end_stop: bool = False
    renders_when_disabled: bool = False
    re_enables_on_hold: bool = False
    hold_keeps_force: bool = False
    shutdown_leaves_enabled: bool = False


class FakeDevice:
    """A point mass on a rail with ideal end stops, and the defects it is given."""

    def __init__(self, defects: Defects, x0_m: float, dt_s: float = 0.001) -> None:
        self.defects = defects
        self._limits = DeviceLimits()
        self.x, self.v, self.t, self.f = x0_m, 0.0, 0.0, 0.0
        self.dt_s = dt_s
        self._enabled = not defects.starts_disabled
        # A defective device whose friction differs on every build (an unseeded random draw).
        self.damping = 2.0 + (0.1 * next(_draws) if defects.nondeterministic else 0.0)

    @property
    def limits(self) -> DeviceLimits:
        return self._limits

    @property
    def enabled(self) -> bool:
        return self._enabled

    def read(self) -> DeviceReading:
        return DeviceReading(self.t, self.x, self.v, 0.0)

    def command_force(self, force_n: float) -> None:
        if self._enabled or self.defects.renders_when_disabled:
            self.f = force_n

    def enable(self) -> None:
        self._enabled = True

    def disable(self) -> None:
        self._enabled = False
        if not self.defects.renders_when_disabled:
            self.f = 0.0

    def physics_step(self) -> None:
        fmax = self._limits.max_force_n
        f = self.f if self.defects.no_clip else max(-fmax, min(fmax, self.f))
        self.v += (f - self.damping * self.v) / 1.5 * self.dt_s
        self.x += self.v * self.dt_s
        lim = self._limits.travel_half_m
        if not self.defects.no_end_stop and abs(self.x) > lim:
            self.x = lim if self.x > 0 else -lim
            self.v = 0.0
        self.t += self.dt_s


class FakeDriver:
    def __init__(self, defects: Defects | None = None) -> None:
        self.defects = defects or Defects()
        self.device: FakeDevice | None = None

    def prepare(self, setup: TrialSetup) -> HapticDevice:
        self.device = FakeDevice(self.defects, setup.x0_m)
        return self.device

    def advance(self, t_game_s: float, box_x_m: float) -> None:
        if self.device is not None:
            self.device.physics_step()

    def hold(self) -> None:
        dev = self.device
        if dev is None:
            return
        if self.defects.re_enables_on_hold:
            dev.enable()
        if not self.defects.hold_keeps_force:
            dev.command_force(0.0)

    def shutdown(self) -> None:
        if self.device is not None and not self.defects.shutdown_leaves_enabled:
            self.device.disable()


@pytest.mark.parametrize(
    "spec",
    [DeviceSpec(), DeviceSpec(seed=9, member=2, group=3, population="patient")],
    ids=["healthy", "patient"],
)
def test_the_simulated_driver_passes_every_check(spec: DeviceSpec) -> None:
    assert driver_problems(SimDriver(spec)) == []
    check_driver(SimDriver(spec))


def test_a_sound_fake_driver_passes_so_the_checks_are_not_fitted_to_the_simulation() -> None:
    assert driver_problems(FakeDriver()) == []


@pytest.mark.parametrize(
    ("defect", "check"),
    [
        ("nondeterministic", "reset determinism"),
        ("starts_disabled", "armed"),
        ("no_clip", "force limit"),
        ("no_end_stop", "travel"),
        ("renders_when_disabled", "disabled means zero force"),
        ("re_enables_on_hold", "STOP"),
        ("hold_keeps_force", "STOP: hold()"),
        ("shutdown_leaves_enabled", "STOP: shutdown()"),
    ],
)
def test_each_defect_fails_its_own_check(defect: str, check: str) -> None:
    driver = FakeDriver(Defects(**{defect: True}))
    problems = driver_problems(driver)
    assert any(p.startswith(check) for p in problems), problems
    with pytest.raises(DriverCheckError) as err:
        check_driver(FakeDriver(Defects(**{defect: True})))
    assert any(p.startswith(check) for p in err.value.problems)


def _imports(module: str) -> set[str]:
    import ast
    import importlib.util

    spec = importlib.util.find_spec(module)
    assert spec is not None and spec.origin is not None
    tree = ast.parse(Path(spec.origin).read_text(encoding="utf-8"))
    found: set[str] = set()
    for node in ast.walk(tree):  # lazy imports inside functions count too
        if isinstance(node, ast.Import):
            found.update(a.name for a in node.names)
        elif isinstance(node, ast.ImportFrom) and node.module:
            found.add(node.module)
    return found


def test_drivers_do_not_import_the_driver_interface_back() -> None:
    # driver.make_driver imports the simulated driver; the driver imports only the leaf module.
    assert "devices.agent.sim_driver" in _imports("devices.agent.driver")
    for leaf in ("devices.agent.sim_driver", "devices.agent.trial_setup"):
        assert "devices.agent.driver" not in _imports(leaf), leaf
