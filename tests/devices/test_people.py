"""Simulated people (devices/people): delay, noise, intermittency, imperfection, populations."""

from __future__ import annotations

import math
from collections import Counter
from dataclasses import dataclass, replace

import numpy as np
import pytest

from devices.people import (
    HEALTHY_NOMINAL,
    PATIENT_NOMINAL,
    PersonParams,
    SimulatedHuman,
    TargetLike,
    sample_cohort,
    sample_group,
    sample_person,
)
from devices.people.noise import MotorNoise
from devices.people.params import HEALTHY_RANGES, PATIENT_RANGES
from devices.people.submovement import (
    VelocityRamp,
    min_jerk_acceleration,
    min_jerk_position,
    min_jerk_velocity,
)

DT = 0.001


# --------------------------------------------------------------------------------------------------
# Test targets and the tiny plant


class SumOfSines:
    """A multi-sine like the game's (peak ≈ 0.15 m, 0.12–0.47 Hz, reversals of every size)."""

    def __init__(
        self,
        amps: tuple[float, ...] = (0.06, 0.04, 0.03, 0.02),
        freqs_hz: tuple[float, ...] = (0.12, 0.21, 0.33, 0.47),
        phases: tuple[float, ...] = (0.3, 1.7, 2.9, 4.4),
    ) -> None:
        self._terms = [
            (a, 2.0 * math.pi * f, p) for a, f, p in zip(amps, freqs_hz, phases, strict=True)
        ]

    def position(self, t_s: float) -> float:
        return sum(a * math.sin(w * t_s + p) for a, w, p in self._terms)

    def velocity(self, t_s: float) -> float:
        return sum(a * w * math.cos(w * t_s + p) for a, w, p in self._terms)


@dataclass(frozen=True)
class StepTarget:
    """At rest at 0, then at t0 either steps by `size_m` or starts moving at `speed_m_s`."""

    t0_s: float
    size_m: float = 0.0
    speed_m_s: float = 0.0

    def position(self, t_s: float) -> float:
        if t_s < self.t0_s:
            return 0.0
        return self.size_m + self.speed_m_s * (t_s - self.t0_s)

    def velocity(self, t_s: float) -> float:
        return self.speed_m_s if t_s >= self.t0_s else 0.0


@dataclass
class Run:
    human: SimulatedHuman
    t: np.ndarray
    x: np.ndarray
    force: np.ndarray
    target: np.ndarray


def simulate(
    params: PersonParams,
    seed: int,
    target: TargetLike,
    duration_s: float = 20.0,
    resistance_n: float = 10.0,
) -> Run:
    """Hand on a cart of mass hand + 0.5 kg, Coulomb resistance R·tanh(v/5 mm/s), box = hand."""
    human = SimulatedHuman(params, seed, target, DT)
    m = params.hand_mass_kg + 0.5
    x = target.position(0.0)
    v = 0.0
    n = round(duration_s / DT)
    ts, xs, fs = [0.0] * n, [0.0] * n, [0.0] * n
    for k in range(n):
        t = k * DT
        f = human.step(t, x, v, x)
        v += (f - resistance_n * math.tanh(v / 0.005)) / m * DT  # semi-implicit Euler
        x += v * DT
        ts[k], xs[k], fs[k] = t, x, f
    tt = np.array(ts)
    return Run(human, tt, np.array(xs), np.array(fs), np.array([target.position(t) for t in ts]))


