"""Tests of the classic baseline's depth-to-obstacle mapper (synthetic depth, no simulator)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from sb3_egonav.agents.classic.mapper import ObstacleMapper, scaled_obstacle_threshold
from sb3_egonav.sim.camera import camera_rays

HALF = 2.0  # the room spans [-2, 2] x [-2, 2]
CEILING = 2.6


def _intrinsics(width: int, height: int, hfov: float) -> tuple[float, float, float, float]:
    fx = (width / 2.0) / math.tan(math.radians(hfov) / 2.0)
    return fx, fx, (width - 1) / 2.0, (height - 1) / 2.0


def room_depth(pose, width, height, hfov, camera_height, tilt, max_depth=10.0) -> np.ndarray:
    """Normalized z-depth of a square room (walls, floor, ceiling) by ray-plane intersection."""
    rays = camera_rays(width, height, _intrinsics(width, height, hfov), tilt)  # per unit z-depth
    c, s = math.cos(pose[2]), math.sin(pose[2])
    dx = c * rays[:, 0] - s * rays[:, 1]
    dy = s * rays[:, 0] + c * rays[:, 1]
    dz = rays[:, 2]
    origin = (pose[0], pose[1], camera_height)
    t = np.full(rays.shape[0], np.inf)
    with np.errstate(divide="ignore", invalid="ignore"):
        for comp, o in ((dx, origin[0]), (dy, origin[1])):
            for wall in (-HALF, HALF):
                tw = (wall - o) / comp
                t = np.where((tw > 0) & (tw < t), tw, t)
        for plane in (0.0, CEILING):
            tp = (plane - origin[2]) / dz
            t = np.where((tp > 0) & (tp < t), tp, t)
    return (np.clip(t, 0.0, max_depth) / max_depth).reshape(1, height, width).astype(np.float32)


def _map_room(width, height, hfov, camera_height, tilt, pose_xy=(0.3, -0.2)):
    mapper = ObstacleMapper(
        width, height, _intrinsics(width, height, hfov), camera_height, tilt, 0.0, 10.0
    )
    for k in range(12):  # look around on the spot
        pose = (pose_xy[0], pose_xy[1], 0.4 + k * math.pi / 6)
        mapper.update(room_depth(pose, width, height, hfov, camera_height, tilt), pose)
    iy, ix = np.nonzero(mapper.obstacles)
    centres = np.stack([mapper.origin[0] + (ix + 0.5) * 0.1, mapper.origin[1] + (iy + 0.5) * 0.1], 1)
    return mapper, centres


@pytest.mark.parametrize(
    "width,height,hfov,camera_height,tilt",
    [(64, 64, 90.0, 1.25, 0.0), (128, 72, 70.0, 0.88, 0.0), (128, 72, 70.0, 0.88, -20.0)],
)
def test_walls_are_marked_where_they_are(width, height, hfov, camera_height, tilt):
    mapper, centres = _map_room(width, height, hfov, camera_height, tilt)
    assert len(centres) > 40
    # every obstacle lies on a wall (cell centre within one cell of the wall plane)
    dist_to_wall = HALF - np.max(np.abs(centres), axis=1)
    assert np.all(np.abs(dist_to_wall) <= 0.1 + 1e-9), dist_to_wall.min()
    # every wall is seen and marked along most of its length
    for axis in (0, 1):
        for sign in (-1.0, 1.0):
            on_wall = centres[np.abs(centres[:, axis] - sign * HALF) <= 0.1]
            along = np.unique(np.round(on_wall[:, 1 - axis], 1))
            assert len(along) >= 25, (axis, sign, len(along))
    # free space stays free: no obstacle strictly inside the room
    inner = mapper.obstacles.copy()
    ix0, iy0 = mapper.world_to_cell((-HALF + 0.15, -HALF + 0.15))
    ix1, iy1 = mapper.world_to_cell((HALF - 0.15, HALF - 0.15))
    assert not inner[iy0 : iy1 + 1, ix0 : ix1 + 1].any()


def test_map_frame_follows_the_pose():
    """The same room seen from a shifted pose estimate gives a shifted map."""
    w, h = 64, 64
    mapper = ObstacleMapper(w, h, _intrinsics(w, h, 90.0), 1.25)
    pose = (0.0, 0.0, 0.0)
    mapper.update(room_depth(pose, w, h, 90.0, 1.25, 0.0), (1.0, 0.0, 0.0))  # estimate off by 1 m
    iy, ix = np.nonzero(mapper.obstacles)
    x = mapper.origin[0] + (ix + 0.5) * 0.1
    assert len(x) > 5 and np.all(np.abs(x - (HALF + 1.0)) <= 0.1 + 1e-9)


def test_far_and_low_points_are_ignored():
    w, h = 64, 64
    mapper = ObstacleMapper(w, h, _intrinsics(w, h, 90.0), 1.25, depth_range=(0.1, 1.0))
    mapper.update(room_depth((0.0, 0.0, 0.0), w, h, 90.0, 1.25, 0.0), (0.0, 0.0, 0.0))
    assert not mapper.obstacles.any()  # walls are 2 m away, beyond the 1 m range
    # looking steeply down the camera sees only the floor (and the foot of the walls)
    down = ObstacleMapper(w, h, _intrinsics(w, h, 90.0), 1.25, camera_tilt=-79.0)
    down.update(room_depth((0.0, 0.0, 0.0), w, h, 90.0, 1.25, -79.0), (0.0, 0.0, 0.0))
    assert down.counts.max() == 0
    # a band that includes the floor marks it
    low = ObstacleMapper(w, h, _intrinsics(w, h, 90.0), 1.25, camera_tilt=-79.0, height_band=(-0.1, 1.0), obstacle_threshold=2)
    low.update(room_depth((0.0, 0.0, 0.0), w, h, 90.0, 1.25, -79.0), (0.0, 0.0, 0.0))
    assert low.obstacles.any()


def test_scaled_threshold():
    assert scaled_obstacle_threshold(128.0, 128.0) == 128  # the paper's camera
    assert scaled_obstacle_threshold(32.0, 32.0) == 8  # 64x64, 90 degrees
    assert scaled_obstacle_threshold(4.0, 4.0) == 2  # floor
    assert ObstacleMapper(64, 64, _intrinsics(64, 64, 90.0), 1.25).obstacle_threshold == 8


def test_map_grows_near_its_border():
    w, h = 64, 64
    mapper = ObstacleMapper(w, h, _intrinsics(w, h, 90.0), 1.25, map_size=64)
    pose = (9.0, -7.0, 0.0)  # beyond the initial 6.4 m map
    mapper.update(room_depth((0.0, 0.0, 0.0), w, h, 90.0, 1.25, 0.0), pose)
    ix, iy = mapper.world_to_cell(pose[:2])
    assert 0 <= ix < mapper.shape[1] and 0 <= iy < mapper.shape[0]
    assert mapper.obstacles.any()


@pytest.mark.parametrize(
    "kwargs,match",
    [
        ({"intrinsics": (0.0, 32.0, 31.5, 31.5)}, "fx, fy > 0"),
        ({"intrinsics": (32.0, 32.0)}, "four numbers"),
        ({"camera_height": -1.0}, "camera_height"),
        ({"camera_tilt": 95.0}, "camera_tilt"),
        ({"depth_range": (4.0, 0.1)}, "depth_range"),
        ({"height_band": (1.0, 0.3)}, "height_band"),
        ({"cell_size": 0.0}, "cell_size"),
        ({"map_size": 4}, "map_size"),
        ({"obstacle_threshold": 0}, "obstacle_threshold"),
        ({"min_depth": 5.0, "max_depth": 1.0}, "min_depth"),
    ],
)
def test_bad_configuration_is_rejected(kwargs, match):
    args = dict(width=64, height=64, intrinsics=_intrinsics(64, 64, 90.0), camera_height=1.25)
    args.update(kwargs)
    with pytest.raises(ValueError, match=match):
        ObstacleMapper(**args)


def test_wrong_depth_size_is_rejected():
    mapper = ObstacleMapper(64, 64, _intrinsics(64, 64, 90.0), 1.25)
    with pytest.raises(ValueError, match="expected 64x64"):
        mapper.update(np.zeros((1, 32, 32), np.float32), (0.0, 0.0, 0.0))
    with pytest.raises(ValueError, match="finite"):
        mapper.update(np.zeros((1, 64, 64), np.float32), (float("nan"), 0.0, 0.0))
