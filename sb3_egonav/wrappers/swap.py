"""Hot-swap the odometer of built envs, without touching the policy.

:func:`swap_odometer` finds every :class:`~sb3_egonav.wrappers.localization.EgoLocalization`
layer in a gymnasium env (any wrapper stack) or an SB3 ``VecEnv`` (``DummyVecEnv`` directly,
``SubprocVecEnv`` and other process-based VecEnvs through ``env_method("set_odometer", ...)``,
VecEnv wrappers such as ``VecNormalize`` walked through) and replaces its odometer; a
:class:`~sb3_egonav.wrappers.vec_localization.VecLocalization` layer changes its own.

Subprocess envs cannot receive a live torch module: a trained ``Odometer`` is sent as its
serialized checkpoint (bytes), a checkpoint path as the path, and the small pure-Python
odometers (oracle, dead reckoning) as themselves.
"""

from __future__ import annotations

import os
from collections.abc import Sequence
from typing import Any

import gymnasium as gym

from sb3_egonav.odometry.spec import resolve_odometer
from sb3_egonav.wrappers.localization import EgoLocalization

__all__ = ["swap_odometer", "find_ego_layers"]


def find_ego_layers(env: gym.Env) -> list[EgoLocalization]:
    """Every :class:`EgoLocalization` layer of a gymnasium wrapper stack, outermost first."""
    layers: list[EgoLocalization] = []
    cur: Any = env
    for _ in range(1000):  # bound: wrapper stacks are short
        if isinstance(cur, EgoLocalization):
            layers.append(cur)
        nxt = getattr(cur, "env", None)
        if nxt is None or nxt is cur:
            break
        cur = nxt
    return layers


def _is_vec_env(obj: Any) -> bool:
    return hasattr(obj, "num_envs") and callable(getattr(obj, "env_method", None))


def _portable(odometer: Any) -> Any:
    """A form of the odometer that can be pickled to a subprocess."""
    if isinstance(odometer, (str, bytes, bytearray, os.PathLike)):
        return os.fspath(odometer) if isinstance(odometer, os.PathLike) else odometer
    to_bytes = getattr(odometer, "to_bytes", None)
    if callable(to_bytes):
        return to_bytes()
    return odometer


def swap_odometer(
    env: Any, odometer: Any, indices: Sequence[int] | int | None = None, check: bool = True
) -> int:
    """Replace the odometer of every ego-localization layer of an env or VecEnv.

    Args:
        env: A gymnasium env / wrapper stack, or an SB3 ``VecEnv`` (wrapped or not).
        odometer: The new odometer: an ``Odometer``, a checkpoint path, checkpoint bytes,
            ``"oracle"`` or ``"dead_reckoning"`` (or any object with the odometer ``predict``).
        indices: For a VecEnv, which sub-envs to change (default: all).
        check: Check the odometer's input contract against each env's sensors.

    Returns:
        The number of ego-localization layers changed.

    Raises:
        ValueError: The env has no ego-localization layer (or the odometer is unusable or does
            not match the env's sensors).
    """
    if odometer is None:
        raise ValueError("swap_odometer needs an odometer (got None)")
    if _is_vec_env(env):
        from sb3_egonav.wrappers.vec_localization import VecLocalization  # stable-baselines3

        base = env
        for _ in range(100):  # walk VecEnv wrappers down to the base VecEnv
            if isinstance(base, VecLocalization):
                base.set_odometer(odometer, indices=indices, check=check)
                return base.num_envs if indices is None else (1 if isinstance(indices, int) else len(indices))
            nxt = getattr(base, "venv", None)
            if nxt is None:
                break
            base = nxt
        if hasattr(base, "envs") and not hasattr(base, "remotes"):
            targets = range(base.num_envs) if indices is None else (
                [indices] if isinstance(indices, int) else list(indices)
            )
            count = 0
            for i in targets:
                for layer in find_ego_layers(base.envs[i]):
                    layer.set_odometer(odometer, check=check)
                    count += 1
            if count == 0:
                raise ValueError(
                    "swap_odometer: the VecEnv has no EgoLocalization layer "
                    "(build its envs with localization='ego')"
                )
            return count
        try:
            has = env.has_attr("set_odometer")
        except Exception:  # some VecEnvs raise instead of answering
            has = False
        if isinstance(has, list):
            has = all(has)
        if not has:
            raise ValueError(
                "swap_odometer: the VecEnv's envs have no EgoLocalization layer "
                "(build them with localization='ego')"
            )
        if check:
            # check here: an exception inside a subprocess env would kill its worker

            local = resolve_odometer(odometer)
            if hasattr(local, "check_compatible"):
                for contract in env.env_method("sensor_contract", indices=indices):
                    local.check_compatible(contract)
        env.env_method("set_odometer", _portable(odometer), indices=indices, check=check)
        return env.num_envs if indices is None else (1 if isinstance(indices, int) else len(indices))
    layers = find_ego_layers(env)
    if not layers:
        raise ValueError(
            f"swap_odometer: {type(env).__name__} has no EgoLocalization layer "
            "(build it with localization='ego')"
        )
    for layer in layers:
        layer.set_odometer(odometer, check=check)
    return len(layers)
