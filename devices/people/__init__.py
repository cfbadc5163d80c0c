"""Simulated people holding the robot handle: parameters, populations, model (docs/design.md §4)."""

from __future__ import annotations

from devices.people.human import SimulatedHuman, TargetLike
from devices.people.params import HEALTHY_NOMINAL, PATIENT_NOMINAL, PersonParams
from devices.people.population import sample_cohort, sample_group, sample_person

__all__ = [
    "HEALTHY_NOMINAL",
    "PATIENT_NOMINAL",
    "PersonParams",
    "SimulatedHuman",
    "TargetLike",
    "sample_cohort",
    "sample_group",
    "sample_person",
]
