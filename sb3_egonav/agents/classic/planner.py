"""Shortest paths on the obstacle map with scikit-fmm's fast marching.

The planner inflates the obstacles by the agent radius, computes the travel distance to the
goal with the fast marching method (obstacles masked, unknown space free), and follows the
distance field downhill from the agent's cell. The field depends on the map and the goal only,
so it is cached and recomputed only when the goal moves or a new obstacle lands on the path
ahead (as the reference pipeline replans only when its path gets blocked); it is computed on
a window around start and goal (``window_margin``) and on the whole map only when the window
has no path, which keeps a replan at a few milliseconds on house-sized maps.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

__all__ = ["NoPathError", "Plan", "inflate", "distance_field", "descend", "FMMPlanner"]

_NEIGHBOURS = (
    (-1, -1), (-1, 0), (-1, 1), (0, -1), (0, 1), (1, -1), (1, 0), (1, 1),
)  # fmt: skip


class NoPathError(RuntimeError):
    """Raised when the goal cannot be reached from the start on the obstacle map."""


@dataclass
class Plan:
    """A planned path.

    Attributes:
        path: ``(N, 2)`` map-frame points from the start cell to the goal cell (cell centres).
        waypoint: Map-frame point the controller should head for.
        distance: Planned travel distance from the start to the goal in metres.
        replanned: Whether the distance field was recomputed for this plan.
    """

    path: np.ndarray
    waypoint: np.ndarray
    distance: float
    replanned: bool


def inflate(obstacles: np.ndarray, radius_cells: int) -> np.ndarray:
    """Dilate a boolean obstacle grid by a disk of ``radius_cells`` cells."""
    obstacles = np.asarray(obstacles, dtype=bool)
    r = int(radius_cells)
    if r < 0:
        raise ValueError(f"radius_cells must be >= 0, got {radius_cells}")
    if r == 0 or not obstacles.any():
        return obstacles.copy()
    rows, cols = obstacles.shape
    out = obstacles.copy()
    for dy in range(-r, r + 1):
        for dx in range(-r, r + 1):
            if (dx == 0 and dy == 0) or dx * dx + dy * dy > r * r:
                continue
            ys, yd = (slice(0, rows - dy), slice(dy, rows)) if dy >= 0 else (slice(-dy, rows), slice(0, rows + dy))
            xs, xd = (slice(0, cols - dx), slice(dx, cols)) if dx >= 0 else (slice(-dx, cols), slice(0, cols + dx))
            out[yd, xd] |= obstacles[ys, xs]
    return out


def distance_field(traversable: np.ndarray, goal_cell: tuple[int, int], cell_size: float) -> np.ndarray:
    """Travel distance (metres) from every cell to ``goal_cell`` = ``(ix, iy)``.

    Uses :func:`skfmm.distance` with the non-traversable cells masked; cells that cannot
    reach the goal get ``inf``.
    """
    import skfmm

    rows, cols = traversable.shape
    gx, gy = int(goal_cell[0]), int(goal_cell[1])
    if not (0 <= gx < cols and 0 <= gy < rows):
        raise ValueError(f"goal cell {goal_cell} lies outside the {cols}x{rows} grid")
    if not traversable[gy, gx]:
        raise NoPathError("the goal cell is inside an obstacle")
    phi = np.ones((rows, cols), dtype=np.float64)
    phi[gy, gx] = -1.0
    masked = np.ma.MaskedArray(phi, mask=~traversable)
    try:
        dist = skfmm.distance(masked, dx=float(cell_size))
    except ValueError as exc:  # e.g. nothing to march on
        raise NoPathError(f"fast marching failed: {exc}") from exc
    out = np.ma.filled(np.ma.asarray(dist, dtype=np.float64), np.inf)
    # the zero level set lies half a cell around the goal centre
    out = np.where(np.isfinite(out), np.maximum(out + 0.5 * cell_size, 0.0), np.inf)
    out[gy, gx] = 0.0
    return out


def descend(
    field: np.ndarray,
    start_cell: tuple[int, int],
    max_steps: int | None = None,
    stop_radius: float | None = None,
) -> np.ndarray:
    """Follow a distance field downhill over 8-neighbours from ``start_cell`` = ``(ix, iy)``.

    Diagonal moves between two blocked orthogonal neighbours are not taken.

    Args:
        field: Output of :func:`distance_field`.
        start_cell: Where to start.
        max_steps: Bound on the number of moves (default: the number of cells).
        stop_radius: Stop at the first cell at least this many cells (straight line) from
            the start; ``None`` follows the field to the goal.

    Returns:
        ``(N, 2)`` int array of ``(ix, iy)`` cells from the start to the goal (or to where the
        field has no lower neighbour).
    """
    rows, cols = field.shape
    x, y = int(start_cell[0]), int(start_cell[1])
    if not (0 <= x < cols and 0 <= y < rows) or not math.isfinite(field[y, x]):
        raise NoPathError(f"start cell {start_cell} cannot reach the goal")
    bound = max_steps if max_steps is not None else rows * cols
    cells = [(x, y)]
    x_start, y_start = x, y
    r2 = None if stop_radius is None else float(stop_radius) ** 2
    for _ in range(bound):
        here = field[y, x]
        if here <= 0.0:
            break
        best, best_xy = here, None
        for dy, dx in _NEIGHBOURS:
            nx, ny = x + dx, y + dy
            if not (0 <= nx < cols and 0 <= ny < rows):
                continue
            if dx and dy and not (math.isfinite(field[y, nx]) and math.isfinite(field[ny, x])):
                continue
            v = field[ny, nx]
            if v < best:
                best, best_xy = v, (nx, ny)
        if best_xy is None:
            break
        x, y = best_xy
        cells.append((x, y))
        if r2 is not None and (x - x_start) ** 2 + (y - y_start) ** 2 >= r2:
            break
    return np.asarray(cells, dtype=np.int64)


class FMMPlanner:
    """Plans on an obstacle grid with fast marching and picks the waypoint.

    Args:
        cell_size: Map cell side in metres.
        agent_radius: Radius of the agent in metres; obstacles are inflated by
            ``ceil((agent_radius + cell_size / 2) / cell_size)`` cells.
        waypoint_distance: The waypoint is the first path point at least this far (metres,
            straight line) from the agent; the goal when the path is shorter (paper: 0.5 m).
        window_margin: Margin in metres of the planning window around start and goal.
        line_of_sight: When the straight line to the waypoint crosses an (inflated) obstacle,
            take the farthest earlier path point in plain view instead, so the controller
            does not cut corners (an addition to the paper's rule).
        check_distance: After a map change the cached field is kept while the path from the
            agent is clear of obstacles for this many metres (like the reference pipeline,
            which replans only when an obstacle appears on its path).
        replan_interval: ... but at most this many map changes in a row; then it replans.
    """

    def __init__(
        self,
        cell_size: float = 0.1,
        agent_radius: float = 0.1,
        waypoint_distance: float = 0.5,
        window_margin: float = 3.0,
        line_of_sight: bool = True,
        check_distance: float = 3.0,
        replan_interval: int = 10,
    ) -> None:
        if not cell_size > 0.0:
            raise ValueError(f"cell_size must be positive, got {cell_size}")
        if not agent_radius >= 0.0:
            raise ValueError(f"agent_radius must be >= 0, got {agent_radius}")
        if not waypoint_distance > 0.0:
            raise ValueError(f"waypoint_distance must be positive, got {waypoint_distance}")
        if not window_margin > 0.0:
            raise ValueError(f"window_margin must be positive, got {window_margin}")
        self.cell_size = float(cell_size)
        # a cell centre is free when the agent's disk clears every obstacle cell; an obstacle
        # cell's points may lie anywhere in it, so inflate by the radius plus half a cell
        self.radius_cells = int(math.ceil((agent_radius + 0.5 * self.cell_size) / self.cell_size - 1e-9))
        self.waypoint_distance = float(waypoint_distance)
        self.window_margin = float(window_margin)
        self.line_of_sight = bool(line_of_sight)
        if not check_distance > 0.0:
            raise ValueError(f"check_distance must be positive, got {check_distance}")
        if int(replan_interval) < 0:
            raise ValueError(f"replan_interval must be >= 0, got {replan_interval}")
        self.check_distance = float(check_distance)
        self.replan_interval = int(replan_interval)
        self.reset()

    def _visible(self, a: np.ndarray, b: np.ndarray) -> bool:
        """Whether the straight segment between cells ``a`` and ``b`` stays traversable."""
        x0, y0, _, _ = self._window
        n = int(max(abs(b[0] - a[0]), abs(b[1] - a[1]))) * 2 + 1
        xs = np.rint(np.linspace(a[0], b[0], n)).astype(np.int64) - x0
        ys = np.rint(np.linspace(a[1], b[1], n)).astype(np.int64) - y0
        return bool(self._trav[ys, xs].all())

    def reset(self) -> None:
        """Drop the cached distance field."""
        self._key: tuple | None = None
        self._field: np.ndarray | None = None
        self._window = (0, 0, 0, 0)
        self._trav = np.zeros((0, 0), dtype=bool)
        self._trav_start: tuple[int, int] | None = None
        self._version: int | None = None
        self._stale = 0
        self._radius = self.radius_cells

    def _traversable(
        self,
        obstacles: np.ndarray,
        start: tuple[int, int],
        goal: tuple[int, int],
        radius: int | None = None,
    ) -> np.ndarray:
        r = self.radius_cells if radius is None else int(radius)
        blocked = inflate(obstacles, r)
        # the agent's own and the goal's neighbourhood: keep only the raw obstacles there, and
        # never block the start and goal cells themselves (reference pipeline does the same)
        rows, cols = obstacles.shape
        for cx, cy in (start, goal):
            y0, y1, x0, x1 = max(cy - r, 0), min(cy + r + 1, rows), max(cx - r, 0), min(cx + r + 1, cols)
            blocked[y0:y1, x0:x1] = obstacles[y0:y1, x0:x1]
            blocked[cy, cx] = False
        return ~blocked

    def _field_valid(
        self,
        obstacles: np.ndarray,
        key: tuple,
        version: int | None,
        start: tuple[int, int],
        goal: tuple[int, int],
    ) -> bool:
        """Whether the cached field can still guide the agent (and refresh the traversable map).

        It can when the goal and grid did not move, the start lies in the window with a finite
        distance, and, if the map changed since the field was computed, the path from the start
        stays clear of (inflated) obstacles for ``check_distance`` metres and fewer than
        ``replan_interval`` map changes were absorbed without a replan.
        """
        if version is None or self._field is None or self._key != key:
            return False
        x0, y0, x1, y1 = self._window
        sx, sy = start[0] - x0, start[1] - y0
        if not (0 <= sx < x1 - x0 and 0 <= sy < y1 - y0) or not math.isfinite(self._field[sy, sx]):
            return False
        if version == self._version and start == self._trav_start:
            return True
        sub = obstacles[y0:y1, x0:x1]
        self._trav = self._traversable(sub, (sx, sy), (goal[0] - x0, goal[1] - y0), self._radius)
        self._trav_start = start
        if version == self._version:
            return True
        self._stale += 1
        if self._stale > self.replan_interval:
            return False
        cells = descend(self._field, (sx, sy), stop_radius=self.check_distance / self.cell_size)
        if not self._trav[cells[:, 1], cells[:, 0]].all():
            return False
        self._version = version
        return True

    def _replan(
        self,
        obstacles: np.ndarray,
        key: tuple,
        version: int | None,
        start: tuple[int, int],
        goal: tuple[int, int],
    ) -> None:
        """Recompute the distance field on the window (then the whole map if needed)."""
        rows, cols = obstacles.shape
        (sx, sy), (gx, gy) = start, goal
        m = int(math.ceil(self.window_margin / self.cell_size))
        windows = [
            (max(min(sx, gx) - m, 0), max(min(sy, gy) - m, 0),
             min(max(sx, gx) + m + 1, cols), min(max(sy, gy) + m + 1, rows)),
            (0, 0, cols, rows),
        ]  # fmt: skip
        # full inflation first; then, for passages narrower than the conservative inflation,
        # one cell less (still at least the agent radius when the radius fits in whole cells)
        radii = [self.radius_cells] + ([self.radius_cells - 1] if self.radius_cells > 1 else [])
        attempts = [(w, r) for r in radii for w in windows]
        for (x0, y0, x1, y1), radius in attempts:
            sub = obstacles[y0:y1, x0:x1]
            trav = self._traversable(sub, (sx - x0, sy - y0), (gx - x0, gy - y0), radius)
            field = distance_field(trav, (gx - x0, gy - y0), self.cell_size)
            if math.isfinite(field[sy - y0, sx - x0]):
                break
        else:
            self.reset()
            raise NoPathError("no path from the agent to the goal on the obstacle map")
        self._radius = radius
        self._key, self._field, self._window, self._trav = key, field, (x0, y0, x1, y1), trav
        self._version, self._trav_start, self._stale = version, start, 0

    def plan(
        self,
        obstacles: np.ndarray,
        origin: Sequence[float],
        start_xy: Sequence[float],
        goal_xy: Sequence[float],
        version: int | None = None,
        full_path: bool = False,
    ) -> Plan:
        """Plan from ``start_xy`` to ``goal_xy`` (map frame, metres) on ``obstacles``.

        Args:
            obstacles: Boolean grid ``[iy, ix]``.
            origin: Map-frame ``(x, y)`` of the corner of cell ``(0, 0)``.
            start_xy: The agent's estimated position.
            goal_xy: The estimated goal position.
            version: A number that changes whenever ``obstacles`` change; with it the
                distance field is reused while the goal stays and the path stays clear (see
                ``check_distance``). ``None`` always recomputes.
            full_path: Trace the path to the goal; by default it is traced only as far as
                the waypoint, which is all the controller needs.

        Returns:
            The :class:`Plan`.

        Raises:
            NoPathError: The goal is enclosed by obstacles.
        """
        rows, cols = obstacles.shape
        cs = self.cell_size
        sx = int(math.floor((float(start_xy[0]) - origin[0]) / cs))
        sy = int(math.floor((float(start_xy[1]) - origin[1]) / cs))
        gx = int(math.floor((float(goal_xy[0]) - origin[0]) / cs))
        gy = int(math.floor((float(goal_xy[1]) - origin[1]) / cs))
        for name, (cx, cy) in (("start", (sx, sy)), ("goal", (gx, gy))):
            if not (0 <= cx < cols and 0 <= cy < rows):
                raise ValueError(f"the {name} lies outside the map; grow the map first")
        key = (gx, gy, float(origin[0]), float(origin[1]))
        replanned = not self._field_valid(obstacles, key, version, (sx, sy), (gx, gy))
        if replanned:
            self._replan(obstacles, key, version, (sx, sy), (gx, gy))
        x0, y0, _, _ = self._window
        assert self._field is not None
        stop = None if full_path else self.waypoint_distance / cs + 1.0
        cells = descend(self._field, (sx - x0, sy - y0), stop_radius=stop)
        cells = cells + np.array([x0, y0])
        path = np.asarray(origin, dtype=np.float64)[None, :] + (cells + 0.5) * cs
        if cells[-1, 0] == gx and cells[-1, 1] == gy:
            path[-1] = np.asarray(goal_xy, dtype=np.float64)
        start = np.asarray(start_xy, dtype=np.float64)
        far = np.nonzero(np.hypot(*(path - start).T) >= self.waypoint_distance)[0]
        pick = int(far[0]) if far.size else len(path) - 1
        if self.line_of_sight:
            # do not cut a corner: back off to the farthest path point in plain view
            while pick > 1 and not self._visible(cells[0], cells[pick]):
                pick -= 1
        waypoint = path[pick]
        distance = float(self._field[sy - y0, sx - x0])
        return Plan(path=path, waypoint=waypoint.copy(), distance=distance, replanned=replanned)
