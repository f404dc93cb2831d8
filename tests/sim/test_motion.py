"""`sim.motion.move`: the agent never overlaps an obstacle, sliding vs stop, exact free motion."""

from __future__ import annotations

import math

import numpy as np
import pytest

from sb3_egonav.actions import MOVE_FORWARD, TURN_LEFT, TURN_RIGHT
from sb3_egonav.geometry import wrap_angle
from sb3_egonav.scenes import get_scene
from sb3_egonav.sim.actuation_noise import make_actuation_noise
from sb3_egonav.sim.motion import move
from sb3_egonav.sim.navgrid import NavGrid

STEP = 0.25
TURN = math.radians(10.0)


def _nominal(action: int, turn: float = TURN) -> tuple[float, float, float]:
    return {MOVE_FORWARD: (STEP, 0.0, 0.0), TURN_LEFT: (0.0, 0.0, turn), TURN_RIGHT: (0.0, 0.0, -turn)}[
        action
    ]


@pytest.mark.parametrize("sliding", [True, False], ids=["sliding", "stop"])
@pytest.mark.parametrize(
    "noise, multiplier", [("none", 1.0), ("ilqr", 1.0), ("movebase", 3.0)], ids=["noiseless", "ilqr", "movebase_x3"]
)
def test_random_walk_never_overlaps(sliding, noise, multiplier, geom_helpers):
    """3000 random steps (forward-biased, so walls are hit often) in a tiny house."""
    spec = get_scene("tiny_001")
    radius, height = 0.1, 1.5
    grid = NavGrid.from_scene(spec, radius, height, 0.05)
    model = make_actuation_noise(noise, multiplier)
    boxes = [b for b in spec.boxes if b.z_max > 0.0 and b.z_min < height]
    assert len(boxes) >= 10
    # vectorized exact point-to-oriented-rectangle distance
    centres = np.array([b.center[:2] for b in boxes])
    cos = np.cos([b.yaw for b in boxes])
    sin = np.sin([b.yaw for b in boxes])
    half = np.array([b.half_extents[:2] for b in boxes])

    def min_box_distance(x: float, y: float) -> float:
        dx, dy = x - centres[:, 0], y - centres[:, 1]
        lx, ly = cos * dx + sin * dy, -sin * dx + cos * dy
        ex = np.maximum(np.abs(lx) - half[:, 0], 0.0)
        ey = np.maximum(np.abs(ly) - half[:, 1], 0.0)
        return float(np.min(np.hypot(ex, ey)))

    # spot-check the vectorized form against the scalar helper
    for b in boxes[:3]:
        assert geom_helpers["point_box_distance"](1.0, 1.0, b) >= min_box_distance(1.0, 1.0) - 1e-12

    rng = np.random.default_rng(123)
    free = np.argwhere(grid.free)
    iy, ix = free[rng.integers(len(free))]
    pose = (*grid.cell_center(int(iy), int(ix)), float(rng.uniform(-math.pi, math.pi)))
    collisions = 0
    min_gap = math.inf
    for _ in range(3000):
        a = int(rng.choice([MOVE_FORWARD, TURN_LEFT, TURN_RIGHT], p=[0.7, 0.15, 0.15]))
        delta = model.sample(a, STEP, TURN, rng) if model is not None else _nominal(a)
        pose, collided = move(grid, pose, delta, sliding)
        collisions += collided
        x, y, yaw = pose
        gap = min_box_distance(x, y)
        min_gap = min(min_gap, gap)
        assert gap >= radius - 1e-6, f"agent at {pose} overlaps a box (gap {gap:.4f} m)"
        assert geom_helpers["disk_in_floor"](x, y, radius - 1e-6, spec.floor_regions), pose
        assert grid.is_navigable(x, y)
        assert -math.pi < yaw <= math.pi
    assert collisions > 100  # the walk did test the collision handling
    assert min_gap < radius + 0.05  # and came close to obstacles


@pytest.fixture
def big_room(room_factory) -> NavGrid:
    return NavGrid.from_scene(room_factory((10.0, 10.0)), 0.1, 1.5, 0.05)


