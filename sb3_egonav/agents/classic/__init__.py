"""The classic baseline: depth mapping, fast-marching planning, waypoint control.

* :class:`ClassicAgent` — the agent, with an SB3-style ``predict``; localization-agnostic
  (reads the localization wrapper's pose estimate).
* :class:`ObstacleMapper`, :class:`FMMPlanner`, :class:`WaypointController` — its parts.
* :class:`GeometricOdometer` — GICP depth odometry (optional ``small_gicp`` dependency) for
  the localization wrappers, standing in for the paper's ORB-SLAM2.
"""

from __future__ import annotations

from sb3_egonav.agents.classic.agent import ClassicAgent
from sb3_egonav.agents.classic.controller import WaypointController
from sb3_egonav.agents.classic.mapper import ObstacleMapper, scaled_obstacle_threshold
from sb3_egonav.agents.classic.planner import FMMPlanner, NoPathError
from sb3_egonav.odometry.geometric import GeometricOdometer

__all__ = [
    "ClassicAgent",
    "ObstacleMapper",
    "FMMPlanner",
    "NoPathError",
    "WaypointController",
    "GeometricOdometer",
    "scaled_obstacle_threshold",
]
