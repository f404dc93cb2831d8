"""Depth-to-obstacle mapping of the classic baseline.

Each depth frame becomes an egocentric point cloud (depth between ``depth_range``), is moved
into the map frame with the current pose estimate, and the points whose height above the floor
lies within ``height_band`` times the camera height are counted per 2-D grid cell. As in the
reference pipeline of Mishkin et al. (2019) that the paper used, the map keeps for every cell
the *largest per-frame count* seen so far, and a cell is an obstacle once that count reaches
the obstacle threshold.

Scaling the obstacle threshold
------------------------------
The paper's threshold of 128 points per 0.1 m cell was set for Habitat's 256x256 depth at
90 degrees hfov (focal length 128 px) and a height band of 0.7 x 1.25 m. A wall patch one
cell wide and one band high seen at range ``r`` covers about
``(cell * fx / r) * (band * fy / r)`` pixels, so the paper's threshold marks walls out to
about 3.35 m. :func:`scaled_obstacle_threshold` keeps that range for any camera by scaling
128 by ``(fx * fy) / 128**2`` (the pixel density; at equal hfov this is the pixel count
ratio ``W * H / 256**2``), by ``cell / 0.1`` and by ``band / 0.875``, and never goes below
``minimum`` (2 points). At 64x64 and 90 degrees in the ``habitat2019`` preset this gives 8.

Frames: agent x forward, y left, z up with the floor at z = 0; the map frame is the episode's
start frame (the frame of the localization wrapper's ``pose_estimate``); grid arrays are
indexed ``[row = iy, col = ix]`` like the simulator's navigation grid.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np

from sb3_egonav.sim.camera import camera_rays, check_intrinsics, depth_to_points

__all__ = [
    "PAPER_OBSTACLE_THRESHOLD",
    "scaled_obstacle_threshold",
    "ObstacleMapper",
]

#: Obstacle threshold of the paper (points per 0.1 m cell at 256x256, 90 degrees hfov).
PAPER_OBSTACLE_THRESHOLD = 128
_PAPER_FOCAL = 128.0  # 256 px at 90 degrees hfov
_PAPER_CELL = 0.1
_PAPER_BAND = 0.7 * 1.25
#: Largest map side in cells the mapper grows to (bounds the memory of a runaway pose).
MAX_MAP_CELLS = 4096


def scaled_obstacle_threshold(
    fx: float,
    fy: float,
    cell_size: float = 0.1,
    band_height: float = _PAPER_BAND,
    minimum: int = 2,
) -> int:
    """The paper's 128-point obstacle threshold scaled to another camera, cell and band.

    See the module docstring for the derivation.

    Args:
        fx: Horizontal focal length in pixels.
        fy: Vertical focal length in pixels.
        cell_size: Map cell side in metres.
        band_height: Height of the obstacle band in metres.
        minimum: Lower bound of the result.

    Returns:
        The threshold in points per cell per frame.
    """
    if fx <= 0 or fy <= 0 or cell_size <= 0 or band_height <= 0:
        raise ValueError("fx, fy, cell_size and band_height must be positive")
    scale = (fx * fy) / _PAPER_FOCAL**2 * (cell_size / _PAPER_CELL) * (band_height / _PAPER_BAND)
    return max(int(minimum), int(round(PAPER_OBSTACLE_THRESHOLD * scale)))


class ObstacleMapper:
    """A 2-D obstacle map built from depth frames and pose estimates.

    Args:
        width: Depth image width in pixels.
        height: Depth image height in pixels.
        intrinsics: ``(fx, fy, cx, cy)`` in pixels.
        camera_height: Camera height above the floor in metres.
        camera_tilt: Camera pitch in degrees (negative looks down).
        min_depth: Depth that the normalized observation value 0 stands for (metres).
        max_depth: Depth that the normalized observation value 1 stands for (metres).
        depth_range: Depths kept for mapping in metres (paper: 0.1 to 4 m).
        height_band: Heights kept, as fractions of the camera height (paper: 0.3 to 1.0).
            Obstacles lower than ``height_band[0] * camera_height`` are not seen.
        cell_size: Side of a map cell in metres (paper: 0.1).
        map_size: Initial side of the square map in cells (paper: 400), centred on the start;
            the map grows when the agent gets near its border.
        obstacle_threshold: Points per cell per frame that make an obstacle; ``None`` scales
            the paper's 128 with :func:`scaled_obstacle_threshold`.
    """

    def __init__(
        self,
        width: int,
        height: int,
        intrinsics: Sequence[float],
        camera_height: float,
        camera_tilt: float = 0.0,
        min_depth: float = 0.0,
        max_depth: float = 10.0,
        depth_range: tuple[float, float] = (0.1, 4.0),
        height_band: tuple[float, float] = (0.3, 1.0),
        cell_size: float = 0.1,
        map_size: int = 400,
        obstacle_threshold: int | None = None,
    ) -> None:
        fx, fy, _, _ = check_intrinsics(intrinsics)
        if not (camera_height > 0.0 and math.isfinite(camera_height)):
            raise ValueError(f"camera_height must be a positive number of metres, got {camera_height}")
        if not -90.0 < float(camera_tilt) < 90.0:
            raise ValueError(f"camera_tilt must be in (-90, 90) degrees, got {camera_tilt}")
        if not (0.0 <= min_depth < max_depth):
            raise ValueError(f"need 0 <= min_depth < max_depth, got {min_depth}, {max_depth}")
        lo, hi = (float(v) for v in depth_range)
        if not 0.0 <= lo < hi:
            raise ValueError(f"depth_range must be (lo, hi) with 0 <= lo < hi, got {depth_range}")
        hlo, hhi = (float(v) for v in height_band)
        if not hlo < hhi:
            raise ValueError(f"height_band must be (lo, hi) with lo < hi, got {height_band}")
        if not cell_size > 0.0:
            raise ValueError(f"cell_size must be positive, got {cell_size}")
        if int(map_size) < 16 or int(map_size) > MAX_MAP_CELLS:
            raise ValueError(f"map_size must be in [16, {MAX_MAP_CELLS}] cells, got {map_size}")
        if obstacle_threshold is not None and int(obstacle_threshold) < 1:
            raise ValueError(f"obstacle_threshold must be >= 1, got {obstacle_threshold}")
        self.width, self.height = int(width), int(height)
        self.camera_height = float(camera_height)
        self.min_depth, self.max_depth = float(min_depth), float(max_depth)
        self.depth_range = (lo, hi)
        self.height_limits = (hlo * self.camera_height, hhi * self.camera_height)
        self.cell_size = float(cell_size)
        self.initial_size = int(map_size)
        self.rays = camera_rays(self.width, self.height, intrinsics, camera_tilt)
        band = self.height_limits[1] - self.height_limits[0]
        self.obstacle_threshold = (
            int(obstacle_threshold)
            if obstacle_threshold is not None
            else scaled_obstacle_threshold(fx, fy, self.cell_size, band)
        )
        self.reset()

    # ------------------------------------------------------------------ state
    def reset(self) -> None:
        """Forget the map (start of an episode)."""
        n = self.initial_size
        self.counts = np.zeros((n, n), dtype=np.int32)
        self.origin = np.array([-0.5 * n * self.cell_size, -0.5 * n * self.cell_size])
        self.obstacles = np.zeros((n, n), dtype=bool)
        #: Incremented whenever the obstacle set or the grid changes (planner cache key).
        self.version = 0

    @property
    def shape(self) -> tuple[int, int]:
        """``(rows, cols)`` of the grid."""
        return self.counts.shape  # type: ignore[return-value]

    def world_to_cell(self, xy: Sequence[float]) -> tuple[int, int]:
        """``(ix, iy)`` of the cell holding a map-frame point (may lie outside the grid)."""
        return (
            int(math.floor((float(xy[0]) - self.origin[0]) / self.cell_size)),
            int(math.floor((float(xy[1]) - self.origin[1]) / self.cell_size)),
        )

    def ensure_contains(self, xy_min: Sequence[float], xy_max: Sequence[float]) -> None:
        """Grow the grid so the box ``[xy_min, xy_max]`` (map frame, metres) lies inside it."""
        rows, cols = self.shape
        ix0, iy0 = self.world_to_cell(xy_min)
        ix1, iy1 = self.world_to_cell(xy_max)
        step = max(16, self.initial_size // 4)
        left = step * math.ceil(-ix0 / step) if ix0 < 0 else 0
        bottom = step * math.ceil(-iy0 / step) if iy0 < 0 else 0
        right = step * math.ceil((ix1 - cols + 1) / step) if ix1 >= cols else 0
        top = step * math.ceil((iy1 - rows + 1) / step) if iy1 >= rows else 0
        if not (left or bottom or right or top):
            return
        if max(rows + bottom + top, cols + left + right) > MAX_MAP_CELLS:
            raise ValueError(
                f"the map would exceed {MAX_MAP_CELLS} cells per side to hold {xy_min}..{xy_max};"
                " the pose estimate has run away"
            )
        self.counts = np.pad(self.counts, ((bottom, top), (left, right)))
        self.obstacles = np.pad(self.obstacles, ((bottom, top), (left, right)))
        self.origin = self.origin - np.array([left, bottom]) * self.cell_size
        self.version += 1

    # ----------------------------------------------------------------- update
    def depth_to_metres(self, depth: np.ndarray) -> np.ndarray:
        """Metric depth of the env's normalized depth observation (values in [0, 1])."""
        d = np.asarray(depth, dtype=np.float64)
        if d.size != self.width * self.height:
            raise ValueError(
                f"depth observation has shape {d.shape}, expected {self.height}x{self.width} pixels"
            )
        return self.min_depth + d * (self.max_depth - self.min_depth)

    def frame_points(self, depth_m: np.ndarray, pose: Sequence[float]) -> np.ndarray:
        """Map-frame ``(N, 2)`` points of one frame that fall in the obstacle height band."""
        pts = depth_to_points(depth_m, self.rays, self.camera_height, self.depth_range)
        band = (pts[:, 2] >= self.height_limits[0]) & (pts[:, 2] <= self.height_limits[1])
        pts = pts[band]
        x, y, yaw = float(pose[0]), float(pose[1]), float(pose[2])
        c, s = math.cos(yaw), math.sin(yaw)
        return np.stack([x + c * pts[:, 0] - s * pts[:, 1], y + s * pts[:, 0] + c * pts[:, 1]], 1)

    def update(self, depth: np.ndarray, pose: Sequence[float], normalized: bool = True) -> int:
        """Add one depth frame seen from ``pose`` (map frame ``(x, y, yaw)``).

        Args:
            depth: Depth image (``(1, H, W)`` or ``(H, W)``), normalized like the env's
                observation when ``normalized`` else in metres.
            pose: Pose estimate of the agent in the map frame.
            normalized: Whether ``depth`` is the env's [0, 1] observation.

        Returns:
            The number of cells that became obstacles with this frame.
        """
        depth_m = self.depth_to_metres(depth) if normalized else np.asarray(depth, np.float64)
        reach = self.depth_range[1] / max(math.cos(math.radians(60.0)), 1e-3) + self.cell_size
        x, y = float(pose[0]), float(pose[1])
        if not (math.isfinite(x) and math.isfinite(y) and math.isfinite(float(pose[2]))):
            raise ValueError(f"pose estimate must be finite, got {tuple(pose)}")
        self.ensure_contains((x - reach, y - reach), (x + reach, y + reach))
        xy = self.frame_points(depth_m, pose)
        if xy.shape[0] == 0:
            return 0
        rows, cols = self.shape
        ix = np.floor((xy[:, 0] - self.origin[0]) / self.cell_size).astype(np.int64)
        iy = np.floor((xy[:, 1] - self.origin[1]) / self.cell_size).astype(np.int64)
        inside = (ix >= 0) & (ix < cols) & (iy >= 0) & (iy < rows)
        flat_idx = iy[inside] * cols + ix[inside]
        cells, n = np.unique(flat_idx, return_counts=True)
        flat = self.counts.reshape(-1)
        flat[cells] = np.maximum(flat[cells], n.astype(np.int32))
        hit = cells[flat[cells] >= self.obstacle_threshold]
        obs_flat = self.obstacles.reshape(-1)
        new = hit[~obs_flat[hit]]
        if new.size:
            obs_flat[new] = True
            self.version += 1
        return int(new.size)

    def mark_obstacle(self, xy: Sequence[float]) -> bool:
        """Mark the cell holding map-frame point ``xy`` as an obstacle; True if it was free."""
        self.ensure_contains(xy, xy)
        ix, iy = self.world_to_cell(xy)
        if self.obstacles[iy, ix]:
            return False
        self.obstacles[iy, ix] = True
        self.counts[iy, ix] = max(int(self.counts[iy, ix]), self.obstacle_threshold)
        self.version += 1
        return True
