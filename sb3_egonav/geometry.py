"""Coordinate conventions, written once.

* World frame: pybullet's, Z up, metres, floor at z = 0.
* Agent frame: x forward, y left, z up (ROS REP-103). Yaw is counter-clockwise about +z.
* A 2-D pose is ``(x, y, yaw)`` in the world; a 3-D pose is a 4x4 homogeneous matrix.
* Egomotion between a source and a target state: ``T_tgt->src = inv(T_src->world) @ T_tgt->world``;
  the VO regression target is ``(dx, dy, dz, dyaw)`` of the target expressed in the source frame.
* The point-goal observation is the goal in the *current* agent frame, polar
  ``(distance, angle)``, the angle counter-clockwise from forward in ``(-pi, pi]``.
  Integrating an egomotion estimate updates the goal as ``g_t = inv(T_t->t-1) @ g_t-1``.
* Habitat's frame (its PointNav episode files): x right, y up, z backward, so a world point
  ``(x, y, z)`` is ``(x, z, -y)`` there (a proper rotation: a turn about our +z is the same
  turn about Habitat's +y). Habitat's agent looks along its own -z; with the identity rotation
  it faces Habitat's -z, our +y (yaw pi / 2). A yaw is therefore Habitat's rotation by
  ``theta = yaw - pi / 2`` about +y, the quaternion ``[x, y, z, w] = [0, sin(theta / 2), 0,
  cos(theta / 2)]``; facing our +x (yaw 0) is ``[0, -sin(pi / 4), 0, cos(pi / 4)]``.

Everything here is plain numpy / math, so it is cheap to call from ``env.step``.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np

__all__ = [
    "wrap_angle",
    "pose_to_matrix",
    "matrix_to_pose",
    "egomotion",
    "egomotion_matrix",
    "compose",
    "apply_egomotion_to_goal",
    "world_to_agent",
    "agent_to_world",
    "cartesian_to_polar",
    "polar_to_cartesian",
    "world_to_habitat",
    "habitat_to_world",
    "yaw_to_habitat_rotation",
    "habitat_rotation_to_yaw",
]


def wrap_angle(angle: float) -> float:
    """Wrap an angle in radians to ``(-pi, pi]``."""
    a = math.fmod(angle + math.pi, 2.0 * math.pi)
    if a <= 0.0:
        a += 2.0 * math.pi
    return a - math.pi


def pose_to_matrix(pose: Sequence[float], z: float = 0.0) -> np.ndarray:
    """4x4 homogeneous matrix ``T_agent->world`` of a 2-D pose ``(x, y, yaw)`` at height ``z``."""
    x, y, yaw = float(pose[0]), float(pose[1]), float(pose[2])
    c, s = math.cos(yaw), math.sin(yaw)
    return np.array(
        [[c, -s, 0.0, x], [s, c, 0.0, y], [0.0, 0.0, 1.0, z], [0.0, 0.0, 0.0, 1.0]],
        dtype=np.float64,
    )


def matrix_to_pose(matrix: np.ndarray) -> tuple[float, float, float]:
    """2-D pose ``(x, y, yaw)`` of a 4x4 homogeneous matrix (yaw of its x axis)."""
    m = np.asarray(matrix, dtype=np.float64)
    return float(m[0, 3]), float(m[1, 3]), math.atan2(float(m[1, 0]), float(m[0, 0]))


def egomotion(src: Sequence[float], tgt: Sequence[float]) -> tuple[float, float, float, float]:
    """Egomotion ``(dx, dy, dz, dyaw)`` of pose ``tgt`` expressed in the frame of pose ``src``.

    Both poses are 2-D ``(x, y, yaw)``; ``dz`` is always 0 for a ground robot.
    Equal to ``inv(T_src->world) @ T_tgt->world`` written out in closed form.

    Example:
        A step 1 m forward, then a quarter turn left:

        >>> import math
        >>> dx, dy, dz, dyaw = egomotion((0.0, 0.0, 0.0), (1.0, 0.0, math.pi / 2))
        >>> dx, dy, dz, round(math.degrees(dyaw))
        (1.0, 0.0, 0.0, 90)
    """
    ddx = float(tgt[0]) - float(src[0])
    ddy = float(tgt[1]) - float(src[1])
    c, s = math.cos(float(src[2])), math.sin(float(src[2]))
    return (c * ddx + s * ddy, -s * ddx + c * ddy, 0.0, wrap_angle(float(tgt[2]) - float(src[2])))


def egomotion_matrix(delta: Sequence[float]) -> np.ndarray:
    """4x4 matrix ``T_tgt->src`` of an egomotion ``(dx, dy, dz, dyaw)``."""
    m = pose_to_matrix((delta[0], delta[1], delta[3]))
    m[2, 3] = float(delta[2])
    return m


def compose(pose: Sequence[float], delta: Sequence[float]) -> tuple[float, float, float]:
    """Pose reached from ``pose`` after moving by egomotion ``delta`` (given in the pose's frame)."""
    x, y, yaw = float(pose[0]), float(pose[1]), float(pose[2])
    c, s = math.cos(yaw), math.sin(yaw)
    return (
        x + c * float(delta[0]) - s * float(delta[1]),
        y + s * float(delta[0]) + c * float(delta[1]),
        wrap_angle(yaw + float(delta[-1])),
    )


def apply_egomotion_to_goal(goal_xy: Sequence[float], delta: Sequence[float]) -> tuple[float, float]:
    """Goal in the new agent frame: ``g_t = inv(T_t->t-1) @ g_t-1`` for egomotion ``delta``.

    ``goal_xy`` is the cartesian goal in the previous agent frame, ``delta`` the egomotion
    ``(dx, dy, [dz,] dyaw)`` of the new frame in the previous one.

    Example:
        The goal 2 m ahead; the agent moves 1 m forward and turns left by 90 degrees, so the
        goal is now 1 m to its right:

        >>> import math
        >>> x, y = apply_egomotion_to_goal((2.0, 0.0), (1.0, 0.0, 0.0, math.pi / 2))
        >>> round(x, 9), round(y, 9)
        (0.0, -1.0)
    """
    gx = float(goal_xy[0]) - float(delta[0])
    gy = float(goal_xy[1]) - float(delta[1])
    yaw = float(delta[-1])
    c, s = math.cos(yaw), math.sin(yaw)
    return (c * gx + s * gy, -s * gx + c * gy)


def world_to_agent(pose: Sequence[float], point_xy: Sequence[float]) -> tuple[float, float]:
    """A world point expressed in the agent frame of ``pose``."""
    dx = float(point_xy[0]) - float(pose[0])
    dy = float(point_xy[1]) - float(pose[1])
    c, s = math.cos(float(pose[2])), math.sin(float(pose[2]))
    return (c * dx + s * dy, -s * dx + c * dy)


def agent_to_world(pose: Sequence[float], point_xy: Sequence[float]) -> tuple[float, float]:
    """A point given in the agent frame of ``pose`` expressed in the world frame."""
    c, s = math.cos(float(pose[2])), math.sin(float(pose[2]))
    px, py = float(point_xy[0]), float(point_xy[1])
    return (float(pose[0]) + c * px - s * py, float(pose[1]) + s * px + c * py)


def cartesian_to_polar(x: float, y: float) -> tuple[float, float]:
    """``(distance, angle)`` of a point in the agent frame; angle in ``(-pi, pi]``, CCW from +x.

    Example:
        >>> import math
        >>> distance, angle = cartesian_to_polar(0.0, 2.0)  # 2 m to the left
        >>> distance, round(math.degrees(angle))
        (2.0, 90)
    """
    return math.hypot(x, y), wrap_angle(math.atan2(y, x))


def polar_to_cartesian(distance: float, angle: float) -> tuple[float, float]:
    """Inverse of :func:`cartesian_to_polar`."""
    return distance * math.cos(angle), distance * math.sin(angle)


def world_to_habitat(point: Sequence[float]) -> tuple[float, float, float]:
    """A world point ``(x, y, z)`` (z up) in Habitat's frame (y up, z backward): ``(x, z, -y)``."""
    x, y, z = (float(v) for v in point)
    return (x, z, -y)


def habitat_to_world(point: Sequence[float]) -> tuple[float, float, float]:
    """Inverse of :func:`world_to_habitat`: Habitat's ``(x, y, z)`` is the world's ``(x, -z, y)``."""
    x, y, z = (float(v) for v in point)
    return (x, -z, y)


def yaw_to_habitat_rotation(yaw: float) -> tuple[float, float, float, float]:
    """Habitat's agent rotation ``[x, y, z, w]`` for a world yaw (about Habitat's +y).

    Example:
        Facing the world's +x, which is Habitat's +x: Habitat's -z forward turned by -90 degrees
        about +y.

        >>> q = yaw_to_habitat_rotation(0.0)
        >>> [round(v, 4) for v in q]
        [0.0, -0.7071, 0.0, 0.7071]
    """
    theta = wrap_angle(float(yaw) - math.pi / 2)
    return (0.0, math.sin(theta / 2), 0.0, math.cos(theta / 2))


def habitat_rotation_to_yaw(rotation: Sequence[float]) -> float:
    """World yaw of Habitat's agent rotation ``[x, y, z, w]``: the heading of its forward axis.

    Any unit quaternion is accepted; a tilted one gives the yaw of its forward axis projected on
    the floor.

    Raises:
        ValueError: not four finite numbers, a zero quaternion, or a forward axis pointing
            straight up or down.
    """
    q = np.asarray(rotation, dtype=np.float64).reshape(-1)
    if q.shape != (4,) or not np.isfinite(q).all() or not np.linalg.norm(q) > 0:
        raise ValueError(f"a rotation must be a quaternion [x, y, z, w], got {list(rotation)!r}")
    qx, qy, qz, qw = q / np.linalg.norm(q)
    # Habitat's forward, R(q) @ (0, 0, -1): minus the third column of the rotation matrix
    fx = -2.0 * (qx * qz + qw * qy)
    fz = -(1.0 - 2.0 * (qx * qx + qy * qy))
    wx, wy = fx, -fz  # world (x, y) of the forward axis
    if math.hypot(wx, wy) < 1e-9:
        raise ValueError(f"rotation {list(rotation)!r} looks straight up or down: no yaw")
    return wrap_angle(math.atan2(wy, wx))
