"""Navigation grid, clearance field and geodesic distance (numpy + scipy + scikit-fmm).

The grid plays the role of Habitat's navmesh: a cell is *navigable* when a disk agent of radius
``agent_radius`` centred there touches no obstacle between the floor and the agent's height.
Collisions are resolved against a continuous clearance field (bilinear interpolation of the
Euclidean distance transform of the obstacle cells), and geodesic distances come from a
second-order fast-marching solution of the eikonal equation on the navigable cells.

Array convention: ``array[iy, ix]``; cell ``(iy, ix)`` covers
``[x0 + ix * res, x0 + (ix + 1) * res) x [y0 + iy * res, y0 + (iy + 1) * res)``.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field

import numpy as np
from scipy import ndimage

from sb3_egonav.scenes.mesh import load_mesh, mesh_navigability
from sb3_egonav.scenes.spec import SceneSpec

__all__ = ["NavGrid", "GeodesicField", "NoPathError", "rasterize_scene"]


class NoPathError(ValueError):
    """Raised when two points are not connected on the navigation grid."""


def _fill_polygon(mask: np.ndarray, corners: Sequence[tuple[float, float]], origin, res, pad: float) -> None:
    """Mark the cells whose centre lies in a convex polygon grown by ``pad`` metres."""
    pts = np.asarray(corners, dtype=np.float64)
    x0, y0 = origin
    lo = np.floor((pts.min(axis=0) - pad - (x0, y0)) / res).astype(int) - 1
    hi = np.ceil((pts.max(axis=0) + pad - (x0, y0)) / res).astype(int) + 1
    ny, nx = mask.shape
    ix0, iy0 = max(lo[0], 0), max(lo[1], 0)
    ix1, iy1 = min(hi[0], nx), min(hi[1], ny)
    if ix0 >= ix1 or iy0 >= iy1:
        return
    xs = x0 + (np.arange(ix0, ix1) + 0.5) * res
    ys = y0 + (np.arange(iy0, iy1) + 0.5) * res
    gx, gy = np.meshgrid(xs, ys)
    inside = np.ones(gx.shape, dtype=bool)
    n = len(pts)
    for i in range(n):  # counter-clockwise convex polygon: inside = left of every edge
        ax, ay = pts[i]
        bx, by = pts[(i + 1) % n]
        ex, ey = bx - ax, by - ay
        length = math.hypot(ex, ey)
        cross = (ex * (gy - ay) - ey * (gx - ax)) / length
        inside &= cross >= -pad
    mask[iy0:iy1, ix0:ix1] |= inside


def rasterize_scene(
    spec: SceneSpec, resolution: float, agent_height: float, max_step: float = 0.1,
    progress: Callable[[int, int], None] | None = None,
) -> tuple[np.ndarray, np.ndarray, tuple[float, float]]:
    """Floor and obstacle grids of a scene (``progress``: see
    :func:`~sb3_egonav.scenes.mesh.mesh_navigability`).

    Obstacles are rasterized conservatively (every cell that an obstacle footprint touches is
    marked), so the clearance computed from the grid never overestimates the true clearance.

    Returns:
        ``(floor, obstacle, origin)`` boolean grids ``(ny, nx)`` and the world ``(x, y)`` of the
        grid's lower-left corner.
    """
    xmin, ymin, xmax, ymax = spec.bounds
    nx = int(math.ceil((xmax - xmin) / resolution))
    ny = int(math.ceil((ymax - ymin) / resolution))
    origin = (float(xmin), float(ymin))
    floor = np.zeros((ny, nx), dtype=bool)
    obstacle = np.zeros((ny, nx), dtype=bool)
    for fx0, fy0, fx1, fy1 in spec.floor_regions:
        _fill_polygon(floor, [(fx0, fy0), (fx1, fy0), (fx1, fy1), (fx0, fy1)], origin, resolution, 0.0)
    pad = resolution * (0.5 * math.sqrt(2.0)) + 1e-9
    for box in spec.boxes:
        if box.z_max <= max_step or box.z_min >= agent_height:
            continue
        _fill_polygon(obstacle, box.footprint(), origin, resolution, pad)
    if spec.mesh_path is not None:
        mesh = load_mesh(spec.mesh_path, scale=spec.mesh_scale, z_up=spec.mesh_z_up, floor=spec.mesh_floor)
        mfloor, mobst = mesh_navigability(mesh, spec.bounds, resolution, agent_height, max_step,
                                         progress)
        mfloor = mfloor[:ny, :nx]
        mobst = mobst[:ny, :nx]
        floor[: mfloor.shape[0], : mfloor.shape[1]] |= mfloor
        obstacle[: mobst.shape[0], : mobst.shape[1]] |= mobst
    return floor, obstacle, origin


@dataclass
class GeodesicField:
    """Geodesic distance (metres) from every navigable cell to one goal point."""

    grid: NavGrid
    goal: tuple[float, float]
    values: np.ndarray  # float64 (ny, nx), +inf where unreachable or not navigable
    seed_radius: float = 0.0  # within this distance of the goal the exact euclidean distance applies
    _nearest: tuple | None = field(default=None, init=False, repr=False, compare=False)  # lazy, see below

    def distance(self, x: float, y: float) -> float:
        """Geodesic distance from world point ``(x, y)`` to the goal (``inf`` if unreachable).

        Bilinear interpolation over the reachable cells among the four surrounding cell centres.
        """
        g = self.grid
        near = math.hypot(x - self.goal[0], y - self.goal[1])
        if near <= self.seed_radius:
            return near
        fx = (x - g.origin[0]) / g.resolution - 0.5
        fy = (y - g.origin[1]) / g.resolution - 0.5
        ix = math.floor(fx)
        iy = math.floor(fy)
        tx = fx - ix
        ty = fy - iy
        vals = self.values
        ny, nx = vals.shape
        acc = 0.0
        wsum = 0.0
        for dy, wy in ((0, 1.0 - ty), (1, ty)):
            j = iy + dy
            if j < 0 or j >= ny:
                continue
            for dx, wx in ((0, 1.0 - tx), (1, tx)):
                i = ix + dx
                if i < 0 or i >= nx:
                    continue
                v = vals[j, i]
                w = wx * wy
                if v < math.inf and w > 0.0:
                    acc += w * v
                    wsum += w
        if wsum > 1e-9:
            return acc / wsum
        # no reachable corner: fall back to the nearest reachable cell in a small window
        j0, i0 = int(round(fy)), int(round(fx))
        best = math.inf
        for j in range(max(j0 - 2, 0), min(j0 + 3, ny)):
            for i in range(max(i0 - 2, 0), min(i0 + 3, nx)):
                v = vals[j, i]
                if v < math.inf:
                    cx, cy = g.cell_center(j, i)
                    best = min(best, v + math.hypot(cx - x, cy - y))
        return best

    def distances(self, points: np.ndarray) -> np.ndarray:
        """Geodesic distances of ``(Q, 2)`` world points."""
        return np.array([self.distance(float(x), float(y)) for x, y in np.asarray(points).reshape(-1, 2)])

    def distance_via_nearest(self, x: float, y: float) -> float:
        """:meth:`distance`, but finite off the goal's island: there, the distance of the nearest
        reachable cell plus the straight line to it.

        The agent's distance to goal: noisy actuation can squeeze a disk agent through a gap
        narrower than the grid's free cells, onto an island the goal is not on; its episode
        still needs a finite distance for its metrics. ``inf`` only when no cell reaches the goal.
        """
        d = self.distance(x, y)
        if d < math.inf:
            return d
        nearest = self._nearest_reachable()
        if nearest is None:
            return math.inf
        g, vals = self.grid, self.values
        j, i = g.world_to_cell(x, y)
        nj, ni = int(nearest[0][j, i]), int(nearest[1][j, i])
        cx, cy = g.cell_center(nj, ni)
        return float(vals[nj, ni]) + math.hypot(cx - x, cy - y)

    def _nearest_reachable(self) -> tuple[np.ndarray, np.ndarray] | None:
        """Per cell, the (row, column) of the nearest reachable cell (computed once, lazily)."""
        if self._nearest is None:
            reachable = np.isfinite(self.values)
            if reachable.any():
                _, idx = ndimage.distance_transform_edt(~reachable, return_indices=True)
                self._nearest = (idx[0], idx[1])
            else:
                self._nearest = ()
        return self._nearest or None

    def path(self, start_xy: Sequence[float], step: float | None = None, max_points: int = 20000) -> np.ndarray:
        """Shortest path from ``start_xy`` to the goal by descending the field, ``(N, 2)`` points.

        Raises:
            NoPathError: the start is not connected to the goal.
        """
        g = self.grid
        step = step or g.resolution
        x, y = float(start_xy[0]), float(start_xy[1])
        d = self.distance(x, y)
        if not math.isfinite(d):
            raise NoPathError(f"no path from {tuple(start_xy)} to goal {self.goal}")
        pts = [(x, y)]
        gy_arr, gx_arr = self._gradients()
        for _ in range(max_points):
            if math.hypot(x - self.goal[0], y - self.goal[1]) <= step * 1.5 or d <= step:
                break
            j, i = g.world_to_cell(x, y)
            gx, gy = float(gx_arr[j, i]), float(gy_arr[j, i])
            n = math.hypot(gx, gy)
            if n < 1e-9 or not math.isfinite(n):
                # on a ridge or at a boundary: step to the best neighbouring cell
                best = None
                for dj in (-1, 0, 1):
                    for di in (-1, 0, 1):
                        jj, ii = j + dj, i + di
                        if 0 <= jj < g.shape[0] and 0 <= ii < g.shape[1]:
                            v = self.values[jj, ii]
                            if best is None or v < best[0]:
                                best = (v, jj, ii)
                if best is None or not math.isfinite(best[0]):
                    break
                x, y = g.cell_center(best[1], best[2])
            else:
                x, y = self._descend(x, y, gx / n, gy / n, step)
            d = self.distance(x, y)
            pts.append((x, y))
        pts.append(self.goal)
        return np.asarray(pts, dtype=np.float64)

    def _descend(self, x: float, y: float, ux: float, uy: float, step: float) -> tuple[float, float]:
        """One step down the field along unit direction ``(ux, uy)``, pushed back onto the
        navigable area along the clearance gradient when it grazes an obstacle."""
        g = self.grid
        nx_, ny_ = x - step * ux, y - step * uy
        r = g.agent_radius
        for _ in range(4):
            c = g.clearance_at(nx_, ny_)
            if c >= r:
                break
            cgx, cgy = g.clearance_gradient(nx_, ny_)
            m = math.hypot(cgx, cgy)
            if m < 1e-9:
                break
            push = (r - c) + 0.1 * g.resolution
            nx_ += push * cgx / m
            ny_ += push * cgy / m
        return nx_, ny_

    def lookahead(self, x: float, y: float, distance: float) -> tuple[float, float]:
        """The point about ``distance`` metres further along the shortest path from ``(x, y)``
        (the goal itself when it is closer)."""
        if math.hypot(x - self.goal[0], y - self.goal[1]) <= distance:
            return self.goal
        g = self.grid
        gy_arr, gx_arr = self._gradients()
        step = g.resolution
        px, py = x, y
        travelled = 0.0
        while travelled < distance:
            j, i = g.world_to_cell(px, py)
            gx, gy = float(gx_arr[j, i]), float(gy_arr[j, i])
            n = math.hypot(gx, gy)
            if n < 1e-9 or not math.isfinite(n):
                break
            px, py = self._descend(px, py, gx / n, gy / n, step)
            travelled += step
            if math.hypot(px - self.goal[0], py - self.goal[1]) <= step:
                return self.goal
        return px, py

    def _gradients(self) -> tuple[np.ndarray, np.ndarray]:
        if not hasattr(self, "_grad"):
            finite = np.isfinite(self.values)
            if finite.all() or not finite.any():
                v = np.where(finite, self.values, 0.0)
            else:
                # extend the field into blocked cells with the nearest finite value, so that
                # the gradient next to walls points along the path, not away from the wall
                idx = ndimage.distance_transform_edt(~finite, return_distances=False, return_indices=True)
                v = self.values[tuple(idx)]
            self._grad = np.gradient(v)  # (d/dy, d/dx) per cell
        return self._grad


class NavGrid:
    """Navigable area of a scene for a disk agent, with clearance and geodesic queries.

    Args:
        floor: cells that have floor (inside the house).
        obstacle: cells touched by an obstacle between ``max_step`` and the agent height.
        origin: world ``(x, y)`` of the lower-left corner of cell ``(0, 0)``.
        resolution: cell size in metres.
        agent_radius: radius of the disk agent in metres.

    The raster geometry of mesh scenes; box scenes use the exact
    :class:`~sb3_egonav.sim.exactnav.ExactNavGrid`, which overrides the geometric queries.
    """

    #: whether clearance, motion and geodesics are exact (box scenes) or from the raster
    exact = False

    def __init__(
        self,
        floor: np.ndarray,
        obstacle: np.ndarray,
        origin: tuple[float, float],
        resolution: float,
        agent_radius: float,
    ) -> None:
        if resolution <= 0 or resolution > 0.1:
            raise ValueError(f"navigation grid resolution must be in (0, 0.1] m, got {resolution}")
        if agent_radius <= 0:
            raise ValueError(f"agent_radius must be > 0, got {agent_radius}")
        self.origin = (float(origin[0]), float(origin[1]))
        self.resolution = float(resolution)
        self.agent_radius = float(agent_radius)
        self.floor = floor.astype(bool)
        self.obstacle = obstacle.astype(bool) | ~self.floor
        # distance from each cell centre to the nearest blocked cell's boundary (metres)
        # pad with blocked cells: beyond the grid there is no floor
        padded = np.pad(~self.obstacle, 1, constant_values=False)
        edt = ndimage.distance_transform_edt(padded)[1:-1, 1:-1] * self.resolution
        self.clearance = np.maximum(edt - 0.5 * self.resolution, 0.0)
        self.free = self.clearance >= self.agent_radius
        self.shape = self.free.shape
        self._clear = self.clearance  # float64 already; alias used by the hot path
        self._islands: tuple[np.ndarray, np.ndarray] | None = None

    @classmethod
    def from_scene(
        cls,
        spec: SceneSpec,
        agent_radius: float,
        agent_height: float,
        resolution: float = 0.05,
        progress: Callable[[int, int], None] | None = None,
    ) -> NavGrid:
        """Build the grid of a scene for an agent of the given radius and height (``progress``:
        see :func:`~sb3_egonav.scenes.mesh.mesh_navigability`)."""
        floor, obstacle, origin = rasterize_scene(spec, resolution, agent_height, progress=progress)
        return cls.from_rasters(spec, floor, obstacle, origin, resolution, agent_radius)

    @classmethod
    def from_rasters(
        cls,
        spec: SceneSpec,
        floor: np.ndarray,
        obstacle: np.ndarray,
        origin: tuple[float, float],
        resolution: float,
        agent_radius: float,
    ) -> NavGrid:
        """The grid of a scene's floor and obstacle rasters (those of :func:`rasterize_scene`).

        Raises:
            ValueError: no floor, or no cell the agent fits in (the message names the scene).
        """
        if not floor.any():
            raise ValueError(f"scene {spec.scene_id!r} has no floor inside its bounds")
        grid = cls(floor, obstacle, origin, resolution, agent_radius)
        if not grid.free.any():
            raise ValueError(
                f"scene {spec.scene_id!r} has no navigable cell for an agent of radius {agent_radius} m"
            )
        return grid

    # ----------------------------------------------------------------- coordinates
    def world_to_cell(self, x: float, y: float) -> tuple[int, int]:
        """``(iy, ix)`` of the cell containing a world point, clamped to the grid."""
        ix = int((x - self.origin[0]) / self.resolution)
        iy = int((y - self.origin[1]) / self.resolution)
        return min(max(iy, 0), self.shape[0] - 1), min(max(ix, 0), self.shape[1] - 1)

    def cell_center(self, iy: int, ix: int) -> tuple[float, float]:
        """World ``(x, y)`` of a cell centre."""
        return (
            self.origin[0] + (ix + 0.5) * self.resolution,
            self.origin[1] + (iy + 0.5) * self.resolution,
        )

    # ----------------------------------------------------------------- clearance
    def clearance_at(self, x: float, y: float) -> float:
        """Bilinearly interpolated distance to the nearest obstacle (metres)."""
        fx = (x - self.origin[0]) / self.resolution - 0.5
        fy = (y - self.origin[1]) / self.resolution - 0.5
        ix = math.floor(fx)
        iy = math.floor(fy)
        ny, nx = self.shape
        if ix < 0 or iy < 0 or ix + 1 >= nx or iy + 1 >= ny:
            return 0.0
        tx = fx - ix
        ty = fy - iy
        c = self._clear
        return (1.0 - ty) * ((1.0 - tx) * c[iy, ix] + tx * c[iy, ix + 1]) + ty * (
            (1.0 - tx) * c[iy + 1, ix] + tx * c[iy + 1, ix + 1]
        )

    def is_navigable(self, x: float, y: float) -> bool:
        """Whether the disk agent centred at ``(x, y)`` touches no obstacle."""
        return self.clearance_at(x, y) >= self.agent_radius

    def sweep(self, x: float, y: float, dx: float, dy: float) -> float:
        """Fraction of the move ``(dx, dy)`` the disk makes while its clearance stays at least
        the radius (sub-steps of half a cell, the contact refined by bisection)."""
        r = self.agent_radius
        n = max(1, math.ceil(math.hypot(dx, dy) / (0.5 * self.resolution)))
        for k in range(1, n + 1):
            if self.clearance_at(x + dx * k / n, y + dy * k / n) >= r:
                continue
            lo, hi = (k - 1) / n, k / n
            for _ in range(8):
                mid = 0.5 * (lo + hi)
                if self.clearance_at(x + mid * dx, y + mid * dy) >= r:
                    lo = mid
                else:
                    hi = mid
            return lo
        return 1.0

    def contact_normal(self, x: float, y: float) -> tuple[float, float]:
        """Unit direction of the clearance gradient (away from the obstacle; zero on a ridge)."""
        gx, gy = self.clearance_gradient(x, y)
        n = math.hypot(gx, gy)
        return (gx / n, gy / n) if n > 1e-9 else (0.0, 0.0)

    def clearance_gradient(self, x: float, y: float) -> tuple[float, float]:
        """Gradient of the clearance field (points away from the nearest obstacle)."""
        h = 0.5 * self.resolution
        gx = self.clearance_at(x + h, y) - self.clearance_at(x - h, y)
        gy = self.clearance_at(x, y + h) - self.clearance_at(x, y - h)
        return gx / (2 * h), gy / (2 * h)

    # ----------------------------------------------------------------- islands
    def islands(self) -> tuple[np.ndarray, np.ndarray]:
        """Connected components of the navigable cells: ``(labels, areas_m2)``; label 0 = blocked."""
        if self._islands is None:
            labels, n = ndimage.label(self.free, structure=np.ones((3, 3), dtype=bool))
            counts = np.bincount(labels.ravel(), minlength=n + 1).astype(np.float64)
            counts[0] = 0.0
            self._islands = (labels, counts * self.resolution**2)
        return self._islands

    def island_of(self, x: float, y: float) -> int:
        """Island label at a world point (0 when not navigable)."""
        iy, ix = self.world_to_cell(x, y)
        return int(self.islands()[0][iy, ix])

    @property
    def navigable_area(self) -> float:
        """Navigable area in square metres."""
        return float(self.free.sum()) * self.resolution**2

    # ----------------------------------------------------------------- geodesic
    def geodesic_field(self, goal_xy: Sequence[float]) -> GeodesicField:
        """Geodesic distance field to ``goal_xy`` (second-order fast marching, scikit-fmm).

        Raises:
            ValueError: the goal is not navigable.
        """
        import skfmm

        gx, gy = float(goal_xy[0]), float(goal_xy[1])
        iy, ix = self.world_to_cell(gx, gy)
        if not self.free[iy, ix]:
            raise ValueError(f"goal {(gx, gy)} is not on the navigable area")
        labels = self.islands()[0]
        lab = labels[iy, ix]
        res = self.resolution
        # restrict the solve to the goal's island, inside its bounding box (+1 cell)
        ys, xs = np.nonzero(labels == lab)
        j0, j1 = max(ys.min() - 1, 0), min(ys.max() + 2, self.shape[0])
        i0, i1 = max(xs.min() - 1, 0), min(xs.max() + 2, self.shape[1])
        sub = labels[j0:j1, i0:i1] == lab
        cx = self.origin[0] + (np.arange(i0, i1) + 0.5) * res
        cy = self.origin[1] + (np.arange(j0, j1) + 0.5) * res
        r0 = 1.5 * res
        phi = np.hypot(cx[None, :] - gx, cy[:, None] - gy) - r0
        phi = np.ma.MaskedArray(phi, mask=~sub)
        d = skfmm.distance(phi, dx=res, order=2)
        out = np.full(self.shape, np.inf)
        vals = np.asarray(d.filled(np.inf), dtype=np.float64) + r0
        vals[~sub] = np.inf
        out[j0:j1, i0:i1] = vals
        # inside the seed disk the exact value is the euclidean distance
        near = np.hypot(cx[None, :] - gx, cy[:, None] - gy)
        block = out[j0:j1, i0:i1]
        seed = sub & (near <= r0)
        block[seed] = near[seed]
        return GeodesicField(self, (gx, gy), out, r0)

    def geodesic_distance(self, a: Sequence[float], b: Sequence[float]) -> float:
        """Geodesic distance between two points (``inf`` when not connected)."""
        return self.geodesic_field(b).distance(float(a[0]), float(a[1]))
