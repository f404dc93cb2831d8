"""Motion of a disk agent on the navigation grid, with Habitat's two collision behaviours.

* ``sliding=True`` (Habitat's default): the blocked part of a move slides along the obstacle,
  so the agent ends near the navigable point closest to the commanded end point.
* ``sliding=False``: the agent stops where the straight move first touches an obstacle.

A step counts as a collision when the final position differs from the commanded one.
Moves are swept (time of impact), so the agent reaches contact but never overlaps an obstacle,
whatever the actions; on the exact geometry of box scenes contact is exact to a micrometre.
"""

from __future__ import annotations

import math

from sb3_egonav.geometry import wrap_angle
from sb3_egonav.sim.navgrid import NavGrid

__all__ = ["move", "COLLISION_EPS", "MAX_SLIDES"]

#: Distance (m) between commanded and reached positions above which a step is a collision.
COLLISION_EPS = 1e-4


#: At most this many contacts are resolved in one sliding move (a corner takes two).
MAX_SLIDES = 3


def move(
    grid: NavGrid,
    pose: tuple[float, float, float],
    delta: tuple[float, float, float],
    sliding: bool,
) -> tuple[tuple[float, float, float], bool]:
    """Apply a commanded egomotion ``delta = (dx, dy, dyaw)`` (agent frame) from ``pose``.

    The translation is swept against obstacles (``grid.sweep``): the agent stops at contact;
    with sliding, the rest of the move loses its component into the obstacle
    (``grid.contact_normal``) and continues along it, for up to :data:`MAX_SLIDES` contacts.
    The rotation always applies.

    Returns:
        ``(new_pose, collided)``.
    """
    x, y, yaw = pose
    c, s = math.cos(yaw), math.sin(yaw)
    wx = c * delta[0] - s * delta[1]
    wy = s * delta[0] + c * delta[1]
    new_yaw = wrap_angle(yaw + delta[2])
    if math.hypot(wx, wy) < 1e-12:
        return (x, y, new_yaw), False
    tx, ty = x + wx, y + wy
    for _ in range(MAX_SLIDES if sliding else 1):
        f = grid.sweep(x, y, wx, wy)
        x, y = x + f * wx, y + f * wy
        if f >= 1.0 or not sliding:
            break
        wx, wy = (1.0 - f) * wx, (1.0 - f) * wy
        nx_, ny_ = grid.contact_normal(x, y)
        dot = wx * nx_ + wy * ny_
        if dot < 0.0:
            wx, wy = wx - dot * nx_, wy - dot * ny_
        if math.hypot(wx, wy) < 1e-9:
            break
    collided = math.hypot(tx - x, ty - y) > COLLISION_EPS
    return (x, y, new_yaw), collided
