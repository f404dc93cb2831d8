"""Tests of the procedural house generator (checked with an independent rasterizer)."""

from __future__ import annotations

import math
from functools import cache

import numpy as np
import pytest
from scipy import ndimage

from sb3_egonav.scenes import Box, SceneSpec, generate_house

RES = 0.05
SEEDS = range(30)


@cache
def house(seed: int, size: str = "full") -> SceneSpec:
    return generate_house(seed, size=size)


def _grid(spec: SceneSpec) -> tuple[np.ndarray, np.ndarray]:
    xmin, ymin, xmax, ymax = spec.bounds
    nx, ny = int(math.ceil((xmax - xmin) / RES)), int(math.ceil((ymax - ymin) / RES))
    return xmin + (np.arange(nx) + 0.5) * RES, ymin + (np.arange(ny) + 0.5) * RES


def rasterize(spec: SceneSpec, inflate: float, min_height: float = 0.1) -> tuple[np.ndarray, ...]:
    """(floor, blocked) at 5 cm: cell centres inside floor regions / within ``inflate`` of a box."""
    xs, ys = _grid(spec)
    gx, gy = np.meshgrid(xs, ys)
    floor = np.zeros(gx.shape, dtype=bool)
    for x0, y0, x1, y1 in spec.floor_regions:
        floor |= (gx >= x0) & (gx <= x1) & (gy >= y0) & (gy <= y1)
    blocked = np.zeros(gx.shape, dtype=bool)
    for b in spec.boxes:
        if b.z_max <= min_height:
            continue
        fp = np.array(b.footprint())
        lo = (
            np.searchsorted(xs, fp[:, 0].min() - inflate - RES),
            np.searchsorted(ys, fp[:, 1].min() - inflate - RES),
        )
        hi = (
            np.searchsorted(xs, fp[:, 0].max() + inflate + RES),
            np.searchsorted(ys, fp[:, 1].max() + inflate + RES),
        )
        wx, wy = gx[lo[1] : hi[1], lo[0] : hi[0]], gy[lo[1] : hi[1], lo[0] : hi[0]]
        c, s = math.cos(b.yaw), math.sin(b.yaw)
        dx, dy = wx - b.center[0], wy - b.center[1]
        qx = np.abs(c * dx + s * dy) - b.half_extents[0]
        qy = np.abs(-s * dx + c * dy) - b.half_extents[1]
        dist = np.hypot(np.maximum(qx, 0), np.maximum(qy, 0))
        blocked[lo[1] : hi[1], lo[0] : hi[0]] |= dist <= inflate
    return floor, blocked


def cell(spec: SceneSpec, x: float, y: float) -> tuple[int, int]:
    return int((y - spec.bounds[1]) / RES), int((x - spec.bounds[0]) / RES)


def door_side_points(door: dict, offset: float) -> list[tuple[float, float]]:
    cx, cy = door["center"]
    if door["axis"] == "x":  # wall along x: the sides are below / above
        return [(cx, cy - offset), (cx, cy + offset)]
    return [(cx - offset, cy), (cx + offset, cy)]


def inside_box(b: Box, x: float, y: float, tol: float = 1e-6) -> bool:
    c, s = math.cos(b.yaw), math.sin(b.yaw)
    dx, dy = x - b.center[0], y - b.center[1]
    return (
        abs(c * dx + s * dy) <= b.half_extents[0] + tol
        and abs(-s * dx + c * dy) <= b.half_extents[1] + tol
    )


# --------------------------------------------------------------------------- determinism


def test_same_seed_gives_equal_scene():
    a, b = generate_house(7), generate_house(7)
    assert a == b
    assert a.metadata == b.metadata
    assert a.boxes == b.boxes
    assert generate_house(8) != a
    assert generate_house(7, scene_id="other").boxes == a.boxes


def test_metadata_records_generation():
    h = house(3)
    m = h.metadata
    assert m["seed"] == 3 and m["size"] == "full" and m["version"] >= 1
    assert m["num_rooms"] == len(m["rooms"])
    assert m["num_boxes"] == len(h.boxes)
    assert m["footprint_area"] > m["interior_area"] > 0
    assert h.scene_id == "house_3"


# --------------------------------------------------------------------------- layout