def test_sliding_along_wall_at_45_degrees(big_room):
    # top wall at y = 10: centre may go up to y = 9.9; heading 45 degrees into it
    pose = (5.0, 9.75, math.pi / 4)
    xs = [pose[0]]
    for _ in range(4):
        pose, collided = move(big_room, pose, (STEP, 0.0, 0.0), sliding=True)
        assert collided
        assert pose[1] <= 9.9 + 1e-9
        assert pose[2] == pytest.approx(math.pi / 4)
        xs.append(pose[0])
    # after reaching the wall every step advances by the tangential part, step * cos(45)
    advances = np.diff(xs)
    assert advances[0] > 0.15
    np.testing.assert_allclose(advances[1:], STEP * math.cos(math.pi / 4), rtol=0.02)
    assert pose[1] > 9.85  # it slides along the wall, not away from it


def test_stop_mode_does_not_slide(big_room):
    pose = (5.0, 9.75, math.pi / 4)
    first, collided = move(big_room, pose, (STEP, 0.0, 0.0), sliding=False)
    assert collided
    dx, dy = first[0] - pose[0], first[1] - pose[1]
    # stopped on the commanded straight line, short of the commanded end, at the contact
    assert dx == pytest.approx(dy, abs=1e-9)
    assert 0.1 < math.hypot(dx, dy) < STEP
    assert first[1] == pytest.approx(9.9, abs=0.01)
    again, collided = move(big_room, first, (STEP, 0.0, 0.0), sliding=False)
    assert collided
    assert again[:2] == pytest.approx(first[:2], abs=1e-6)  # pushing on does not move it


def test_blocked_head_on_both_modes(big_room):
    for sliding in (True, False):
        pose = (5.0, 9.85, math.pi / 2)
        new, collided = move(big_room, pose, (STEP, 0.0, 0.0), sliding)
        assert collided
        assert new[0] == pytest.approx(5.0, abs=1e-6)  # no sideways escape head-on
        assert new[1] <= 9.9 + 1e-9


def test_turn_never_collides_and_rotation_always_applies(big_room):
    pose = (5.0, 9.9, 0.3)  # touching the wall
    new, collided = move(big_room, pose, (0.0, 0.0, 2.0), sliding=False)
    assert not collided
    assert new == (5.0, 9.9, pytest.approx(2.3))
    new, collided = move(big_room, (5.0, 9.85, math.pi / 2), (STEP, 0.0, 0.5), sliding=True)
    assert collided and new[2] == pytest.approx(math.pi / 2 + 0.5)


def test_free_space_motion_is_exact(room_factory):
    """A long noiseless run (forward and turn moves) equals the analytic pose to 1e-9."""
    grid = NavGrid.from_scene(room_factory((20.0, 20.0)), 0.1, 1.5, 0.05)
    start = (10.0, 10.0, 0.3)
    pose = start
    # squares of 4 x 1 m: 4 forward moves, then nine 10-degree left turns; plus right turns
    pattern = ([MOVE_FORWARD] * 4 + [TURN_LEFT] * 9) * 4 + [TURN_RIGHT] * 3
    x, y = start[0], start[1]
    k = 0  # net number of left turns
    n_steps = 0
    while n_steps < 3000:
        for a in pattern:
            pose, collided = move(grid, pose, _nominal(a), sliding=True)
            assert not collided
            if a == MOVE_FORWARD:
                yaw = start[2] + k * TURN
                x += STEP * math.cos(yaw)
                y += STEP * math.sin(yaw)
            else:
                k += 1 if a == TURN_LEFT else -1
            n_steps += 1
            assert pose[0] == pytest.approx(x, abs=1e-9)
            assert pose[1] == pytest.approx(y, abs=1e-9)
            assert wrap_angle(pose[2] - (start[2] + k * TURN)) == pytest.approx(0.0, abs=1e-9)
    assert n_steps >= 3000
    assert k == (36 - 3) * (n_steps // len(pattern))  # the analytic model did see every turn
    # a forward step in free space is exactly the step
    p1, c = move(grid, (3.0, 4.0, 1.0), (STEP, 0.0, 0.0), sliding=False)
    assert not c
    assert math.hypot(p1[0] - 3.0, p1[1] - 4.0) == pytest.approx(STEP, abs=1e-12)


def test_zero_motion_is_not_a_collision(big_room):
    pose, collided = move(big_room, (5.0, 5.0, 0.0), (0.0, 0.0, 0.0), sliding=True)
    assert pose == (5.0, 5.0, 0.0) and not collided
