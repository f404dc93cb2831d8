"""The exact geometry of box scenes against closed forms and an independent planner."""

from __future__ import annotations

import math

import numpy as np
import pytest

from sb3_egonav.scenes import get_scene
from sb3_egonav.scenes.spec import Box, SceneSpec
from sb3_egonav.sim.exactnav import NAV_TOLERANCE, ExactNavGrid, RectObstacles, VisibilityGraph
from sb3_egonav.sim.motion import move
from sb3_egonav.tasks.splits import get_navgrid, split_episodes
from tests.sim.reference_planner import ReferencePlanner

R = 0.1


def _wall(x0, y0, x1, y1) -> Box:
    return Box(((x0 + x1) / 2, (y0 + y1) / 2, 1.0), ((x1 - x0) / 2, (y1 - y0) / 2, 1.0))


def _gap_scene(gap: float) -> SceneSpec:
    """A 4 x 2 m room split at x = 2 by a 0.1 m wall with one opening of width ``gap``."""
    return SceneSpec(
        scene_id=f"gap_{gap:.3f}",
        bounds=(-0.5, -0.5, 4.5, 2.5),
        boxes=(_wall(1.95, 0.0, 2.05, 1.0 - gap / 2), _wall(1.95, 1.0 + gap / 2, 2.05, 2.0)),
        floor_regions=((0.0, 0.0, 4.0, 2.0),),
    )


def test_point_distances_closed_form():
    rects = RectObstacles([0.0], [0.0], [math.pi / 6], [1.0], [0.5])
    c, s = math.cos(math.pi / 6), math.sin(math.pi / 6)
    # a point 0.3 m beyond the middle of the long face, and 0.2 m diagonally off a corner
    p = (c * 0.0 - s * 0.8, s * 0.0 + c * 0.8)
    assert rects.clearance(*p) == pytest.approx(0.3, abs=1e-12)
    q_local = (1.0 + 0.2 / math.sqrt(2), 0.5 + 0.2 / math.sqrt(2))
    q = (c * q_local[0] - s * q_local[1], s * q_local[0] + c * q_local[1])
    d, nx, ny = rects.away(*q)
    assert d == pytest.approx(0.2, abs=1e-12)
    assert (nx, ny) == pytest.approx((c * 0.7071068 - s * 0.7071068, s * 0.7071068 + c * 0.7071068), abs=1e-6)
    assert rects.clearance(0.1, 0.1) == 0.0


@pytest.mark.parametrize("angle", [0.0, 0.4, -0.6])
def test_time_of_impact_face_and_corner(angle):
    rects = RectObstacles([0.0], [0.0], [0.0], [0.5], [0.5])
    # head-on towards the face x = 0.5 from x = 1.5: contact when the centre is at 0.5 + r
    t = rects.time_of_impact(1.5, 0.0, -1.0, 0.0, 2.0, R)
    assert t == pytest.approx(1.0 - R, abs=1e-12)
    # towards the corner (0.5, 0.5) from inside its exterior quadrant, along a ray through
    # it: contact at distance r from the corner
    ux, uy = -math.cos(angle + math.pi / 4), -math.sin(angle + math.pi / 4)
    ox, oy = 0.5 - 2.0 * ux, 0.5 - 2.0 * uy
    t = rects.time_of_impact(ox, oy, ux, uy, 3.0, R)
    assert t == pytest.approx(2.0 - R, abs=1e-9)
    # a move that stays clear is not shortened
    assert rects.time_of_impact(1.5, 0.0, 1.0, 0.0, 1.0, R) == 1.0


def test_contact_clearance_is_the_radius_and_sliding_keeps_the_tangent_part():
    spec = _gap_scene(0.5)
    grid = ExactNavGrid(spec, R, 1.5)
    # straight at the wall's left face (x = 1.95) from x = 1.2: stops with the disc touching
    (x, y, _), hit = move(grid, (1.2, 0.4, 0.0), (1.0, 0.0, 0.0), sliding=False)
    assert hit and x == pytest.approx(1.95 - R, abs=1e-9) and y == pytest.approx(0.4)
    assert R - NAV_TOLERANCE <= grid.clearance_at(x, y) <= R + 0.01
    # 30 degrees off the wall's normal, with sliding: to contact, then along the face
    yaw = math.radians(30)
    start = (1.2, 0.15)
    (x, y, _), hit = move(grid, (*start, yaw), (1.0, 0.0, 0.0), sliding=True)
    to_contact = (1.95 - R - start[0]) / math.cos(yaw)
    expected_y = start[1] + to_contact * math.sin(yaw) + (1.0 - to_contact) * math.sin(yaw)
    assert hit and x == pytest.approx(1.95 - R, abs=1e-9)
    assert y == pytest.approx(expected_y, abs=1e-9)
    assert grid.clearance_at(x, y) == pytest.approx(R, abs=1e-6)