def test_room_counts_and_shapes_vary():
    counts = [house(s).metadata["num_rooms"] for s in SEEDS]
    assert all(3 <= c <= 8 for c in counts)
    assert len(set(counts)) >= 4
    shapes = {house(s).metadata["shape"] for s in SEEDS}
    assert shapes == {"rect", "L", "U"}


def test_room_range_is_respected():
    for s in range(6):
        assert generate_house(s, min_rooms=5, max_rooms=5).metadata["num_rooms"] == 5


def test_corridors_are_narrow_strips():
    n_with = 0
    for s in SEEDS:
        m = house(s).metadata
        t = m["wall_thickness"]
        for r in m["rooms"]:
            if r["kind"] == "corridor":
                x0, y0, x1, y1 = r["rect"]
                assert 1.1 - 1e-6 <= min(x1 - x0, y1 - y0) - t <= 1.6 + 1e-6
                assert max(x1 - x0, y1 - y0) >= 4.0
                n_with += 1
    assert n_with >= 6


def test_doors_are_openings_of_valid_width():
    for s in range(12):
        h = house(s)
        walls = [b for b in h.boxes if b.kind == "wall"]
        doors = h.metadata["doors"]
        assert len(doors) >= h.metadata["num_rooms"] - 1
        for d in doors:
            w = d["width"]
            assert 0.8 <= w <= 1.2
            cx, cy = d["center"]
            along = (1.0, 0.0) if d["axis"] == "x" else (0.0, 1.0)
            for u, should_block in ((0.0, False), (w / 2 - 0.05, False), (w / 2 + 0.05, True)):
                for sign in (-1.0, 1.0):
                    x, y = cx + sign * u * along[0], cy + sign * u * along[1]
                    blocked = any(inside_box(b, x, y) for b in walls)
                    assert blocked == should_block, (s, d, u)


def test_walls_have_thickness_and_height():
    for s in range(10):
        h = house(s)
        assert 2.4 <= h.wall_height <= 3.0
        t = h.metadata["wall_thickness"]
        assert 0.1 <= t <= 0.15
        walls = [b for b in h.boxes if b.kind == "wall"]
        for b in walls:
            assert b.z_min == pytest.approx(0.0, abs=1e-3)
            assert b.z_max == pytest.approx(h.wall_height, abs=1e-3)
            assert min(b.half_extents[:2]) * 2 == pytest.approx(t / 2, abs=1e-3)


def test_outer_walls_are_closed():
    for s in list(range(8)) + [100, 101]:
        h = house(s)
        _, blocked = rasterize(h, inflate=0.01)
        labels, _ = ndimage.label(~blocked)
        outside = labels[0, 0]
        assert outside > 0
        for d in h.metadata["doors"]:
            for p in door_side_points(d, 0.4):
                assert labels[cell(h, *p)] != outside


@pytest.mark.parametrize("size,seeds", [("full", range(20)), ("tiny", range(10))])
def test_free_space_is_one_component(size, seeds):
    for s in seeds:
        h = house(s, size)
        floor, blocked = rasterize(h, inflate=0.1)
        free = floor & ~blocked
        labels, n = ndimage.label(free)
        sizes = np.bincount(labels.ravel())[1:]
        main = int(np.argmax(sizes)) + 1
        assert sizes[main - 1] >= 0.9 * free.sum(), (size, s)
        for d in h.metadata["doors"]:  # every door is reachable from the main component
            for p in door_side_points(d, 0.4):
                assert labels[cell(h, *p)] == main, (size, s, d)


def test_areas():
    nav = []
    for s in range(20):
        h = house(s)
        foot = h.metadata["footprint_area"]
        assert 45.0 <= foot <= 170.0
        region_area = sum((x1 - x0) * (y1 - y0) for x0, y0, x1, y1 in h.floor_regions)
        assert region_area == pytest.approx(foot, rel=1e-3)
        floor, blocked = rasterize(h, inflate=0.1)
        nav.append((floor & ~blocked).sum() * RES * RES)
    assert 30.0 <= min(nav) and max(nav) <= 150.0
    xmin, ymin, xmax, ymax = house(0).bounds
    rx0 = min(r[0] for r in house(0).floor_regions)
    assert rx0 - xmin >= 0.5


