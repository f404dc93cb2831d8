"""A tiny stand-in with the PointNav env's observation space, for fast policy tests."""

from __future__ import annotations

import math
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from sb3_egonav.actions import MOVE_FORWARD, NO_ACTION, STOP, TURN_LEFT
from sb3_egonav.geometry import compose, egomotion, world_to_agent


class FakePointNavEnv(gym.Env):
    """Open-floor point-goal env: same observation/action spaces and info keys as PointNavEnv.

    Depth is a synthetic function of the pose; episodes last at most ``max_steps`` steps.
    """

    metadata: dict[str, Any] = {"render_modes": []}

    def __init__(
        self, width: int = 32, height: int = 32, rgb: bool = False, max_steps: int = 40
    ) -> None:
        obs = {
            "depth": spaces.Box(0.0, 1.0, (1, height, width), np.float32),
            "pointgoal": spaces.Box(
                np.array([0.0, -math.pi], np.float32), np.array([np.inf, math.pi], np.float32)
            ),
            "prev_action": spaces.Discrete(5),
        }
        if rgb:
            obs["rgb"] = spaces.Box(0, 255, (3, height, width), np.uint8)
        self.observation_space = spaces.Dict(obs)
        self.action_space = spaces.Discrete(4)
        self.width, self.height, self.rgb, self.max_steps = width, height, rgb, max_steps
        self.pose = (0.0, 0.0, 0.0)
        self.goal = (1.0, 0.0)
        self.t = 0
        self.prev = NO_ACTION

    def _obs(self) -> dict[str, Any]:
        gx, gy = world_to_agent(self.pose, self.goal)
        rows = np.linspace(0, 1, self.height, dtype=np.float32)[:, None]
        cols = np.linspace(0, 1, self.width, dtype=np.float32)[None, :]
        depth = 0.5 + 0.5 * np.sin(3 * rows + 2 * cols + self.pose[2] + self.pose[0])
        out: dict[str, Any] = {
            "depth": depth[None].astype(np.float32),
            "pointgoal": np.array([math.hypot(gx, gy), math.atan2(gy, gx)], np.float32),
            "prev_action": self.prev,
        }
        if self.rgb:
            out["rgb"] = np.repeat((depth[None] * 255).astype(np.uint8), 3, axis=0)
        return out

    def _info(self, ego: tuple[float, ...]) -> dict[str, Any]:
        d = math.dist(self.pose[:2], self.goal)
        return {
            "pose": np.array(self.pose),
            "goal": np.array(self.goal),
            "egomotion": np.array(ego),
            "distance_to_goal": d,
            "collided": False,
        }

    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[dict[str, Any], dict[str, Any]]:
        super().reset(seed=seed)
        self.pose = (0.0, 0.0, float(self.np_random.uniform(-math.pi, math.pi)))
        ang = float(self.np_random.uniform(-math.pi, math.pi))
        r = float(self.np_random.uniform(0.5, 1.5))
        self.goal = (r * math.cos(ang), r * math.sin(ang))
        self.t, self.prev = 0, NO_ACTION
        return self._obs(), self._info((0.0, 0.0, 0.0, 0.0))

    def step(self, action: Any) -> tuple[dict[str, Any], float, bool, bool, dict[str, Any]]:
        a = int(action)
        before = math.dist(self.pose[:2], self.goal)
        old = self.pose
        if a == MOVE_FORWARD:
            self.pose = compose(self.pose, (0.25, 0.0, 0.0, 0.0))
        elif a == TURN_LEFT:
            self.pose = compose(self.pose, (0.0, 0.0, 0.0, math.radians(30)))
        elif a != STOP:
            self.pose = compose(self.pose, (0.0, 0.0, 0.0, -math.radians(30)))
        self.t += 1
        self.prev = a
        after = math.dist(self.pose[:2], self.goal)
        success = a == STOP and after < 0.3
        reward = (before - after) - 0.01 + (1.0 if success else 0.0)
        terminated = a == STOP
        truncated = self.t >= self.max_steps and not terminated
        info = self._info(egomotion(old, self.pose))
        if terminated or truncated:
            info["is_success"] = float(success)
        return self._obs(), reward, terminated, truncated, info
