"""Every odometer (learned VO, ensembles, oracle, dead reckoning, GICP, keyframe, walls), the VO models
and the egomotion dataset format.

Names are imported lazily, so that the dataset format and the odometers without a network do
not pay for importing torch. Collecting datasets and training odometers are pipelines
(:mod:`sb3_egonav.pipelines`); evaluating odometers is in :mod:`sb3_egonav.evaluation.odometry`.
"""

from __future__ import annotations

import importlib
from typing import Any

from sb3_egonav._deprecated import moved_name

_EXPORTS = {
    "PaperVO": "models",
    "ResNetVO": "models",
    "GeometricInputVO": "models",
    "EnsembleVO": "models",
    "ensemble_odometers": "ensemble",
    "NominalWarp": "warp",
    "build_model": "models",
    "default_model_config": "models",
    "flip_batch": "models",
    "EgomotionDataset": "dataset",
    "SPLITS": "dataset",
    "BaseOdometer": "base",
    "Odometer": "odometer",
    "OracleOdometer": "base",
    "DeadReckoningOdometer": "base",
    "KeyframeOdometer": "keyframe",
    "ManhattanOdometer": "manhattan",
    "GeometricOdometer": "geometric",
    "resolve_odometer": "spec",
    "nominal_motion": "spec",
    "PAIR_KINDS": "dataset",
}

__all__ = sorted(_EXPORTS)

_MOVED = {
    "collect_egomotion": "sb3_egonav.pipelines.collect",
    "collect_splits": "sb3_egonav.pipelines.collect",
    "train_odometer": "sb3_egonav.pipelines.train_odometer",
    "evaluate_odometer": "sb3_egonav.evaluation.odometry",
    "odometry_drift": "sb3_egonav.evaluation.odometry",
}


def __getattr__(name: str) -> Any:
    """Import an exported name from its submodule on first use."""
    if name in _EXPORTS:
        module = importlib.import_module(f"sb3_egonav.odometry.{_EXPORTS[name]}")
        return getattr(module, name)
    if name in _MOVED:
        return moved_name(__name__, name, _MOVED[name])
    raise AttributeError(f"module 'sb3_egonav.odometry' has no attribute {name!r}")


def __dir__() -> list[str]:
    """Module attributes including the lazy exports."""
    return sorted(set(globals()) | set(__all__))
