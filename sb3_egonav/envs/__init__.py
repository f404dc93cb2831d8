"""PointNav environments: `PointNavEnv`, presets, `make_env`, gymnasium registration.

Importing this package is cheap; the env classes load on first use.
"""

from __future__ import annotations

from typing import Any

from sb3_egonav.envs.config import PRESET_DESCRIPTIONS, PRESETS, EnvConfig, resolve_config

__all__ = [
    "PointNavEnv",
    "make_env",
    "make_vec_env",
    "EnvConfig",
    "PRESETS",
    "PRESET_DESCRIPTIONS",
    "resolve_config",
    "register_envs",
    "ENV_IDS",
]

#: Registered gymnasium ids -> preset.
ENV_IDS = {
    "sb3_egonav/PointNav-v0": "habitat2019",
    "sb3_egonav/PointNavNoisy-v0": "noisy",
    "sb3_egonav/PointNavChallenge2020-v0": "challenge2020",
    "sb3_egonav/PointNavChallenge2021-v0": "challenge2021",
}


def register_envs() -> None:
    """Register the ids of :data:`ENV_IDS` with gymnasium (idempotent, lazy entry points)."""
    import gymnasium

    for env_id, preset in ENV_IDS.items():
        if env_id in gymnasium.registry:
            continue
        gymnasium.register(
            id=env_id,
            entry_point="sb3_egonav.envs.factory:make_env",
            kwargs={"preset": preset},
            max_episode_steps=500,
        )


def __getattr__(name: str) -> Any:
    if name == "PointNavEnv":
        from sb3_egonav.envs.pointnav import PointNavEnv

        return PointNavEnv
    if name in ("make_env", "make_vec_env"):
        from sb3_egonav.envs import factory

        return getattr(factory, name)
    raise AttributeError(f"module 'sb3_egonav.envs' has no attribute {name!r}")


def __dir__() -> list[str]:
    """Module attributes including the env classes imported on first use."""
    return sorted(set(globals()) | set(__all__))