@pytest.mark.parametrize("sliding", [True, False])
def test_disc_passes_a_gap_of_2r_plus_2cm_and_not_one_of_2r_minus_1cm(sliding):
    for gap, passable in ((2 * R + 0.02, True), (2 * R - 0.01, False)):
        spec = _gap_scene(gap)
        grid = ExactNavGrid(spec, R, 1.5)
        ref = ReferencePlanner(spec, R)
        # navigability of the gap's centre
        assert grid.is_navigable(2.0, 1.0) is passable
        assert ref.navigable((2.0, 1.0)) is passable
        # the planner: straight through (4 m... 2 m here) or no way at all (the wall spans the room)
        d = grid.geodesic_field((3.0, 1.0)).distance(1.0, 1.0)
        if passable:
            assert d == pytest.approx(2.0, abs=1e-9)
            assert ref.distance((1.0, 1.0), (3.0, 1.0)) == pytest.approx(2.0, abs=1e-9)
        else:
            assert math.isinf(d) and math.isinf(ref.distance((1.0, 1.0), (3.0, 1.0)))
        # the motion model: eight forward steps of 0.25 m along the gap's centre line
        pose = (1.0, 1.0, 0.0)
        for _ in range(8):
            pose, _ = move(grid, pose, (0.25, 0.0, 0.0), sliding)
        assert bool(pose[0] == pytest.approx(3.0, abs=1e-9)) is passable
        if not passable:
            assert pose[0] < 2.0 and grid.is_navigable(pose[0], pose[1])


def test_random_walk_never_overlaps_and_reaches_contact():
    grid = get_navgrid("tiny_000", R, 1.5, 0.05)
    assert grid.exact
    ep = split_episodes("tiny")[0]
    rng = np.random.default_rng(0)
    pose = ep.start
    closest = math.inf
    for _ in range(3000):
        a = int(rng.integers(3))
        delta = ((0.25, 0.0, 0.0), (0.0, 0.0, 0.3), (0.0, 0.0, -0.3))[a]
        sliding = bool(rng.integers(2))
        pose, hit = move(grid, pose, delta, sliding=sliding)
        c = grid.clearance_at(pose[0], pose[1])
        assert c >= R - NAV_TOLERANCE
        if hit:
            closest = min(closest, c)
            if not sliding:  # a blocked move ends in contact, not short of it
                assert c <= R + 1e-6
    assert closest < R + 1e-6


def _check_scene(sid: str, episodes, tol_rel: float = 0.01):
    grid = get_navgrid(sid, R, 1.5, 0.05)
    ref = ReferencePlanner(get_scene(sid), R)
    errs = []
    for e in episodes:
        d_ref = ref.distance(e.start, e.goal)
        d = grid.geodesic_field(e.goal).distance(*e.start[:2])
        assert math.isfinite(d_ref) and math.isfinite(d), e.episode_id
        # the package's path is feasible for the true disc: never shorter than the reference
        # beyond the reference's inscribed-polygon slack (under a millimetre per quarter turn)
        assert d >= d_ref - 0.002 * (1 + d_ref), (e.episode_id, d, d_ref)
        errs.append(d / d_ref - 1.0)
        # the episode file's distance is the scene's
        assert e.geodesic_distance == pytest.approx(d, rel=1e-9, abs=1e-9)
    errs = np.asarray(errs)
    assert errs.max() <= 2 * tol_rel and np.percentile(errs, 95) <= tol_rel
    return errs


def test_geodesic_matches_the_reference_planner_on_tiny_houses():
    eps = split_episodes("tiny")
    for sid in sorted({e.scene_id for e in eps}):
        _check_scene(sid, [e for e in eps if e.scene_id == sid])


def test_geodesic_matches_the_reference_planner_on_a_val_house():
    eps = [e for e in split_episodes("val") if e.scene_id == "val_000"][:25]
    errs = _check_scene("val_000", eps)
    assert errs.max() < 0.005


def test_distance_along_the_way_matches_the_reference():
    """distance_to_goal at every step of an expert-like walk along the shortest path."""
    ep = split_episodes("tiny")[3]
    grid = get_navgrid(ep.scene_id, R, 1.5, 0.05)
    ref = ReferencePlanner(get_scene(ep.scene_id), R)
    field = grid.geodesic_field(ep.goal)
    path = field.path(ep.start[:2])
    for a, b in zip(path[:-1], path[1:]):
        for t in np.linspace(0.0, 1.0, 4, endpoint=False):
            p = a + t * (b - a)
            d_ref = ref.distance(p, ep.goal)
            assert field.distance(*p) == pytest.approx(d_ref, rel=0.01, abs=0.003)