def test_tiny_houses():
    for s in range(10):
        h = house(s, "tiny")
        assert 2 <= h.metadata["num_rooms"] <= 3
        assert 15.0 <= h.metadata["footprint_area"] <= 30.0
        assert len(h.boxes) <= 40
        assert any(b.kind != "wall" for b in h.boxes)
        assert h.metadata["size"] == "tiny"


# --------------------------------------------------------------------------- contents


def test_box_kinds_and_counts():
    for s in SEEDS:
        h = house(s)
        kinds = {b.kind for b in h.boxes}
        assert kinds == {"wall", "furniture", "obstacle"}, s
        assert len(h.boxes) < 120
        walls = [b for b in h.boxes if b.kind == "wall"]
        assert len(walls) <= 6 * h.metadata["num_rooms"] + 2 * len(h.metadata["doors"])


def test_low_obstacles_in_most_houses():
    with_low = [
        any(b.kind == "obstacle" and 0.15 <= b.z_max <= 0.5 for b in house(s).boxes) for s in SEEDS
    ]
    assert np.mean(with_low) >= 0.8


def test_furniture_variety():
    items = [b for s in range(15) for b in house(s).boxes if b.kind != "wall"]
    heights = np.array([b.z_max for b in items])
    assert ((heights >= 1.7) & (heights <= 2.2)).sum() >= 10  # shelves, wardrobes
    assert ((heights >= 0.72) & (heights <= 0.78)).sum() >= 10  # tables, desks
    assert (heights <= 0.5).sum() >= 15  # low items
    rotated = [b for b in items if abs(math.sin(2 * b.yaw)) > 0.05]
    assert len(rotated) >= 10
    assert all(b.z_min == pytest.approx(0.0, abs=1e-3) for b in items)
    sizes = {tuple(round(v, 1) for v in b.half_extents) for b in items}
    assert len(sizes) >= 50


def test_furniture_inside_and_doors_clear():
    for s in range(12):
        h = house(s)
        t = h.metadata["wall_thickness"]
        items = [b for b in h.boxes if b.kind != "wall"]
        for b in items:
            for x, y in b.footprint():
                assert any(
                    x0 - 1e-3 <= x <= x1 + 1e-3 and y0 - 1e-3 <= y <= y1 + 1e-3
                    for x0, y0, x1, y1 in h.floor_regions
                )
        for d in h.metadata["doors"]:  # sample the clear zone on both sides of the door
            cx, cy = d["center"]
            half = d["width"] / 2 + 0.1
            us = np.linspace(-half + 0.01, half - 0.01, 9)
            vs = np.concatenate(
                [np.linspace(-t / 2 - 0.69, -0.01, 8), np.linspace(0.01, t / 2 + 0.69, 8)]
            )
            for u in us:
                for v in vs:
                    x, y = (cx + u, cy + v) if d["axis"] == "x" else (cx + v, cy + u)
                    assert not any(inside_box(b, x, y, tol=-1e-6) for b in items), (s, d)


def test_colours_are_informative():
    for s in range(10):
        h = house(s)
        wall_colours = {b.color for b in h.boxes if b.kind == "wall"}
        assert len(wall_colours) >= h.metadata["num_rooms"]  # one per room (+ outer shell)
        item_colours = {b.color for b in h.boxes if b.kind != "wall"}
        assert len(item_colours) >= 0.8 * sum(b.kind != "wall" for b in h.boxes)
        for b in h.boxes:
            assert all(0.0 <= c <= 1.0 for c in b.color) and b.color[3] == 1.0
    floors = {house(s).floor_color for s in range(10)}
    assert len(floors) >= 8


# --------------------------------------------------------------------------- errors


@pytest.mark.parametrize("seed", ["1", 1.5, True, None])
def test_seed_type_error(seed):
    with pytest.raises(TypeError, match="seed"):
        generate_house(seed)


def test_argument_errors():
    with pytest.raises(ValueError, match="seed"):
        generate_house(-1)
    with pytest.raises(ValueError, match="full, tiny"):
        generate_house(0, size="huge")
    with pytest.raises(ValueError, match="min_rooms"):
        generate_house(0, min_rooms=5, max_rooms=4)
    with pytest.raises(ValueError, match="max_rooms"):
        generate_house(0, max_rooms=13)
    with pytest.raises(ValueError, match="no layout with 12 rooms"):
        generate_house(0, size="tiny", min_rooms=12, max_rooms=12)
