"""`NavGrid` and `GeodesicField`: geodesic distances against exact lengths on hand-built layouts,
connectivity, islands, clearance bounds and bad inputs."""

from __future__ import annotations

import math

import numpy as np
import pytest

from sb3_egonav.scenes.spec import Box, SceneSpec
from sb3_egonav.sim.navgrid import NavGrid, NoPathError, rasterize_scene

CORNER = (5.0, 1.0)  # the reflex corner of the `l_corridor` fixture


def _around_disk(start, goal, centre, r: float) -> float:
    """Exact shortest path from ``start`` to ``goal`` wrapping counter-clockwise around a disk.

    The free space near the corridor's inner corner is bounded by the radius-``r`` arc around the
    corner (the eroded corner), so the shortest path is: tangent from the start, arc, tangent to
    the goal. Tangent lengths ``sqrt(d^2 - r^2)``; the arc spans the angle between the two
    tangent points, i.e. the counter-clockwise angle from start to goal (seen from the corner)
    minus ``acos(r / d_start) + acos(r / d_goal)``.
    """
    vs = np.subtract(start, centre)
    vg = np.subtract(goal, centre)
    ds, dg = float(np.hypot(*vs)), float(np.hypot(*vg))
    phi = (math.atan2(vg[1], vg[0]) - math.atan2(vs[1], vs[0])) % (2 * math.pi)
    arc = phi - math.acos(r / ds) - math.acos(r / dg)
    assert arc > 0  # the straight line is blocked: these cases do wrap around the corner
    return math.sqrt(ds**2 - r**2) + math.sqrt(dg**2 - r**2) + r * arc


def _arc_search(start, goal, centre, r: float, n: int = 20001) -> float:
    """Independent check of :func:`_around_disk`: fine search over arc points ``P <= Q`` on the
    quarter arc of the eroded corner (``-90`` to ``0`` degrees) of ``|S P| + arc(P, Q) + |Q G|``,
    where the straight legs must not enter the disk (``P`` visible from ``S``, ``Q`` from ``G``)."""
    ang = np.linspace(-math.pi / 2, 0.0, n)
    pts = np.column_stack([centre[0] + r * np.cos(ang), centre[1] + r * np.sin(ang)])
    radial = pts - np.asarray(centre)
    to_s = np.hypot(*(pts - start).T)
    to_g = np.hypot(*(pts - goal).T)
    seen_s = np.einsum("ij,ij->i", np.asarray(start) - pts, radial) >= -1e-12
    seen_g = np.einsum("ij,ij->i", np.asarray(goal) - pts, radial) >= -1e-12
    # min over P <= Q of (|SP| - r aP) + (|QG| + r aQ): a suffix minimum over Q
    a = np.where(seen_s, to_s - r * ang, np.inf)
    b = np.where(seen_g, to_g + r * ang, np.inf)
    suffix_min = np.minimum.accumulate(b[::-1])[::-1]
    return float(np.min(a + suffix_min))


def _path_length(path: np.ndarray) -> float:
    return float(np.sum(np.hypot(*np.diff(path, axis=0).T)))


L_CASES = [((1.0, 0.5), (5.5, 5.0)), ((0.5, 0.3), (5.3, 5.5)), ((2.0, 0.75), (5.75, 3.0))]


@pytest.mark.parametrize("radius", [0.1, 0.18])
@pytest.mark.parametrize("start, goal", L_CASES)
def test_l_corridor_geodesic_within_2_percent(l_corridor, radius, start, goal):
    exact = _around_disk(start, goal, CORNER, radius)
    assert _arc_search(start, goal, CORNER, radius) == pytest.approx(exact, rel=1e-6)
    grid = NavGrid.from_scene(l_corridor, radius, 1.5, 0.05)
    d = grid.geodesic_field(goal).distance(*start)
    assert abs(d - exact) / exact < 0.02, (d, exact)
    # symmetric up to the discretisation
    assert grid.geodesic_distance(goal, start) == pytest.approx(d, rel=0.02)


