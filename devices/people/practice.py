"""Practice across trials: the exponential law of practice on a person's parameters (opt-in).

Our simulated people do not learn within a trial or across trials. A study that compares a
baseline phase with a later training phase of the *same* people (the paper's Fig. 5, patients)
needs a model of how a person changes with practice; this module is that model, and nothing
uses it unless a benchmark asks (``haptinet bench clinical --practice on``).

The law. Performance approaches an asymptote exponentially with the amount of practice,
E(N) = A + B·e^(−N/τ) (Heathcote, Brown & Mewhort 2000, *Psychon. Bull. Rev.* 7:185 — the
exponential fits individual learning curves better than the power law of Newell & Rosenbloom
1981, which describes averages). Stroke patients' error in a continuous tracking task follows an
exponential learning curve too, at a slower rate than healthy adults (Hayward, Neva, Mang et al.
2017, *Neurorehabil. Neural Repair* 31:125). Here the law acts on named :class:`PersonParams`
fields rather than on a score: after N completed trials,

    p(N) = p∞ + (p(0) − p∞)·e^(−N/τ),     p∞ = p(0) + φ·(h − p(0)),

where h is the field's value in the healthy nominal adult (:data:`HEALTHY_NOMINAL`): practice
closes a fraction φ of the gap between this person and an unimpaired adult, never more, and a
field already at or better than h does not change (p∞ = p(0)). The fields (:data:`PRACTISED`):

- ``decision_time_s`` (lower is better): faster triggering of corrections — practice shortens
  reaction/decision time (the classic power/exponential law data are response times;
  Newell & Rosenbloom 1981).
- ``amplitude_gain_sd`` (lower is better): less variable sub-movement amplitude — practice
  reduces movement variability (skill learning as a shift of the speed–accuracy trade-off;
  Reis et al. 2009, Kitago & Krakauer 2013).
- ``pursuit_gain`` (higher is better): more of the target's motion carried between corrections,
  i.e. a better internal prediction of the target (practice smooths and blends sub-movements
  in stroke recovery; Rohrer et al. 2002).

The constants τ and φ are estimates, not fitted to anything: no study gives them for this task
and these fields. They were fixed before the clinical benchmark was run and are not tuned to
the paper's numbers. τ = 5 trials: most of the within-session gain comes in the first ~10
trials (two time constants), as in the exponential fits of Hayward et al. 2017 over a session.
φ = 0.3: a single session removes a minority of the impairment (Kitago & Krakauer 2013: in the
chronic phase practice improves skill but the neural damage bounds how much impairment falls).

What the law does NOT depend on: the condition (solo, visual, haptic) or partners. It counts
trials only, so two people with the same parameters and the same number of trials reach the
same parameters whatever they trained in — any group difference a study finds comes from what
the trials themselves do, not from this module.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace
from typing import Any, Final

from devices.people.params import HEALTHY_NOMINAL, PersonParams

#: Direction of improvement per field: −1 lower is better, +1 higher is better.
BETTER: Final[dict[str, int]] = {
    "decision_time_s": -1,
    "amplitude_gain_sd": -1,
    "pursuit_gain": +1,
    "dead_zone_m": -1,
    "refractory_s": -1,
    "noise_frac": -1,
}


@dataclass(frozen=True)
class PracticeLaw:
    """Exponential law of practice on named fields (see the module docstring for sources)."""

    #: Time constant in completed trials (estimate).
    tau_trials: float = 5.0
    #: Fraction of the gap to the healthy nominal adult practice can close (estimate).
    learnable_fraction: float = 0.3
    #: The fields practice moves, each toward its healthy nominal value.
    fields: tuple[str, ...] = ("decision_time_s", "amplitude_gain_sd", "pursuit_gain")

    def __post_init__(self) -> None:
        if not self.tau_trials > 0.0:
            raise ValueError(f"tau_trials must be > 0, got {self.tau_trials}")
        if not 0.0 <= self.learnable_fraction <= 1.0:
            raise ValueError(f"learnable_fraction must be in [0, 1], got {self.learnable_fraction}")
        for name in self.fields:
            if name not in BETTER:
                raise ValueError(
                    f"no practice direction for field {name!r}; known: {sorted(BETTER)}"
                )

    def asymptote(self, person: PersonParams, name: str) -> float:
        """p∞ of one field: φ of the way from the person's value to the healthy nominal, or the
        person's own value when it is already at least as good."""
        start = float(getattr(person, name))
        healthy = float(getattr(HEALTHY_NOMINAL, name))
        gap = healthy - start
        if gap * BETTER[name] <= 0.0:
            return start
        return start + self.learnable_fraction * gap

    def value(self, person: PersonParams, name: str, trials_done: int) -> float:
        """The field after ``trials_done`` completed trials."""
        if trials_done < 0:
            raise ValueError(f"trials_done must be ≥ 0, got {trials_done}")
        start = float(getattr(person, name))
        end = self.asymptote(person, name)
        return end + (start - end) * math.exp(-trials_done / self.tau_trials)

    def after(self, person: PersonParams, trials_done: int) -> PersonParams:
        """``person`` after ``trials_done`` completed trials (the same object for 0 trials)."""
        if trials_done == 0:
            return person
        changes: dict[str, Any] = {
            name: self.value(person, name, trials_done) for name in self.fields
        }
        return replace(person, **changes)


#: The law the clinical benchmark uses with ``--practice on``.
DEFAULT_LAW: Final = PracticeLaw()
#: The fields the default law moves.
PRACTISED: Final = DEFAULT_LAW.fields


def practised(person: PersonParams, trials_done: int, law: PracticeLaw | None) -> PersonParams:
    """``person`` after ``trials_done`` trials under ``law``; ``law=None`` (practice off) returns
    ``person`` itself, so a trial is exactly what it was without this module."""
    if law is None:
        return person
    return law.after(person, trials_done)
