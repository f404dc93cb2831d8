"""Privileged training targets in the observation, for the aux-loss baselines.

:class:`PrivilegedTargets` adds the observation key ``"privileged"``: float32 ``(D + 1,)``, the
true target followed by a validity flag 1.0 (the recurrent rollout buffer pads minibatches with
zeros; the flag lets a loss tell real steps from padding even without the padding mask).

* ``kind="goal"``: the true goal in the current agent frame, from ``info["pose"]`` and
  ``info["goal"]`` (``target="cartesian"`` ``(x, y)``, the default, or ``"polar"``
  ``(distance, angle)``); D = 2.
* ``kind="ego"``: the true egomotion ``(dx, dy, dz, dyaw)`` of the last step,
  ``info["egomotion"]`` (zeros after reset); D = 4.

This package's policy features never read the key, so it never reaches acting.
"""

from __future__ import annotations

from typing import Any, SupportsFloat

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from sb3_egonav.geometry import cartesian_to_polar, world_to_agent

__all__ = ["PrivilegedTargets", "PRIVILEGED_KEY", "PRIVILEGED_KINDS", "GOAL_TARGETS"]

PRIVILEGED_KEY = "privileged"
#: Valid ``kind`` values and the target size of each.
PRIVILEGED_KINDS = {"goal": 2, "ego": 4}
#: Valid ``target`` values for ``kind="goal"``.
GOAL_TARGETS = ("cartesian", "polar")


class PrivilegedTargets(gym.Wrapper):
    """Add the true goal or egomotion as observation key ``"privileged"`` (see module docstring).

    Args:
        env: A PointNav env (possibly wrapped) with a ``Dict`` observation whose ``info`` carries
            ``pose``, ``goal`` and ``egomotion``.
        kind: ``"goal"`` or ``"ego"``.
        target: For ``kind="goal"``: ``"cartesian"`` or ``"polar"``.
        zeros: Write zeros (flag included) instead of the truth, e.g. to evaluate an aux-loss
            policy where no privileged information may exist.

    Raises:
        TypeError: If the observation space is not a ``Dict``.
        ValueError: On an unknown ``kind``/``target``, or a ``"privileged"`` key already present.
        KeyError: At run time, if ``info`` lacks the fields the target needs.
    """

    def __init__(
        self, env: gym.Env, kind: str = "goal", target: str = "cartesian", zeros: bool = False
    ) -> None:
        super().__init__(env)
        if kind not in PRIVILEGED_KINDS:
            raise ValueError(f"unknown kind {kind!r}; valid choices: {', '.join(PRIVILEGED_KINDS)}")
        if target not in GOAL_TARGETS:
            raise ValueError(f"unknown target {target!r}; valid choices: {', '.join(GOAL_TARGETS)}")
        space = env.observation_space
        if not isinstance(space, spaces.Dict):
            raise TypeError(f"PrivilegedTargets needs a Dict observation space, got {space}")
        if PRIVILEGED_KEY in space.spaces:
            raise ValueError(f"the observation already has a {PRIVILEGED_KEY!r} key")
        self.kind = kind
        self.target = target
        self.zeros = bool(zeros)
        self.dim = PRIVILEGED_KINDS[kind]
        self.observation_space = spaces.Dict(
            {
                **space.spaces,
                PRIVILEGED_KEY: spaces.Box(-np.inf, np.inf, shape=(self.dim + 1,), dtype=np.float32),
            }
        )

    def _goal_target(self, obs: dict[str, Any], info: dict[str, Any], at_reset: bool) -> np.ndarray:
        if "pose" in info and "goal" in info:
            gx, gy = world_to_agent(info["pose"], info["goal"])
        elif at_reset and "pointgoal" in obs:
            # At t = 0 every localization variant is given the true goal.
            d, a = (float(v) for v in np.asarray(obs["pointgoal"]).reshape(-1)[:2])
            gx, gy = d * np.cos(a), d * np.sin(a)
        else:
            raise KeyError("PrivilegedTargets(kind='goal') needs info['pose'] and info['goal']")
        if self.target == "polar":
            return np.asarray(cartesian_to_polar(gx, gy), dtype=np.float32)
        return np.asarray((gx, gy), dtype=np.float32)

    def _value(self, obs: dict[str, Any], info: dict[str, Any], at_reset: bool) -> np.ndarray:
        out = np.zeros(self.dim + 1, dtype=np.float32)
        if self.zeros:
            return out
        if self.kind == "goal":
            out[: self.dim] = self._goal_target(obs, info, at_reset)
        elif not at_reset:
            if "egomotion" not in info:
                raise KeyError("PrivilegedTargets(kind='ego') needs info['egomotion']")
            out[: self.dim] = np.asarray(info["egomotion"], dtype=np.float32).reshape(-1)[: self.dim]
        out[-1] = 1.0
        return out

    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[dict[str, Any], dict[str, Any]]:
        """Reset the env and add the privileged target (zero egomotion at reset)."""
        obs, info = self.env.reset(seed=seed, options=options)
        obs = dict(obs)
        obs[PRIVILEGED_KEY] = self._value(obs, info, at_reset=True)
        return obs, info

    def step(
        self, action: Any
    ) -> tuple[dict[str, Any], SupportsFloat, bool, bool, dict[str, Any]]:
        """Step the env and add the privileged target of the new state."""
        obs, reward, terminated, truncated, info = self.env.step(action)
        obs = dict(obs)
        obs[PRIVILEGED_KEY] = self._value(obs, info, at_reset=False)
        return obs, reward, terminated, truncated, info
