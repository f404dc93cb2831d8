"""Motion of a disk agent on the navigation grid, with Habitat's two collision behaviours.

* ``sliding=True`` (Habitat's default): the blocked part of a move slides along the obstacle,
  so the agent ends near the navigable point closest to the commanded end point.
* ``sliding=False``: the agent stops where the straight move first leaves the navigable area.

A step counts as a collision when the final position differs from the commanded one.
The agent's centre only ever moves between positions whose clearance is at least the agent
radius, so the agent never overlaps an obstacle, whatever the actions.
"""

from __future__ import annotations

import math

from sb3_egonav.geometry import wrap_angle
from sb3_egonav.sim.navgrid import NavGrid

__all__ = ["move", "COLLISION_EPS"]

#: Distance (m) between commanded and reached positions above which a step is a collision.
COLLISION_EPS = 1e-4


def _slide_substep(grid: NavGrid, x: float, y: float, dx: float, dy: float) -> tuple[float, float]:
    """Try a small move; if blocked, keep only its component tangent to the obstacle."""
    r = grid.agent_radius
    if grid.clearance_at(x + dx, y + dy) >= r:
        return x + dx, y + dy
    gx, gy = grid.clearance_gradient(x + dx, y + dy)
    n = math.hypot(gx, gy)
    if n > 1e-9:
        nx_, ny_ = gx / n, gy / n
        dot = dx * nx_ + dy * ny_
        if dot < 0.0:
            tx, ty = dx - dot * nx_, dy - dot * ny_
            if grid.clearance_at(x + tx, y + ty) >= r:
                return x + tx, y + ty
            # corner: try the axis-aligned components
    for tx, ty in ((dx, 0.0), (0.0, dy)):
        if (tx != 0.0 or ty != 0.0) and grid.clearance_at(x + tx, y + ty) >= r:
            return x + tx, y + ty
    return x, y


def move(
    grid: NavGrid,
    pose: tuple[float, float, float],
    delta: tuple[float, float, float],
    sliding: bool,
) -> tuple[tuple[float, float, float], bool]:
    """Apply a commanded egomotion ``delta = (dx, dy, dyaw)`` (agent frame) from ``pose``.

    The translation is resolved against obstacles, the rotation always applies.

    Returns:
        ``(new_pose, collided)``.
    """
    x, y, yaw = pose
    c, s = math.cos(yaw), math.sin(yaw)
    wx = c * delta[0] - s * delta[1]
    wy = s * delta[0] + c * delta[1]
    dist = math.hypot(wx, wy)
    new_yaw = wrap_angle(yaw + delta[2])
    if dist < 1e-12:
        return (x, y, new_yaw), False
    tx, ty = x + wx, y + wy
    r = grid.agent_radius
    n = max(1, math.ceil(dist / (0.5 * grid.resolution)))
    sx, sy = wx / n, wy / n
    if sliding:
        for _ in range(n):
            nx_, ny_ = _slide_substep(grid, x, y, sx, sy)
            if nx_ == x and ny_ == y:
                break
            x, y = nx_, ny_
    else:
        for _ in range(n):
            if grid.clearance_at(x + sx, y + sy) >= r:
                x, y = x + sx, y + sy
                continue
            # refine the contact point on this sub-step by bisection
            lo, hi = 0.0, 1.0
            for _ in range(8):
                mid = 0.5 * (lo + hi)
                if grid.clearance_at(x + mid * sx, y + mid * sy) >= r:
                    lo = mid
                else:
                    hi = mid
            x, y = x + lo * sx, y + lo * sy
            break
    collided = math.hypot(tx - x, ty - y) > COLLISION_EPS
    return (x, y, new_yaw), collided
