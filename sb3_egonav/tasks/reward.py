"""The paper's PointNav reward."""

from __future__ import annotations

__all__ = ["pointnav_reward"]


def pointnav_reward(
    prev_distance: float,
    distance: float,
    success: bool,
    success_reward: float = 1.0,
    slack_reward: float = -0.01,
    collided: bool = False,
    collision_reward: float = 0.0,
) -> float:
    """``r_t = s * 1[success] + (d_{t-1} - d_t) + slack + c * 1[collided]`` with ``d`` the
    geodesic distance to goal (the paper's reward has ``c = 0``)."""
    bump = collision_reward if collided else 0.0
    return (success_reward if success else 0.0) + (prev_distance - distance) + slack_reward + bump
