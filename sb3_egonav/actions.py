"""The discrete action codes of every PointNav env (part of the public interface)."""

from __future__ import annotations

import math
from typing import Any

import numpy as np

STOP = 0
MOVE_FORWARD = 1
TURN_LEFT = 2
TURN_RIGHT = 3
#: Value of the ``prev_action`` observation at the start of an episode (no action taken yet).
NO_ACTION = 4

ACTION_NAMES = ("STOP", "MOVE_FORWARD", "TURN_LEFT", "TURN_RIGHT")

__all__ = [
    "STOP", "MOVE_FORWARD", "TURN_LEFT", "TURN_RIGHT", "NO_ACTION", "ACTION_NAMES",
    "MAX_STOP_WITHIN", "check_stop_within", "lookup_motion", "nominal_motion_table",
]


def nominal_motion_table(forward_step: float, turn_angle: float) -> np.ndarray:
    """The nominal egomotion ``(dx, dy, dz, dyaw)`` (metres, radians) of every action code.

    Row ``a`` is action ``a``'s motion: MOVE_FORWARD ``forward_step`` along the heading, the
    turns ``+-turn_angle`` (degrees) on the spot, STOP and NO_ACTION none. float64 ``(5, 4)``.

    Example:
        >>> table = nominal_motion_table(0.25, 10.0)
        >>> table[MOVE_FORWARD].tolist()
        [0.25, 0.0, 0.0, 0.0]
        >>> round(float(table[TURN_RIGHT, 3]), 4)  # radians, clockwise
        -0.1745

    Raises:
        ValueError: A negative step or angle.
    """
    if forward_step < 0 or turn_angle < 0:
        raise ValueError(
            f"forward_step and turn_angle must be non-negative, got {forward_step} and {turn_angle}"
        )
    table = np.zeros((NO_ACTION + 1, 4))
    table[MOVE_FORWARD, 0] = float(forward_step)
    table[TURN_LEFT, 3] = math.radians(turn_angle)
    table[TURN_RIGHT, 3] = -math.radians(turn_angle)
    return table


def lookup_motion(table: np.ndarray, action: int) -> np.ndarray:
    """Row ``action`` of a :func:`nominal_motion_table` (a copy), for one of the four actions.

    Raises:
        ValueError: An action outside 0..3.
    """
    a = int(action)
    if not STOP <= a <= TURN_RIGHT:
        raise ValueError(f"unknown action {action!r}; valid actions are 0..3")
    return table[a].copy()


#: The largest stopping radius :func:`check_stop_within` accepts, in metres.
MAX_STOP_WITHIN = 5.0


def check_stop_within(value: Any) -> float | None:
    """``value`` as a stopping radius in metres (``None``: no rule).

    The rule, what modular navigation pipelines do: the agent may STOP only where its own
    localization puts the goal within ``value`` metres, so a learned policy that would stop
    just outside the success radius keeps going. Set it below the success radius by about the
    localization's error at the stop.

    Raises:
        ValueError: not a finite number in ``(0, MAX_STOP_WITHIN]``.
    """
    if value is None:
        return None
    try:
        radius = float(value)
    except (TypeError, ValueError):
        raise ValueError(f"stop_within must be a distance in metres, got {value!r}") from None
    if not np.isfinite(radius) or not 0.0 < radius <= MAX_STOP_WITHIN:
        raise ValueError(f"stop_within must be in (0, {MAX_STOP_WITHIN:g}] metres, got {value!r}")
    return radius