@pytest.mark.parametrize(
    "start, goal",
    [((1.0, 1.0), (9.0, 7.0)), ((2.0, 8.0), (8.0, 8.0)), ((5.0, 5.0), (5.3, 5.4)), ((1.0, 9.0), (9.0, 1.0))],
)
def test_open_room_straight_lines(room_factory, start, goal):
    grid = NavGrid.from_scene(room_factory((10.0, 10.0)), 0.1, 1.5, 0.05)
    exact = math.dist(start, goal)
    d = grid.geodesic_field(goal).distance(*start)
    assert abs(d - exact) / exact < 0.02, (d, exact)
    assert grid.geodesic_field(goal).distance(*goal) < 0.05  # half a cell diagonal at most


def test_distance_near_goal_is_euclidean(room_factory):
    grid = NavGrid.from_scene(room_factory((4.0, 4.0)), 0.1, 1.5, 0.05)
    goal = (2.0, 2.0)  # a cell corner: the worst case
    field = grid.geodesic_field(goal)
    assert field.distance(*goal) == pytest.approx(0.0, abs=1e-6)
    for dx, dy in [(0.01, 0.0), (0.03, 0.02), (-0.04, 0.01), (0.0, -0.05)]:
        p = (goal[0] + dx, goal[1] + dy)
        assert field.distance(*p) == pytest.approx(math.dist(p, goal), abs=2e-3)


def test_path_ends_at_goal_and_stays_navigable(l_corridor):
    grid = NavGrid.from_scene(l_corridor, 0.1, 1.5, 0.05)
    for start, goal in L_CASES:
        path = grid.geodesic_field(goal).path(start)
        assert path.shape[1] == 2 and len(path) > 10
        assert tuple(path[0]) == pytest.approx(start)
        assert tuple(path[-1]) == pytest.approx(goal)
        assert all(grid.is_navigable(x, y) for x, y in path)
        # no shortcut through the wall: at least the geodesic length
        assert _path_length(path) >= 0.98 * _around_disk(start, goal, CORNER, 0.1)


@pytest.mark.parametrize("radius", [0.1, 0.2])
def test_path_length_close_to_geodesic(l_corridor, radius):
    grid = NavGrid.from_scene(l_corridor, radius, 1.5, 0.05)
    for start, goal in L_CASES:
        field = grid.geodesic_field(goal)
        assert _path_length(field.path(start)) == pytest.approx(field.distance(*start), rel=0.03)


def test_disconnected_rooms(two_rooms):
    grid = NavGrid.from_scene(two_rooms, 0.1, 1.5, 0.05)
    field = grid.geodesic_field((5.5, 1.5))
    assert field.distance(0.5, 0.5) == math.inf
    assert grid.geodesic_distance((0.5, 0.5), (5.5, 1.5)) == math.inf
    with pytest.raises(NoPathError, match="no path"):
        field.path((0.5, 0.5))
    assert isinstance(NoPathError("x"), ValueError)
    # inside the same room the geodesic distance is finite and goes around the pillar
    d = grid.geodesic_distance((0.5, 1.5), (2.5, 1.5))
    assert math.isfinite(d) and d > 2.0 * 1.05


def test_islands(two_rooms):
    grid = NavGrid.from_scene(two_rooms, 0.1, 1.5, 0.05)
    labels, areas = grid.islands()
    assert labels.shape == grid.shape
    assert areas[0] == 0.0
    assert int((areas > 0).sum()) == 2
    a, b = grid.island_of(0.5, 0.5), grid.island_of(5.5, 1.5)
    assert a > 0 and b > 0 and a != b
    assert grid.island_of(3.5, 1.5) == 0  # the gap between the rooms
    assert grid.island_of(1.5, 1.5) == 0  # the pillar
    # room 2 is 3x3 m eroded by the radius; room 1 also loses the pillar (1x1 m grown by r)
    exact2 = (3.0 - 0.2) ** 2
    exact1 = exact2 - (1.0 + 0.2) ** 2 + (4 - math.pi) * 0.1**2
    assert areas[b] == pytest.approx(exact2, rel=0.06)
    assert areas[a] == pytest.approx(exact1, rel=0.08)
    assert grid.navigable_area == pytest.approx(areas.sum())


