"""Tests of the classic baseline's fast-marching planner and waypoint controller."""

from __future__ import annotations

import math

import numpy as np
import pytest

from sb3_egonav.actions import MOVE_FORWARD, STOP, TURN_LEFT, TURN_RIGHT
from sb3_egonav.agents.classic.controller import WaypointController, heading_error
from sb3_egonav.agents.classic.planner import (
    FMMPlanner,
    NoPathError,
    descend,
    distance_field,
    inflate,
)

CELL = 0.1
ORIGIN = (0.0, 0.0)


def _wall_with_gap(n: int = 60) -> np.ndarray:
    """A vertical wall at ix = 30 with a gap at iy in [48, 52]."""
    obstacles = np.zeros((n, n), dtype=bool)
    obstacles[:, 30] = True
    obstacles[48:53, 30] = False
    return obstacles


def test_path_goes_through_the_gap():
    planner = FMMPlanner(CELL, agent_radius=0.1, waypoint_distance=0.5, window_margin=10.0)
    start, goal = (1.05, 1.05), (5.05, 1.05)
    plan = planner.plan(_wall_with_gap(), ORIGIN, start, goal, version=0, full_path=True)
    assert np.allclose(plan.path[-1], goal)
    ix = np.floor(plan.path[:, 0] / CELL).astype(int)
    iy = np.floor(plan.path[:, 1] / CELL).astype(int)
    crossing = iy[ix == 30]
    assert len(crossing) and np.all((crossing >= 48) & (crossing <= 52))
    # it never enters an inflated obstacle
    blocked = inflate(_wall_with_gap(), 1)
    assert not blocked[iy[1:-1], ix[1:-1]].any()
    # travel distance: around the wall, about 2 * hypot(2, 4) m, far more than the 4 m straight line
    assert 8.0 < plan.distance < 10.0
    # the waypoint is the first path point at least 0.5 m away
    d = np.hypot(*(plan.path - np.asarray(start)).T)
    assert 0.5 <= math.hypot(*(plan.waypoint - np.asarray(start))) < 0.7
    assert np.all(d[: int(np.argmax(d >= 0.5))] < 0.5)


def test_field_is_reused_until_the_path_is_blocked():
    planner = FMMPlanner(CELL, agent_radius=0.1, replan_interval=10)
    grid = _wall_with_gap()
    first = planner.plan(grid, ORIGIN, (1.05, 1.05), (5.05, 1.05), version=3)
    again = planner.plan(grid, ORIGIN, (1.25, 1.05), (5.05, 1.05), version=3)
    assert first.replanned and not again.replanned and again.distance < first.distance
    off_path = grid.copy()
    off_path[5, 50] = True  # far from the path: the field is kept
    assert not planner.plan(off_path, ORIGIN, (1.25, 1.05), (5.05, 1.05), version=4).replanned
    on_path = off_path.copy()
    on_path[15:25, 18:22] = True  # right ahead on the path to the gap
    blocked = planner.plan(on_path, ORIGIN, (1.25, 1.05), (5.05, 1.05), version=5, full_path=True)
    assert blocked.replanned and blocked.distance > again.distance
    cells = np.floor(blocked.path / CELL).astype(int)
    assert not inflate(on_path, 1)[cells[1:-1, 1], cells[1:-1, 0]].any()
    # a new goal always replans
    assert planner.plan(on_path, ORIGIN, (1.25, 1.05), (5.05, 2.05), version=5).replanned


def test_periodic_replan_after_many_map_changes():
    planner = FMMPlanner(CELL, agent_radius=0.1, replan_interval=2)
    grid = _wall_with_gap()
    flags = [planner.plan(grid, ORIGIN, (1.05, 1.05), (5.05, 1.05), version=v).replanned for v in range(5)]
    assert flags == [True, False, False, True, False]


