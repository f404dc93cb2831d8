"""sb3_egonav: realistic point-goal navigation for Stable-Baselines3.

PointNav in pybullet-rendered indoor scenes, without GPS+Compass: the agent integrates a
learned visual odometer (hot-swappable) instead. Importing this package is light (no torch or
pybullet); it registers the gymnasium ids ``sb3_egonav/PointNav-v0`` and friends.
"""

from __future__ import annotations

from typing import Any

from sb3_egonav.envs import ENV_IDS
from sb3_egonav.envs.config import PRESET_TABLE as presets
from sb3_egonav.make import register_envs

__version__ = "0.1.0"

__all__ = [
    "__version__",
    "presets",
    "make_env",
    "make_vec_env",
    "PointNavEnv",
    "swap_odometer",
    "load_pretrained",
    "evaluate",
    "train_policy",
    "train_odometer",
    "ENV_IDS",
]

_LAZY = {
    "make_env": ("sb3_egonav.make", "make_env"),
    "make_vec_env": ("sb3_egonav.make", "make_vec_env"),
    "PointNavEnv": ("sb3_egonav.envs.pointnav", "PointNavEnv"),
    "swap_odometer": ("sb3_egonav.wrappers.swap", "swap_odometer"),
    "load_pretrained": ("sb3_egonav.evaluation.evaluate", "load_pretrained"),
    "evaluate": ("sb3_egonav.evaluation.evaluate", "evaluate"),
    "train_policy": ("sb3_egonav.pipelines.train_policy", "train_policy"),
    "train_odometer": ("sb3_egonav.pipelines.train_odometer", "train_odometer"),
}


def __getattr__(name: str) -> Any:
    if name in _LAZY:
        import importlib

        module, attr = _LAZY[name]
        return getattr(importlib.import_module(module), attr)
    raise AttributeError(f"module 'sb3_egonav' has no attribute {name!r}")


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(_LAZY))



register_envs()