@pytest.mark.parametrize("goal", [(3.5, 1.5), (1.5, 1.5), (0.02, 1.0), (-0.3, -0.3), (100.0, 100.0)])
def test_non_navigable_goal_raises(two_rooms, goal):
    grid = NavGrid.from_scene(two_rooms, 0.1, 1.5, 0.05)
    with pytest.raises(ValueError, match="not on the navigable area"):
        grid.geodesic_field(goal)


def test_clearance_never_overestimates(room_factory, geom_helpers):
    dist_box = geom_helpers["point_box_distance"]
    boxes = [
        Box((2.0, 2.0, 0.4), (0.5, 0.3, 0.4), yaw=0.0, kind="furniture"),
        Box((5.0, 6.0, 0.5), (0.8, 0.2, 0.5), yaw=0.7, kind="furniture"),
        Box((7.5, 3.0, 0.15), (0.3, 0.3, 0.15), yaw=-1.1, kind="obstacle"),  # low, 0.3 m high
        Box((3.0, 7.5, 1.0), (0.05, 1.5, 1.0), yaw=math.pi / 3, kind="wall"),
        Box((8.0, 8.0, 2.2), (0.5, 0.5, 0.2), kind="furniture"),  # above the agent: not an obstacle
        Box((6.0, 1.5, 0.025), (1.0, 1.0, 0.025), kind="obstacle"),  # a 5 cm rug: stepped over
    ]
    spec = room_factory((10.0, 9.0), boxes=boxes)
    grid = NavGrid.from_scene(spec, 0.1, 1.5, 0.05)
    relevant = [b for b in boxes if b.z_max > 0.1 and b.z_min < 1.5]
    res = grid.resolution
    rng = np.random.default_rng(0)
    n_checked = 0
    for x, y in rng.uniform((-0.3, -0.3), (10.3, 9.3), (4000, 2)):
        c = grid.clearance_at(x, y)
        if not (0.0 <= x <= 10.0 and 0.0 <= y <= 9.0):
            assert not grid.is_navigable(x, y)
            assert c <= res / 4 + 1e-9
            continue
        true = min([x, 10.0 - x, y, 9.0 - y] + [dist_box(x, y, b) for b in relevant])
        if true >= res:
            # where it matters (clearances near the agent radius) it is a strict lower bound
            assert c <= true + 1e-9, (x, y, c, true)
            n_checked += 1
        else:
            # within one cell of a blocked cell the bilinear interpolation towards the blocked
            # cell's centre (clearance 0 there) may exceed the true distance by < res / 4
            assert c <= true + res / 4 + 1e-9, (x, y, c, true)
    assert n_checked > 3000
    # the box above the agent and the rug do not block
    assert grid.is_navigable(8.0, 8.0)
    assert grid.is_navigable(6.0, 1.5)
    # and the clearance is not needlessly pessimistic in the open
    assert grid.clearance_at(9.0, 5.0) > 0.85


def test_floor_filling_the_bounds_still_bounds_the_agent():
    spec = SceneSpec("full_floor", bounds=(0.0, 0.0, 4.0, 4.0), floor_regions=((0.0, 0.0, 4.0, 4.0),))
    grid = NavGrid.from_scene(spec, 0.1, 1.5, 0.05)
    assert not grid.is_navigable(0.06, 2.0)  # the disk would stick 4 cm out of the floor
    assert grid.clearance_at(0.5, 2.0) <= 0.5 + 1e-6


def test_rasterize_scene_shapes(l_corridor):
    floor, obstacle, origin = rasterize_scene(l_corridor, 0.05, 1.5)
    assert floor.shape == obstacle.shape == (140, 140)
    assert origin == (-0.5, -0.5)
    assert floor.sum() * 0.05**2 == pytest.approx(6.0 + 5.0, rel=0.02)
    assert not obstacle.any()