def dragged_forces(
    params: PersonParams, seed: int, target: TargetLike
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Partners move the hand exactly along the target; returns (t, hand velocity, force)."""
    human = SimulatedHuman(params, seed, target, DT)
    n = 20_000
    t = np.arange(n) * DT
    v = np.array([target.velocity(tk) for tk in t])
    f = np.array(
        [
            human.step(tk, target.position(tk), vk, target.position(tk))
            for tk, vk in zip(t.tolist(), v.tolist(), strict=True)
        ]
    )
    return t, v, f


def opposing_runs_s(t: np.ndarray, v: np.ndarray, f: np.ndarray, min_force_n: float) -> list[float]:
    """Durations of stretches (after 2 s) where the force is ≥ min_force_n against the motion."""
    opp = (t >= 2.0) & (f * v < 0.0) & (np.abs(v) > 0.02) & (np.abs(f) > min_force_n)
    runs: list[float] = []
    count = 0
    for o in opp.tolist():
        if o:
            count += 1
        elif count:
            runs.append(count * DT)
            count = 0
    if count:
        runs.append(count * DT)
    return runs


def rate_per_s(run: Run, after_s: float = 2.0) -> float:
    onsets = [o for o in run.human.submovement_onsets_s if o >= after_s]
    return len(onsets) / (float(run.t[-1]) - after_s)


# --------------------------------------------------------------------------------------------------
# 1. Visuomotor delay


@pytest.mark.parametrize(
    "target",
    [StepTarget(0.5, size_m=0.05), StepTarget(0.5, speed_m_s=0.15)],
    ids=["step", "starts-moving"],
)
def test_first_onset_follows_the_visual_delay(target: StepTarget) -> None:
    onsets = []
    for delay in (0.12, 0.20):
        p = replace(HEALTHY_NOMINAL, visual_delay_s=delay)
        run = simulate(p, seed=3, target=target, duration_s=1.2)
        first = run.human.submovement_onsets_s[0]
        assert target.t0_s + delay - 1e-9 <= first <= target.t0_s + delay + p.refractory_s + DT
        onsets.append(first)
    if target.speed_m_s == 0.0:
        # The same seen step takes the same decision time: the onset moves by the delay change.
        assert onsets[1] - onsets[0] == pytest.approx(0.20 - 0.12, abs=2 * DT)
    else:
        # A moving target is extrapolated over the delay, so a longer delay makes a bigger
        # perceived error and a quicker decision; the onset still comes later.
        assert 0.5 * (0.20 - 0.12) < onsets[1] - onsets[0] <= 0.20 - 0.12 + 2 * DT


def test_person_sees_the_box_late() -> None:
    # Target still at 0, the box shown jumps to 5 cm at 0.3 s: the correction starts a delay later.
    p = HEALTHY_NOMINAL
    human = SimulatedHuman(p, 1, StepTarget(100.0), DT)
    for k in range(800):
        t = k * DT
        human.step(t, 0.0, 0.0, 0.05 if t >= 0.3 else 0.0)
    onset = human.submovement_onsets_s[0]
    assert 0.3 + p.visual_delay_s - 1e-9 <= onset <= 0.3 + p.visual_delay_s + p.refractory_s
    assert human.intent_m < -0.01  # it moves the hand to bring the box back toward the target


# --------------------------------------------------------------------------------------------------
# 2. Motor noise


@pytest.mark.parametrize("command_n", [0.0, 20.0])
def test_motor_noise_sd_follows_the_signal_dependent_law(command_n: float) -> None:
    noise = MotorNoise(0.01, 0.03, 0.035, DT, np.random.default_rng(5))
    z = np.array([noise.sample(command_n) for _ in range(200_000)])
    assert z.std() == pytest.approx(0.01 + 0.03 * command_n, rel=0.10)
    assert abs(z.mean()) < 0.1 * z.std()
    lag1 = float(np.corrcoef(z[:-1], z[1:])[0, 1])
    assert lag1 > 0.9  # low-passed like muscle force, not white
    # Spectrum: corner 1/(2π·35 ms) ≈ 4.5 Hz; white noise would put 80 % of its power above 100 Hz.
    power = np.abs(np.fft.rfft(z - z.mean())) ** 2
    freqs = np.fft.rfftfreq(z.size, DT)
    assert power[freqs < 10.0].sum() > 0.6 * power.sum()
    assert power[freqs > 100.0].sum() < 0.1 * power.sum()


# --------------------------------------------------------------------------------------------------
# 3.–4. Intermittency and imperfect tracking


@pytest.fixture(scope="module")
def tracking_runs() -> dict[str, list[Run]]:
    target = SumOfSines()
    return {
        "healthy": [simulate(HEALTHY_NOMINAL, s, target) for s in (1, 2)],
        "patient": [simulate(PATIENT_NOMINAL, s, target) for s in (1, 2)],
    }


def test_submovement_rate_healthy_about_two_per_second_patient_fewer(
    tracking_runs: dict[str, list[Run]],
) -> None:
    healthy = [rate_per_s(r) for r in tracking_runs["healthy"]]
    patient = [rate_per_s(r) for r in tracking_runs["patient"]]
    for rate in healthy:
        assert 1.0 <= rate <= 3.0
    assert np.mean(patient) < np.mean(healthy)
    # Intermittent, not continuous: consecutive onsets at least one refractory period apart.
    onsets = np.array(tracking_runs["healthy"][0].human.submovement_onsets_s)
    assert np.diff(onsets).min() >= 0.7 * HEALTHY_NOMINAL.refractory_s - 1e-9


def test_tracking_is_imperfect_but_bounded(tracking_runs: dict[str, list[Run]]) -> None:
    for run in tracking_runs["healthy"]:
        late = run.t >= 2.0
        err = run.x[late] - run.target[late]
        assert np.sqrt(np.mean(err**2)) > 0.002
        assert np.mean(np.abs(err)) < 0.03
    for run in tracking_runs["patient"]:
        late = run.t >= 2.0
        assert np.mean(np.abs(run.x[late] - run.target[late])) < 0.06


def test_hand_overshoots_target_reversals(tracking_runs: dict[str, list[Run]]) -> None:
    target = SumOfSines()
    for run in tracking_runs["healthy"]:
        v = np.array([target.velocity(t) for t in run.t])
        idx = np.nonzero(np.sign(v[1:]) != np.sign(v[:-1]))[0]
        overshoots = []
        for i in idx:
            t_r = run.t[i]
            if not 2.0 <= t_r <= 19.0:
                continue
            direction = np.sign(v[i - 1])
            window = (run.t >= t_r - 0.3) & (run.t <= t_r + 0.8)
            overshoots.append(np.max(direction * run.x[window]) - direction * run.target[i])
        assert len(overshoots) >= 5
        assert np.mean(overshoots) > 0.0


def test_load_adaptation_learns_the_resistance() -> None:
    target = SumOfSines()
    for resistance in (4.0, 20.0):
        run = simulate(HEALTHY_NOMINAL, 4, target, duration_s=8.0, resistance_n=resistance)
        assert run.human.load_feedforward_n == pytest.approx(resistance, rel=0.2)
    # A naive person starts with no feed-forward: it is learned, not given.
    assert SimulatedHuman(HEALTHY_NOMINAL, 4, target).load_feedforward_n == 0.0


def test_tremor_shows_at_its_frequency_with_its_amplitude() -> None:
    p = replace(PATIENT_NOMINAL, tremor_hz=4.0, tremor_amplitude_m=0.004)
    run = simulate(p, 2, StepTarget(100.0), duration_s=4.0, resistance_n=0.0)
    x = run.x[run.t >= 1.0]
    x = x - x.mean()
    freqs = np.fft.rfftfreq(x.size, DT)
    peak = freqs[np.argmax(np.abs(np.fft.rfft(x))[1:]) + 1]
    assert peak == pytest.approx(4.0, abs=0.5)
    amplitude = math.sqrt(2.0) * x.std()
    assert 0.5 * 0.004 < amplitude < 2.0 * 0.004
    still = simulate(PATIENT_NOMINAL, 2, StepTarget(100.0), duration_s=4.0, resistance_n=0.0)
    assert np.ptp(still.x) < 0.1 * np.ptp(run.x)


# --------------------------------------------------------------------------------------------------
# 5. Determinism


@pytest.mark.parametrize(
    "params",
    [
        HEALTHY_NOMINAL,
        replace(PATIENT_NOMINAL, tremor_hz=3.0, tremor_amplitude_m=0.003),
        HEALTHY_NOMINAL.with_strategy("oppose"),
    ],
    ids=["healthy", "patient-tremor", "oppose"],
)
def test_same_seed_same_forces_different_seed_different(params: PersonParams) -> None:
    target = SumOfSines()
    a = simulate(params, 11, target, duration_s=6.0)
    b = simulate(params, 11, target, duration_s=6.0)
    c = simulate(params, 12, target, duration_s=6.0)
    assert a.force.tolist() == b.force.tolist()  # bit-identical
    assert a.human.submovement_onsets_s == b.human.submovement_onsets_s
    assert a.force.tolist() != c.force.tolist()


# --------------------------------------------------------------------------------------------------
# 6. Populations and strategies


def test_cohort_is_deterministic_by_seed() -> None:
    cohort = sample_cohort(42)
    assert len(cohort) == 10 and all(len(g) == 3 for g in cohort)
    assert cohort == sample_cohort(42)
    assert cohort != sample_cohort(43)
    assert cohort[0] == sample_group(42)
    assert sample_cohort(42, kind="patient") == sample_cohort(42, kind="patient")


def test_patients_are_weaker_slower_noisier() -> None:
    healthy = [p for g in sample_cohort(1, 100) for p in g]
    patients = [p for g in sample_cohort(1, 100, kind="patient") for p in g]

    def mean(people: list[PersonParams], field: str) -> float:
        return float(np.mean([getattr(p, field) for p in people]))

    ratio = mean(patients, "max_force_n") / mean(healthy, "max_force_n")
    assert 0.35 < ratio < 0.65
    assert mean(patients, "visual_delay_s") > mean(healthy, "visual_delay_s") + 0.03
    assert mean(patients, "noise_frac") > 1.5 * mean(healthy, "noise_frac")
    assert mean(patients, "refractory_s") > mean(healthy, "refractory_s")
    assert all(p.tremor_hz == 0.0 for p in healthy)
    assert any(2.5 <= p.tremor_hz <= 5.0 for p in patients)
    # Draws stay inside the literature ranges of params.py.
    for people, ranges in ((healthy, HEALTHY_RANGES), (patients, PATIENT_RANGES)):
        for name, r in ranges.items():
            if name == "max_force_n" and people is patients:
                continue  # a ratio there
            values = [getattr(p, name) for p in people]
            assert r.low <= min(values) and max(values) <= r.high


def test_strategies_all_occur_mostly_assist_weakest_patient_follows() -> None:
    for kind in ("healthy", "patient"):
        groups = sample_cohort(9, 200, kind=kind)
        counts = Counter(p.strategy for g in groups for p in g)
        assert set(counts) == {"assist", "follow", "oppose"}
        assert counts["assist"] > 0.5 * sum(counts.values())
    patient_groups = sample_cohort(9, 200, kind="patient")
    with_follower = [g for g in patient_groups if any(p.strategy == "follow" for p in g)]
    weakest_follows = [
        min(g, key=lambda p: p.max_force_n).strategy == "follow" for g in with_follower
    ]
    assert np.mean(weakest_follows) > 0.8


def test_sample_person_strategy_and_validation() -> None:
    rng = np.random.default_rng(0)
    assert sample_person("healthy", rng).strategy == "assist"
    assert sample_person("patient", rng, "follow").strategy == "follow"
    with pytest.raises(ValueError):
        sample_person("robot", rng)
    with pytest.raises(ValueError):
        PersonParams(strategy="lead")
    with pytest.raises(ValueError):
        PersonParams(max_force_n=-1.0)


def test_oppose_person_pushes_against_the_motion_in_bursts() -> None:
    target = SumOfSines()
    opposer = HEALTHY_NOMINAL.with_strategy("oppose")
    oppose = opposing_runs_s(*dragged_forces(opposer, 1, target), min_force_n=5.0)
    assist = opposing_runs_s(*dragged_forces(HEALTHY_NOMINAL, 1, target), min_force_n=5.0)
    assert max(oppose) >= 0.2
    long_oppose = sum(r for r in oppose if r >= 0.2)
    long_assist = sum(r for r in assist if r >= 0.2)
    assert long_assist < 0.5 * long_oppose


def test_follower_lets_partners_lead() -> None:
    target = SumOfSines()
    _, _, f_assist = dragged_forces(HEALTHY_NOMINAL, 2, target)
    _, _, f_follow = dragged_forces(HEALTHY_NOMINAL.with_strategy("follow"), 2, target)
    assert np.mean(np.abs(f_follow)) < 0.7 * np.mean(np.abs(f_assist))


# --------------------------------------------------------------------------------------------------
# 7. Force saturation


@pytest.mark.parametrize(
    "params",
    [
        replace(HEALTHY_NOMINAL, max_force_n=6.0),
        replace(PATIENT_NOMINAL, max_force_n=5.0, tremor_hz=4.0, tremor_amplitude_m=0.008),
        replace(HEALTHY_NOMINAL, max_force_n=8.0, strategy="oppose"),
    ],
    ids=["weak-healthy", "weak-patient-tremor", "weak-oppose"],
)
def test_force_never_exceeds_max(params: PersonParams) -> None:
    run = simulate(params, 5, SumOfSines(), duration_s=8.0, resistance_n=10.0)
    assert np.max(np.abs(run.force)) <= params.max_force_n
    assert np.max(np.abs(run.force)) == params.max_force_n  # the limit was reached, and held


# --------------------------------------------------------------------------------------------------
# Building blocks


def test_min_jerk_profiles_are_consistent() -> None:
    s = np.linspace(0.0, 1.0, 2001)
    pos = np.array([min_jerk_position(x) for x in s])
    vel = np.array([min_jerk_velocity(x) for x in s])
    acc = np.array([min_jerk_acceleration(x) for x in s])
    assert pos[0] == 0.0 and pos[-1] == 1.0 and min_jerk_position(0.5) == pytest.approx(0.5)
    inner = slice(1, -1)  # np.gradient is one-sided at the ends
    assert np.max(np.abs(np.gradient(pos, s) - vel)[inner]) < 1e-4
    assert np.max(np.abs(np.gradient(vel, s) - acc)[inner]) < 1e-4
    assert max(vel) == pytest.approx(1.875, rel=1e-6)


def test_velocity_ramp_is_smooth_and_reaches_its_velocity() -> None:
    ramp = VelocityRamp()
    ramp.reset(0.0, 0.0)
    ramp.change(0.0, 0.4, 0.2)
    xs, vs = [], []
    for k in range(1000):
        ramp.evaluate(k * DT)
        xs.append(ramp.x)
        vs.append(ramp.v)
    assert vs[-1] == pytest.approx(0.2)
    assert np.max(np.abs(np.gradient(np.array(xs), DT) - np.array(vs))) < 1e-4
    ramp.change(0.5, 0.3, -0.1)  # a change from mid-flight keeps position and velocity continuous
    ramp.evaluate(0.5)
    assert ramp.x == pytest.approx(xs[500]) and ramp.v == pytest.approx(0.2)
