"""Frames, egomotion and goal updates of `sb3_egonav.geometry`, checked against 4x4 matrices."""

from __future__ import annotations

import math

import numpy as np
import pytest

from sb3_egonav import geometry as G


def _mat(x: float, y: float, yaw: float) -> np.ndarray:
    """Independent ``T_agent->world`` of a 2-D pose (rotation about +z, then translation)."""
    c, s = np.cos(yaw), np.sin(yaw)
    T = np.eye(4)
    T[:2, :2] = [[c, -s], [s, c]]
    T[0, 3], T[1, 3] = x, y
    return T


def _random_poses(rng: np.random.Generator, n: int) -> np.ndarray:
    return np.column_stack(
        [rng.uniform(-20, 20, n), rng.uniform(-20, 20, n), rng.uniform(-3 * math.pi, 3 * math.pi, n)]
    )


def test_egomotion_matches_matrix_formula():
    rng = np.random.default_rng(0)
    for src, tgt in zip(_random_poses(rng, 200), _random_poses(rng, 200)):
        rel = np.linalg.inv(_mat(*src)) @ _mat(*tgt)
        dx, dy, dz, dyaw = G.egomotion(src, tgt)
        assert dx == pytest.approx(rel[0, 3], abs=1e-9)
        assert dy == pytest.approx(rel[1, 3], abs=1e-9)
        assert dz == 0.0
        assert dyaw == pytest.approx(math.atan2(rel[1, 0], rel[0, 0]), abs=1e-9)
        np.testing.assert_allclose(G.egomotion_matrix((dx, dy, dz, dyaw)), rel, atol=1e-9)


def test_egomotion_of_known_step():
    # facing +y, the target 1 m further along +y and 0.5 m along -x (to the agent's left)
    dx, dy, _, dyaw = G.egomotion((2.0, 3.0, math.pi / 2), (1.5, 4.0, math.pi))
    assert (dx, dy, dyaw) == pytest.approx((1.0, 0.5, math.pi / 2), abs=1e-12)


def test_pose_matrix_round_trip():
    rng = np.random.default_rng(1)
    for pose in _random_poses(rng, 50):
        np.testing.assert_allclose(G.pose_to_matrix(pose), _mat(*pose), atol=1e-12)
        x, y, yaw = G.matrix_to_pose(G.pose_to_matrix(pose))
        assert (x, y) == pytest.approx(tuple(pose[:2]), abs=1e-12)
        assert G.wrap_angle(yaw - pose[2]) == pytest.approx(0.0, abs=1e-12)


def test_compose_egomotion_round_trip():
    rng = np.random.default_rng(2)
    for src, tgt in zip(_random_poses(rng, 200), _random_poses(rng, 200)):
        back = G.compose(src, G.egomotion(src, tgt))
        assert back[:2] == pytest.approx(tuple(tgt[:2]), abs=1e-9)
        assert G.wrap_angle(back[2] - tgt[2]) == pytest.approx(0.0, abs=1e-9)
        # and the other way round: the egomotion of a composed pose is the delta
        delta = (rng.uniform(-1, 1), rng.uniform(-1, 1), 0.0, rng.uniform(-3, 3))
        dx, dy, _, dyaw = G.egomotion(src, G.compose(src, delta))
        assert (dx, dy, dyaw) == pytest.approx((delta[0], delta[1], delta[3]), abs=1e-9)


def test_apply_egomotion_to_goal_equals_world_transform():
    rng = np.random.default_rng(3)
    for prev, new in zip(_random_poses(rng, 200), _random_poses(rng, 200)):
        goal_world = rng.uniform(-20, 20, 2)
        g_prev = G.world_to_agent(prev, goal_world)
        g_new = G.apply_egomotion_to_goal(g_prev, G.egomotion(prev, new))
        # independent: the world goal in the new frame by the inverse matrix
        expect = np.linalg.inv(_mat(*new)) @ np.array([goal_world[0], goal_world[1], 0.0, 1.0])
        assert g_new == pytest.approx(tuple(expect[:2]), abs=1e-9)
        assert G.world_to_agent(new, goal_world) == pytest.approx(tuple(expect[:2]), abs=1e-9)


def test_world_agent_round_trip():
    rng = np.random.default_rng(4)
    for pose in _random_poses(rng, 100):
        p = rng.uniform(-10, 10, 2)
        assert G.agent_to_world(pose, G.world_to_agent(pose, p)) == pytest.approx(tuple(p), abs=1e-9)


@pytest.mark.parametrize(
    "angle, expected",
    [
        (0.0, 0.0),
        (math.pi, math.pi),
        (-math.pi, math.pi),
        (3 * math.pi, math.pi),
        (2 * math.pi, 0.0),
        (-2.5 * math.pi, -0.5 * math.pi),
        (7.0, 7.0 - 2 * math.pi),
    ],
)
def test_wrap_angle_values(angle, expected):
    assert G.wrap_angle(angle) == pytest.approx(expected, abs=1e-12)


def test_wrap_angle_range_and_equivalence():
    rng = np.random.default_rng(5)
    for a in np.concatenate([rng.uniform(-100, 100, 2000), np.arange(-10, 11) * math.pi]):
        w = G.wrap_angle(float(a))
        assert -math.pi < w <= math.pi
        assert math.cos(w) == pytest.approx(math.cos(a), abs=1e-9)
        assert math.sin(w) == pytest.approx(math.sin(a), abs=1e-9)


def test_polar_cartesian_round_trip():
    rng = np.random.default_rng(6)
    for x, y in rng.uniform(-10, 10, (500, 2)):
        d, ang = G.cartesian_to_polar(x, y)
        assert -math.pi < ang <= math.pi
        assert d == pytest.approx(math.hypot(x, y))
        assert G.polar_to_cartesian(d, ang) == pytest.approx((x, y), abs=1e-9)
    # angle counter-clockwise from forward: a point to the left is at +pi/2, behind at pi
    assert G.cartesian_to_polar(0.0, 2.0) == pytest.approx((2.0, math.pi / 2))
    assert G.cartesian_to_polar(-1.0, 0.0) == pytest.approx((1.0, math.pi))
