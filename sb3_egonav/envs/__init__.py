"""PointNav environments: `PointNavEnv` (simulator + task), its presets and the gymnasium ids.

Importing this package is cheap; the env classes load on first use. Environments with a
localization source are assembled above this package, by :mod:`sb3_egonav.make`.
"""

from __future__ import annotations

from typing import Any

from sb3_egonav._deprecated import moved_name
from sb3_egonav.envs.config import (
    PRESET_DESCRIPTIONS,
    PRESET_TABLE,
    PRESETS,
    EnvConfig,
    Preset,
    resolve_config,
)

__all__ = [
    "PointNavEnv",
    "EnvConfig",
    "Preset",
    "PRESET_TABLE",
    "PRESETS",
    "PRESET_DESCRIPTIONS",
    "resolve_config",
    "ENV_IDS",
]

#: Registered gymnasium ids -> preset.
ENV_IDS = {
    "sb3_egonav/PointNav-v0": "habitat2019",
    "sb3_egonav/PointNavNoisy-v0": "noisy",
    "sb3_egonav/PointNavChallenge2020-v0": "challenge2020",
    "sb3_egonav/PointNavChallenge2021-v0": "challenge2021",
}


def __getattr__(name: str) -> Any:
    if name == "PointNavEnv":
        from sb3_egonav.envs.pointnav import PointNavEnv

        return PointNavEnv
    if name in ("make_env", "make_vec_env", "register_envs"):
        return moved_name(__name__, name, "sb3_egonav.make")
    raise AttributeError(f"module 'sb3_egonav.envs' has no attribute {name!r}")


def __dir__() -> list[str]:
    """Module attributes including the env classes imported on first use."""
    return sorted(set(globals()) | set(__all__))
