"""Predictors by name, as the CLI and room settings spell them."""

from __future__ import annotations

from collections.abc import Callable

from predictors.base import Channel, MotionPredictor
from predictors.cvmp import ConstantVelocityPredictor
from predictors.nmp import NoPredictor

PREDICTORS: dict[str, Callable[[Channel], MotionPredictor]] = {
    "nmp": NoPredictor,
    "cvmp": ConstantVelocityPredictor,
}


def make_predictor(name: str, channel: Channel) -> MotionPredictor:
    try:
        factory = PREDICTORS[name.strip().lower()]
    except KeyError:
        known = ", ".join(sorted(PREDICTORS))
        raise ValueError(f"unknown predictor {name!r}; choose one of: {known}") from None
    return factory(channel)