def test_coordinates_round_trip(l_corridor):
    grid = NavGrid.from_scene(l_corridor, 0.1, 1.5, 0.05)
    iy, ix = grid.world_to_cell(5.52, 3.07)
    assert grid.cell_center(iy, ix) == pytest.approx((5.525, 3.075))
    assert grid.world_to_cell(-100.0, 100.0) == (grid.shape[0] - 1, 0)  # clamped
    assert grid.free[grid.world_to_cell(5.5, 3.0)]
    assert not grid.free[grid.world_to_cell(2.0, 3.0)]


def test_bad_grid_arguments(l_corridor):
    floor, obstacle, origin = rasterize_scene(l_corridor, 0.05, 1.5)
    with pytest.raises(ValueError, match="resolution"):
        NavGrid(floor, obstacle, origin, 0.5, 0.1)
    with pytest.raises(ValueError, match="agent_radius"):
        NavGrid(floor, obstacle, origin, 0.05, 0.0)
    with pytest.raises(ValueError, match="no navigable cell"):
        NavGrid.from_scene(l_corridor, 0.6, 1.5, 0.05)  # wider than the 1 m corridor
    outside = SceneSpec("off", bounds=(0, 0, 1, 1), floor_regions=((5, 5, 6, 6),))
    with pytest.raises(ValueError, match="no floor"):
        NavGrid.from_scene(outside, 0.1, 1.5, 0.05)


def test_distance_via_nearest_is_finite_off_the_goal_island(two_rooms):
    """The env's distance to goal: off the goal's island, nearest reachable cell + straight line."""
    grid = NavGrid.from_scene(two_rooms, 0.1, 1.5, 0.05)
    field = grid.geodesic_field((5.5, 1.5))
    assert field.distance(0.5, 0.5) == math.inf
    d = field.distance_via_nearest(0.5, 0.5)
    reachable = np.argwhere(np.isfinite(field.values))
    best = min(field.values[j, i] + math.hypot(*(np.subtract(grid.cell_center(j, i), (0.5, 0.5))))
               for j, i in reachable[:: max(len(reachable) // 4000, 1)])
    assert math.isfinite(d) and d <= best + 0.5  # the nearest cell, not the best detour
    assert d >= math.hypot(5.0, 1.0) - 0.05  # never shorter than the straight line to the goal
    # on the goal's island it is the plain geodesic distance
    assert field.distance_via_nearest(5.0, 1.5) == field.distance(5.0, 1.5)


def test_mesh_grid_error_against_the_exact_reference(tmp_path):
    """Mesh scenes keep the raster grid: a procedural house exported as a mesh of boxes, its
    grid geodesics against the tests' exact planner on the same boxes. The grid's distances
    are long (cells blocked conservatively, fast marching's own error); the README states the
    measured error, and this bounds it."""
    trimesh = pytest.importorskip("trimesh")
    from sb3_egonav.scenes import get_scene, scene_from_mesh
    from sb3_egonav.tasks.splits import split_episodes
    from tests.sim.reference_planner import ReferencePlanner

    spec = get_scene("tiny_001")
    parts = [
        trimesh.Trimesh(vertices=[[x0, y0, 0], [x1, y0, 0], [x1, y1, 0], [x0, y1, 0]],
                        faces=[[0, 1, 2], [0, 2, 3]], process=False)
        for x0, y0, x1, y1 in spec.floor_regions
    ]
    for b in spec.boxes:
        m = trimesh.creation.box(extents=[2 * h for h in b.half_extents])
        m.apply_transform(trimesh.transformations.rotation_matrix(b.yaw, (0, 0, 1)))
        m.apply_translation(b.center)
        parts.append(m)
    path = tmp_path / "tiny_001.obj"
    trimesh.util.concatenate(parts).export(path)
    grid = NavGrid.from_scene(scene_from_mesh(path, z_up=True), 0.1, 1.5, 0.05)
    assert not grid.exact
    ref = ReferencePlanner(spec, 0.1)
    errs = []
    for e in [e for e in split_episodes("tiny") if e.scene_id == "tiny_001"]:
        errs.append(grid.geodesic_field(e.goal).distance(*e.start[:2]) / ref.distance(e.start, e.goal) - 1)
    errs = np.asarray(errs)
    assert errs.min() > -0.01 and errs.max() < 0.10 and np.median(errs) < 0.07
