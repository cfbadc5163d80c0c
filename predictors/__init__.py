"""Delay compensation: a remote state at "now" from delayed received states (docs/design.md §5)."""

from predictors.base import Channel, MotionPredictor
from predictors.registry import PREDICTORS, check_predictor, make_predictor

__all__ = ["PREDICTORS", "Channel", "MotionPredictor", "check_predictor", "make_predictor"]
