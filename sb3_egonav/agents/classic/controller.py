"""Waypoint controller of the classic baseline (the paper's heuristics).

STOP when the estimated goal is within the stop distance; otherwise MOVE_FORWARD when the
heading is within ``heading_tolerance`` of the waypoint, else turn towards it; with probability
``random_action_prob`` the chosen action is replaced by a uniformly random one among
MOVE_FORWARD, TURN_LEFT and TURN_RIGHT (the paper's escape from getting stuck).
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np

from sb3_egonav.actions import MOVE_FORWARD, STOP, TURN_LEFT, TURN_RIGHT
from sb3_egonav.geometry import wrap_angle

__all__ = ["heading_error", "WaypointController"]


def heading_error(pose: Sequence[float], target_xy: Sequence[float]) -> float:
    """Angle (radians, CCW positive, in ``(-pi, pi]``) from the agent's heading to a point."""
    dx = float(target_xy[0]) - float(pose[0])
    dy = float(target_xy[1]) - float(pose[1])
    return wrap_angle(math.atan2(dy, dx) - float(pose[2]))


class WaypointController:
    """Turns a waypoint into a discrete action.

    Args:
        heading_tolerance: Move forward when the waypoint is within this many degrees of the
            heading (paper: 15).
        random_action_prob: Probability of a random non-STOP action (paper: 0.1).
        seed: Seed of the random escape actions.
    """

    def __init__(
        self,
        heading_tolerance: float = 15.0,
        random_action_prob: float = 0.1,
        seed: int | None = None,
    ) -> None:
        if not 0.0 < float(heading_tolerance) < 180.0:
            raise ValueError(f"heading_tolerance must be in (0, 180) degrees, got {heading_tolerance}")
        if not 0.0 <= float(random_action_prob) <= 1.0:
            raise ValueError(f"random_action_prob must be in [0, 1], got {random_action_prob}")
        self.heading_tolerance = math.radians(float(heading_tolerance))
        self.random_action_prob = float(random_action_prob)
        self.rng = np.random.default_rng(seed)

    def seed(self, seed: int | None) -> None:
        """Reseed the escape-action generator."""
        self.rng = np.random.default_rng(seed)

    def steer(self, pose: Sequence[float], waypoint: Sequence[float]) -> int:
        """The deterministic action towards ``waypoint`` from ``pose`` (no STOP, no escape)."""
        err = heading_error(pose, waypoint)
        if abs(err) <= self.heading_tolerance:
            return MOVE_FORWARD
        return TURN_LEFT if err > 0.0 else TURN_RIGHT

    def act(
        self,
        pose: Sequence[float],
        waypoint: Sequence[float],
        goal_distance: float,
        stop_distance: float,
    ) -> int:
        """The action for this step.

        Args:
            pose: Estimated ``(x, y, yaw)`` in the map frame.
            waypoint: Map-frame waypoint to head for.
            goal_distance: Estimated straight-line distance to the goal in metres.
            stop_distance: STOP when ``goal_distance`` is below this.

        Returns:
            An action code of :mod:`sb3_egonav.actions`.
        """
        if goal_distance < stop_distance:
            return STOP
        if self.random_action_prob > 0.0 and self.rng.random() < self.random_action_prob:
            return int(self.rng.choice((MOVE_FORWARD, TURN_LEFT, TURN_RIGHT)))
        return self.steer(pose, waypoint)