def test_path_is_feasible_and_as_long_as_the_distance():
    ep = split_episodes("tiny")[5]
    grid = get_navgrid(ep.scene_id, R, 1.5, 0.05)
    field = grid.geodesic_field(ep.goal)
    path = field.path(ep.start[:2])
    length = float(np.linalg.norm(np.diff(path, axis=0), axis=1).sum())
    assert length == pytest.approx(field.distance(*ep.start[:2]), abs=1e-9)
    assert grid.rects.segments_clear(path[:-1], path[1:], R).all()
    assert field.lookahead(*ep.start[:2], 1e6) == pytest.approx(ep.goal)


def test_arc_polygon_length_bound():
    """Around one box corner, the path's excess over the true arc is the stated bound."""
    rects = RectObstacles([0.0], [0.0], [0.0], [0.5], [0.5])
    graph = VisibilityGraph(rects, R, arc_segments=3)
    # from below the box's right side to the left of its top: a quarter turn around (0.5, 0.5)
    start, goal = (0.5 + R, 0.0), (-2.0, 0.5 + R)  # the way round the bottom is longer
    exact = 0.5 + 2.5 + 0.5 * math.pi * R  # two tangent segments and the quarter arc
    d = graph.field(goal).distance(*start)
    dd = 0.5 * math.pi / 3
    bound = R * 3 * (2 * math.tan(dd / 2) - dd) + 4e-5  # + the vertices' margin
    assert exact <= d <= exact + bound


def test_mesh_free_scene_only():
    spec = SceneSpec("m", (0, 0, 1, 1), mesh_path="x.obj")
    with pytest.raises(ValueError, match="mesh"):
        ExactNavGrid(spec, R, 1.5)


@pytest.mark.parametrize("angle_deg", [5.0, 20.0, 44.0, 80.0])
def test_a_start_touching_a_corner_is_not_trapped(angle_deg):
    """A point between a corner's true arc and its polygon (an agent in contact with the corner)
    sees no polygon vertex along a straight line; its distance must still be the shortest path."""
    spec = SceneSpec("box", (-3.5, -3.5, 3.5, 3.5), boxes=(_wall(-0.5, -0.5, 0.5, 0.5),),
                     floor_regions=((-3.0, -3.0, 3.0, 3.0),))
    grid = ExactNavGrid(spec, R, 1.5)
    a = math.radians(angle_deg)
    start = (0.5 + (R + 5e-4) * math.cos(a), 0.5 + (R + 5e-4) * math.sin(a))
    assert grid.is_navigable(*start)
    ref = ReferencePlanner(spec, R, quad_segs=16)
    for goal in ((-2.0, 0.9), (1.2, -2.0), (-2.0, -2.0)):
        for p, q in ((start, goal), (goal, start)):  # the point as start and as goal
            d = grid.geodesic_field(q).distance(*p)
            d_ref = ref.distance(p, q)
            assert d_ref - 1e-3 <= d <= d_ref * 1.01 + 0.004, (angle_deg, p, q, d, d_ref)


def test_contact_with_a_short_wall_end_goes_straight_round_it():
    """An agent touching the 6 cm end face of a thin wall: its way round the end follows the
    face, no zigzag between the end's two corners (a short face makes the vertices' margin a
    large angle, which the tangency test must still accept)."""
    spec = SceneSpec("wall_end", (-0.5, -2.5, 4.5, 2.5), boxes=(_wall(1.0, -0.03, 4.0, 0.03),),
                     floor_regions=((0.0, -2.0, 4.0, 2.0),))
    grid = ExactNavGrid(spec, R, 1.5)
    ref = ReferencePlanner(spec, R, quad_segs=16)
    for y in (0.02, 0.0, -0.025):
        p = (1.0 - R, y)  # in contact with the end face x = 1
        assert grid.clearance_at(*p) == pytest.approx(R)
        for goal in ((3.0, -0.5), (3.0, 0.5)):
            d = grid.geodesic_field(goal).distance(*p)
            assert ref.distance(p, goal) - 1e-3 <= d <= ref.distance(p, goal) + 0.004, (p, goal, d)


@pytest.mark.parametrize("extra", [0.0005, 0.002, 0.02])
def test_paths_bend_through_a_gap_barely_wider_than_the_disc(extra):
    """A gap 2r + 0.5 mm wide leaves no room for the corners' polygon vertices at their usual
    place; a path that must bend in the gap still goes through it (vertices moved closer to
    their corner), as long as the exact reference says."""
    spec = _gap_scene(2 * R + extra)
    grid = ExactNavGrid(spec, R, 1.5)
    ref = ReferencePlanner(spec, R, quad_segs=16)
    for start, goal in (((1.0, 0.4), (3.0, 1.6)), ((1.2, 1.7), (2.6, 0.3))):
        d, d_ref = grid.geodesic_field(goal).distance(*start), ref.distance(start, goal)
        assert math.isfinite(d_ref) and d_ref - 1e-3 <= d <= d_ref * 1.01, (extra, start, goal, d, d_ref)
