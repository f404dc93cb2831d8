"""Gymnasium wrappers: localization layers (GPS+Compass, none, dead reckoning, learned VO),
odometer hot-swap, privileged training targets, and the vector-level localization
(:class:`~sb3_egonav.wrappers.vec_localization.VecLocalization`, one batched odometer call for
all envs of a VecEnv).

Importing this package does not import torch: a trained odometer is only loaded when used.
"""

from __future__ import annotations

import importlib
from typing import Any

from sb3_egonav.wrappers.localization import (
    LOCALIZATION_KINDS,
    DeadReckoning,
    EgoLocalization,
    GTLocalization,
    LocalizationWrapper,
    NoLocalization,
    make_localization,
    resolve_odometer,
)
from sb3_egonav.wrappers.swap import find_ego_layers, swap_odometer

_LAZY = {"PrivilegedTargets": "privileged", "PRIVILEGED_KEY": "privileged", "VecLocalization": "vec_localization"}

__all__ = [
    "LOCALIZATION_KINDS",
    "LocalizationWrapper",
    "GTLocalization",
    "NoLocalization",
    "DeadReckoning",
    "EgoLocalization",
    "make_localization",
    "resolve_odometer",
    "swap_odometer",
    "find_ego_layers",
    *_LAZY,
]


def __getattr__(name: str) -> Any:
    """Import optional wrappers (e.g. ``PrivilegedTargets``) on first use."""
    if name in _LAZY:
        try:
            module = importlib.import_module(f"sb3_egonav.wrappers.{_LAZY[name]}")
        except ModuleNotFoundError as exc:
            raise AttributeError(f"sb3_egonav.wrappers.{name} is not available: {exc}") from exc
        return getattr(module, name)
    raise AttributeError(f"module 'sb3_egonav.wrappers' has no attribute {name!r}")


def __dir__() -> list[str]:
    """Module attributes including the optional wrappers imported on first use."""
    return sorted(set(globals()) | set(_LAZY))
