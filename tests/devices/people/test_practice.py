"""The law of practice: off changes nothing; on, the named fields follow the exponential law."""

from __future__ import annotations

import itertools
import math
from dataclasses import fields, replace

import pytest

from devices.headless import TrialConfig, run_trial
from devices.people.params import PATIENT_NOMINAL
from devices.people.population import sample_group
from devices.people.practice import DEFAULT_LAW, PracticeLaw, practised
from game.conditions import Condition


def _solo(person: object, seed: int = 11) -> dict[str, object]:
    cfg = TrialConfig(
        condition=Condition.SOLO,
        users=1,
        resistance_n=4.0,
        seconds=2.5,
        seed=seed,
        trajectory_seed=3,
        people=(person,),  # type: ignore[arg-type]
    )
    m = run_trial(cfg).metrics
    return {k: m[k] for k in ("score", "tracking_mae_cm", "applied_force_n", "caught")}


def test_off_is_todays_person_and_todays_trial() -> None:
    person = sample_group(7, size=1, kind="patient")[0]
    for k in (0, 1, 5, 40):
        assert practised(person, k, None) is person
    # A trial with practice off is the trial without the practice module at all.
    assert _solo(practised(person, 9, None)) == _solo(person)


def test_zero_trials_done_is_the_same_person_even_when_on() -> None:
    person = sample_group(8, size=1, kind="patient")[0]
    assert practised(person, 0, DEFAULT_LAW) is person


def test_on_follows_the_exponential_law_by_hand() -> None:
    # Default law: tau = 5 trials, phi = 0.3, toward the healthy nominal adult
    # (decision 0.3 s, amplitude-gain SD 0.12, pursuit gain 0.8).
    person = replace(PATIENT_NOMINAL, decision_time_s=0.6, pursuit_gain=0.5, amplitude_gain_sd=0.10)
    after5 = practised(person, 5, DEFAULT_LAW)
    # decision: p_inf = 0.6 + 0.3 (0.3 - 0.6) = 0.51; p(5) = 0.51 + 0.09 e^-1 = 0.543109...
    assert after5.decision_time_s == pytest.approx(0.51 + 0.09 * 0.36787944117, abs=1e-9)
    # pursuit: p_inf = 0.5 + 0.3 (0.8 - 0.5) = 0.59; p(5) = 0.59 - 0.09 e^-1 = 0.5568909...
    assert after5.pursuit_gain == pytest.approx(0.556890850, abs=1e-8)
    # amplitude-gain SD 0.10 is already better than the healthy 0.12: it does not change.
    assert after5.amplitude_gain_sd == 0.10
    after10 = practised(person, 10, DEFAULT_LAW)
    assert after10.pursuit_gain == pytest.approx(0.59 - 0.09 * math.exp(-2.0), abs=1e-12)
    # Far out it approaches, but never passes, the asymptote.
    late = practised(person, 1000, DEFAULT_LAW)
    assert late.decision_time_s == pytest.approx(0.51, abs=1e-12)
    assert late.decision_time_s > 0.51 - 1e-15
    # Only the named fields move.
    for f in fields(person):
        if f.name not in DEFAULT_LAW.fields:
            assert getattr(after10, f.name) == getattr(person, f.name), f.name


def test_monotone_in_trials() -> None:
    person = sample_group(9, size=1, kind="patient")[0]
    dts = [practised(person, k, DEFAULT_LAW).decision_time_s for k in range(12)]
    assert all(b < a for a, b in itertools.pairwise(dts))
    gains = [practised(person, k, DEFAULT_LAW).pursuit_gain for k in range(12)]
    assert all(b > a for a, b in itertools.pairwise(gains))


def test_bad_law_is_refused() -> None:
    with pytest.raises(ValueError):
        PracticeLaw(tau_trials=0.0)
    with pytest.raises(ValueError):
        PracticeLaw(learnable_fraction=1.5)
    with pytest.raises(ValueError):
        PracticeLaw(fields=("max_force_n",))
    with pytest.raises(ValueError):
        DEFAULT_LAW.value(PATIENT_NOMINAL, "decision_time_s", -1)
