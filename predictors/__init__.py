"""Delay compensation: estimate a remote state at "now" from delayed received states (DESIGN §5)."""

from predictors.base import Channel, MotionPredictor
from predictors.registry import PREDICTORS, check_predictor, make_predictor

__all__ = ["PREDICTORS", "Channel", "MotionPredictor", "check_predictor", "make_predictor"]