def test_enclosed_goal_reports_no_path():
    obstacles = np.zeros((60, 60), dtype=bool)
    obstacles[20:41, 20] = obstacles[20:41, 40] = True
    obstacles[20, 20:41] = obstacles[40, 20:41] = True
    planner = FMMPlanner(CELL, agent_radius=0.1)
    with pytest.raises(NoPathError):
        planner.plan(obstacles, ORIGIN, (0.55, 0.55), (3.05, 3.05), version=0)
    # from inside the box the goal is reachable
    plan = planner.plan(obstacles, ORIGIN, (2.55, 2.55), (3.05, 3.05), version=0)
    assert plan.distance == pytest.approx(math.hypot(0.5, 0.5), abs=0.1)


def test_start_next_to_a_wall_still_plans():
    obstacles = np.zeros((40, 40), dtype=bool)
    obstacles[:, 11] = True
    obstacles[30:, 11] = False
    planner = FMMPlanner(CELL, agent_radius=0.2)
    plan = planner.plan(obstacles, ORIGIN, (1.05, 0.55), (0.55, 0.55), version=0)  # start hugs the wall
    assert plan.distance < 1.0


def test_distance_field_and_descend():
    free = np.ones((20, 20), dtype=bool)
    field = distance_field(free, (10, 10), CELL)
    assert field[10, 10] == 0.0
    assert field[10, 0] == pytest.approx(1.0, abs=0.06)
    cells = descend(field, (0, 10))
    assert tuple(cells[-1]) == (10, 10) and len(cells) == 11
    with pytest.raises(NoPathError):
        distance_field(~free, (10, 10), CELL)


def test_inflate():
    grid = np.zeros((9, 9), dtype=bool)
    grid[4, 4] = True
    assert inflate(grid, 0).sum() == 1
    assert inflate(grid, 1).sum() == 5
    assert inflate(grid, 2).sum() == 13
    with pytest.raises(ValueError):
        inflate(grid, -1)


def test_controller():
    ctl = WaypointController(heading_tolerance=15.0, random_action_prob=0.0)
    pose = (0.0, 0.0, 0.0)
    assert ctl.act(pose, (1.0, 0.1), 3.0, 0.2) == MOVE_FORWARD
    assert ctl.act(pose, (1.0, 1.0), 3.0, 0.2) == TURN_LEFT
    assert ctl.act(pose, (1.0, -1.0), 3.0, 0.2) == TURN_RIGHT
    assert ctl.act(pose, (-1.0, 0.01), 3.0, 0.2) == TURN_LEFT
    assert ctl.act(pose, (1.0, 1.0), 0.1, 0.2) == STOP
    assert heading_error((0.0, 0.0, math.pi / 2), (0.0, 1.0)) == pytest.approx(0.0)


def test_controller_random_escape_is_seeded():
    a = WaypointController(random_action_prob=1.0, seed=3)
    b = WaypointController(random_action_prob=1.0, seed=3)
    acts = [a.act((0, 0, 0), (1, 0), 3.0, 0.2) for _ in range(50)]
    assert acts == [b.act((0, 0, 0), (1, 0), 3.0, 0.2) for _ in range(50)]
    assert set(acts) == {MOVE_FORWARD, TURN_LEFT, TURN_RIGHT}
    p = WaypointController(random_action_prob=0.1, seed=0)
    n_random = sum(p.act((0, 0, 0), (1, 0), 3.0, 0.2) != MOVE_FORWARD for _ in range(3000))
    assert 120 < n_random < 280  # ~2/3 of 10 % of the draws differ from forward


@pytest.mark.parametrize(
    "kwargs",
    [{"cell_size": 0.0}, {"agent_radius": -0.1}, {"waypoint_distance": 0.0}, {"window_margin": -1.0}],
)
def test_bad_planner_configuration(kwargs):
    with pytest.raises(ValueError):
        FMMPlanner(**kwargs)


@pytest.mark.parametrize("kwargs", [{"heading_tolerance": 0.0}, {"random_action_prob": 1.5}])
def test_bad_controller_configuration(kwargs):
    with pytest.raises(ValueError):
        WaypointController(**kwargs)


def test_start_outside_map_is_an_error():
    planner = FMMPlanner(CELL)
    with pytest.raises(ValueError, match="outside the map"):
        planner.plan(np.zeros((10, 10), bool), ORIGIN, (5.0, 5.0), (0.5, 0.5))
