"""Visual odometry: VO models, egomotion datasets, training, evaluation and the Odometer.

Names are imported lazily, so that ``sb3_egonav.odometry.collect`` (and its worker processes)
and the dataset format do not pay for importing torch.
"""

from __future__ import annotations

import importlib
from typing import Any

_EXPORTS = {
    "PaperVO": "models",
    "ResNetVO": "models",
    "GeometricInputVO": "models",
    "NominalWarp": "warp",
    "build_model": "models",
    "default_model_config": "models",
    "flip_batch": "models",
    "EgomotionDataset": "dataset",
    "make_synthetic_dataset": "dataset",
    "SPLITS": "dataset",
    "collect_egomotion": "collect",
    "collect_splits": "collect",
    "train_odometer": "train",
    "evaluate_odometer": "evaluate",
    "odometry_drift": "evaluate",
    "BaseOdometer": "odometer",
    "Odometer": "odometer",
    "OracleOdometer": "odometer",
    "DeadReckoningOdometer": "odometer",
    "KeyframeOdometer": "keyframe",
    "ManhattanOdometer": "manhattan",
    "PAIR_KINDS": "dataset",
}

__all__ = sorted(_EXPORTS)


def __getattr__(name: str) -> Any:
    """Import an exported name from its submodule on first use."""
    if name in _EXPORTS:
        module = importlib.import_module(f"sb3_egonav.odometry.{_EXPORTS[name]}")
        return getattr(module, name)
    raise AttributeError(f"module 'sb3_egonav.odometry' has no attribute {name!r}")


def __dir__() -> list[str]:
    """Module attributes including the lazy exports."""
    return sorted(set(globals()) | set(__all__))
