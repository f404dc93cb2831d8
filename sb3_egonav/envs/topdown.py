"""Top-down map images and the ``rgb_array`` frame of the env (numpy only, no matplotlib)."""

from __future__ import annotations

import math
from typing import TYPE_CHECKING

import numpy as np

if TYPE_CHECKING:  # pragma: no cover
    from sb3_egonav.envs.pointnav import PointNavEnv

__all__ = ["topdown_map", "compose_frame", "depth_to_rgb"]

_FREE = np.array([235, 235, 230], np.uint8)
_FLOOR = np.array([190, 190, 185], np.uint8)
_WALL = np.array([70, 70, 75], np.uint8)


def _draw_disk(img: np.ndarray, cx: float, cy: float, r: float, color) -> None:
    h, w = img.shape[:2]
    y0, y1 = max(int(cy - r), 0), min(int(cy + r) + 1, h)
    x0, x1 = max(int(cx - r), 0), min(int(cx + r) + 1, w)
    if y0 >= y1 or x0 >= x1:
        return
    yy, xx = np.mgrid[y0:y1, x0:x1]
    m = (yy - cy) ** 2 + (xx - cx) ** 2 <= r * r
    img[y0:y1, x0:x1][m] = color


def _draw_polyline(img: np.ndarray, pts: np.ndarray, color, thickness: int = 1) -> None:
    if len(pts) < 2:
        return
    h, w = img.shape[:2]
    for (x0, y0), (x1, y1) in zip(pts[:-1], pts[1:]):
        n = int(max(abs(x1 - x0), abs(y1 - y0))) + 1
        xs = np.linspace(x0, x1, n + 1)
        ys = np.linspace(y0, y1, n + 1)
        for dx in range(-(thickness // 2), thickness // 2 + 1):
            for dy in range(-(thickness // 2), thickness // 2 + 1):
                xi = np.clip(np.round(xs).astype(int) + dx, 0, w - 1)
                yi = np.clip(np.round(ys).astype(int) + dy, 0, h - 1)
                img[yi, xi] = color


def topdown_map(env: PointNavEnv, size: int = 256, trajectory: bool = True) -> np.ndarray:
    """Top-down map of the current episode: navigable area, walls, shortest path (green),
    trajectory so far (blue), goal (red) and agent (orange, with a heading tick). ``uint8 (S, S, 3)``.
    """
    grid = env.navgrid
    ny, nx = grid.shape
    base = np.where(grid.free[..., None], _FREE, np.where(grid.floor[..., None], _FLOOR, _WALL))
    base = np.where((grid.obstacle & grid.floor)[..., None], _WALL, base).astype(np.uint8)
    scale = size / max(nx, ny)
    hs, ws = max(int(ny * scale), 1), max(int(nx * scale), 1)
    rows = np.minimum((np.arange(hs) / scale).astype(int), ny - 1)
    cols = np.minimum((np.arange(ws) / scale).astype(int), nx - 1)
    img = base[rows][:, cols][::-1].copy()  # north up

    def to_px(xy: np.ndarray) -> np.ndarray:
        xy = np.atleast_2d(np.asarray(xy, dtype=np.float64))
        px = (xy[:, 0] - grid.origin[0]) / grid.resolution * scale
        py = hs - (xy[:, 1] - grid.origin[1]) / grid.resolution * scale
        return np.stack([px, py], axis=1)

    _draw_polyline(img, to_px(env.shortest_path()), (40, 170, 60), 2)
    if trajectory:
        _draw_polyline(img, to_px(np.array([p[:2] for p in env.trajectory])), (40, 90, 220), 2)
    g = to_px(env.goal)[0]
    _draw_disk(img, g[0], g[1], max(3.0, env.config.success_distance / grid.resolution * scale), (220, 40, 40))
    a = to_px(env.pose[:2])[0]
    r = max(3.0, env.config.agent_radius / grid.resolution * scale)
    _draw_disk(img, a[0], a[1], r, (250, 150, 20))
    tip = a + 2.0 * r * np.array([math.cos(env.pose[2]), -math.sin(env.pose[2])])
    _draw_polyline(img, np.stack([a, tip]), (120, 60, 0), 2)
    out = np.full((size, size, 3), 255, np.uint8)
    out[: img.shape[0], : img.shape[1]] = img[:size, :size]
    return out


def depth_to_rgb(depth01: np.ndarray) -> np.ndarray:
    """Colour-map a ``[0, 1]`` depth image (H, W) to ``uint8 (H, W, 3)`` (near bright, far dark)."""
    d = np.clip(np.asarray(depth01, dtype=np.float32), 0.0, 1.0)
    v = (255 * (1.0 - d) ** 1.5).astype(np.uint8)
    return np.stack([v, v, (0.6 * v + 60).astype(np.uint8)], axis=-1)


def _resize_nearest(img: np.ndarray, h: int, w: int) -> np.ndarray:
    rows = np.minimum((np.arange(h) * img.shape[0] / h).astype(int), img.shape[0] - 1)
    cols = np.minimum((np.arange(w) * img.shape[1] / w).astype(int), img.shape[1] - 1)
    return img[rows][:, cols]


def compose_frame(env: PointNavEnv, size: int = 256) -> np.ndarray:
    """The env's ``rgb_array`` frame: egocentric view(s) on the left, top-down map on the right."""
    cfg = env.config
    depth01 = (np.clip(env._last_depth_m, cfg.min_depth, cfg.max_depth) - cfg.min_depth) / (
        cfg.max_depth - cfg.min_depth
    )
    views = [depth_to_rgb(depth01)]
    if env._last_rgb is not None:
        views.insert(0, env._last_rgb)
    tile_h = size // len(views)
    tile_w = int(round(tile_h * cfg.width / cfg.height))
    tiles = [_resize_nearest(v, tile_h, tile_w) for v in views]
    left = np.concatenate(tiles, axis=0)
    left = np.pad(left, ((0, size - left.shape[0]), (0, 0), (0, 0)), constant_values=255)
    return np.concatenate([left, topdown_map(env, size)], axis=1)
