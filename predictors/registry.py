"""Predictors by name, as the CLI and room settings spell them."""

from __future__ import annotations

from functools import lru_cache
from pathlib import Path

from predictors.base import Channel, MotionPredictor
from predictors.cvmp import ConstantVelocityPredictor
from predictors.ilmp import GuardParams, ILMPOptions, ILMPredictor, TargetWindow
from predictors.model_file import ModelBundle, load_model
from predictors.nmp import NoPredictor

PREDICTORS = ("nmp", "cvmp", "ilmp")
#: The shipped model, trained by ``make model`` (see ``predictors/models/README.md``).
DEFAULT_MODEL = Path(__file__).resolve().parent / "models" / "ilmp_default.npz"


@lru_cache(maxsize=8)
def _cached(path: str) -> ModelBundle:
    return load_model(Path(path))


def load_bundle(path: Path | str | None = None) -> ModelBundle:
    """The ILMP model at ``path`` (default: the shipped one), loaded once per process."""
    return _cached(str(Path(path) if path is not None else DEFAULT_MODEL))


def check_predictor(name: str) -> str:
    key = name.strip().lower()
    if key not in PREDICTORS:
        raise ValueError(f"unknown predictor {name!r}; choose one of: {', '.join(PREDICTORS)}")
    return key


def make_predictor(
    name: str,
    channel: Channel,
    *,
    target: TargetWindow | None = None,
    model: ModelBundle | None = None,
    ilmp_options: ILMPOptions | None = None,
) -> MotionPredictor:
    """A predictor by name; ``ilmp_options``: the ILMP's ablation switches (None: as shipped)."""
    key = check_predictor(name)
    if key == "nmp":
        return NoPredictor(channel)
    if key == "cvmp":
        return ConstantVelocityPredictor(channel)
    if target is None:
        raise ValueError("the ILMP needs the target trajectory (it predicts from it)")
    bundle = model or load_bundle()
    guard = GuardParams.from_json(bundle.guard) if bundle.guard else GuardParams()
    options = ilmp_options or ILMPOptions()
    return ILMPredictor(
        channel,
        bundle.channel(channel.value),
        target,
        guard,
        velocity_lag_s=options.velocity_lag_s,
        guard_enabled=options.guard,
        bridge_gap_s=options.bridge_gap_s,
    )
