"""Mesh files built in the tests: a two-room flat, in the Z-up and in Habitat's Y-up convention."""

from __future__ import annotations

import math

import trimesh

#: The flat: 6 m x 4 m, rooms [0, 3] and [3, 6] in x, joined by a 1 m door at y in [1.5, 2.5].
FLAT_W, FLAT_D, WALL_H = 6.0, 4.0, 2.5
DOOR = (1.5, 2.5)


def _box(extents, center, rgba) -> trimesh.Trimesh:
    b = trimesh.creation.box(extents=extents)
    b.apply_translation(center)
    b.visual.face_colors = rgba
    return b


def _quad(z: float, up: bool, rgba) -> trimesh.Trimesh:
    faces = [[0, 1, 2], [0, 2, 3]] if up else [[0, 2, 1], [0, 3, 2]]
    q = trimesh.Trimesh(vertices=[[0, 0, z], [FLAT_W, 0, z], [FLAT_W, FLAT_D, z], [0, FLAT_D, z]],
                        faces=faces, process=False)
    q.visual.face_colors = rgba
    return q


def flat_mesh(ceiling: bool = True) -> trimesh.Trimesh:
    """The flat, Z-up, in metres: floor at z = 0, walls 0.1 m thick, a ceiling at the walls' top."""
    wall = [200, 200, 180, 255]
    h = WALL_H / 2
    parts = [
        _quad(0.0, True, [120, 90, 60, 255]),
        _box((FLAT_W, 0.1, WALL_H), (FLAT_W / 2, 0.05, h), wall),
        _box((FLAT_W, 0.1, WALL_H), (FLAT_W / 2, FLAT_D - 0.05, h), wall),
        _box((0.1, FLAT_D, WALL_H), (0.05, FLAT_D / 2, h), wall),
        _box((0.1, FLAT_D, WALL_H), (FLAT_W - 0.05, FLAT_D / 2, h), wall),
        _box((0.1, DOOR[0], WALL_H), (3.0, DOOR[0] / 2, h), wall),  # the middle wall, below the door
        _box((0.1, FLAT_D - DOOR[1], WALL_H), (3.0, (DOOR[1] + FLAT_D) / 2, h), wall),
        _box((0.8, 0.5, 0.7), (1.0, 3.2, 0.35), [160, 40, 40, 255]),  # a table
    ]
    if ceiling:
        parts.append(_quad(WALL_H, False, [240, 240, 235, 255]))
    return trimesh.util.concatenate(parts)


def to_y_up(mesh: trimesh.Trimesh) -> trimesh.Trimesh:
    """Habitat's (and glTF's) convention: +y up, (x, y, z)_zup -> (x, z, -y)."""
    m = mesh.copy()
    m.apply_transform(trimesh.transformations.rotation_matrix(-math.pi / 2, (1, 0, 0)))
    return m


def write_flat_glb(path) -> None:
    """The flat as a Y-up ``.glb`` (Habitat's axis convention)."""
    trimesh.Scene([to_y_up(flat_mesh())]).export(str(path))


# A two-storey house, 8 m x 6 m: the ground floor (z = 0) split by a wall at x = 4 (a door at
# y in [4, 5]) with a straight stair of 14 steps (0.18 m each) along y in [5, 5.9]; a 0.2 m slab
# whose top (z = 2.7) is the upper floor, with the stairwell left open over the stair; the upper
# floor split by a wall at y = 3 (a door at x in [6, 8]); a flat roof slab (5.2 to 5.4 m).
# Each floor's obstacles as boxes relative to its own floor height, for the reference planner.
HOUSE_W, HOUSE_D, UPPER_Z, STOREY_H = 8.0, 6.0, 2.7, 2.5
STEP_RISE, STEP_RUN, STEPS = 0.18, 0.25, 14


def house_floor_specs():
    """``(ground, upper)``: each floor of the house as a box scene (its floor at z = 0)."""
    from sb3_egonav.scenes import Box, SceneSpec

    h = STOREY_H / 2
    outer = (
        Box((HOUSE_W / 2, 0.05, h), (HOUSE_W / 2, 0.05, h)),
        Box((HOUSE_W / 2, HOUSE_D - 0.05, h), (HOUSE_W / 2, 0.05, h)),
        Box((0.05, HOUSE_D / 2, h), (0.05, HOUSE_D / 2, h)),
        Box((HOUSE_W - 0.05, HOUSE_D / 2, h), (0.05, HOUSE_D / 2, h)),
    )
    steps = tuple(
        Box((0.1 + STEP_RUN * (k - 0.5), 5.45, STEP_RISE * k / 2), (STEP_RUN / 2, 0.45, STEP_RISE * k / 2),
            kind="furniture")
        for k in range(1, STEPS + 1)
    )
    ground = SceneSpec("ground", (0.0, 0.0, HOUSE_W, HOUSE_D), outer + (Box((4.0, 2.0, h), (0.05, 2.0, h)),) + steps,
                       floor_regions=((0.0, 0.0, HOUSE_W, HOUSE_D),), wall_height=STOREY_H)
    upper = SceneSpec("upper", (0.0, 0.0, HOUSE_W, HOUSE_D), outer + (Box((3.0, 3.0, h), (3.0, 0.05, h)),),
                      floor_regions=((0.0, 0.0, HOUSE_W, 5.0), (3.7, 5.0, HOUSE_W, HOUSE_D)), wall_height=STOREY_H)
    return ground, upper


def _slab(x0, y0, x1, y1, z0, z1, rgba) -> trimesh.Trimesh:
    return _box((x1 - x0, y1 - y0, z1 - z0), ((x0 + x1) / 2, (y0 + y1) / 2, (z0 + z1) / 2), rgba)


def house_mesh() -> trimesh.Trimesh:
    """The house, Z-up, in metres (every solid a closed box, faces facing out)."""
    ground, upper = house_floor_specs()
    wall, grey = [200, 200, 180, 255], [150, 150, 150, 255]
    top = UPPER_Z + STOREY_H + 0.2
    parts = [_quad(0.0, True, [120, 90, 60, 255]).apply_scale((HOUSE_W / FLAT_W, HOUSE_D / FLAT_D, 1.0))]
    for b in ground.boxes[:4]:  # the outer walls, both storeys high
        (cx, cy, _), (hx, hy, _) = b.center, b.half_extents
        parts.append(_slab(cx - hx, cy - hy, cx + hx, cy + hy, 0.0, top, wall))
    for spec, z in ((ground, 0.0), (upper, UPPER_Z)):
        for b in spec.boxes[4:]:
            (cx, cy, cz), (hx, hy, hz) = b.center, b.half_extents
            parts.append(_slab(cx - hx, cy - hy, cx + hx, cy + hy, z + cz - hz, z + cz + hz, wall))
    parts.append(_slab(0.0, 0.0, HOUSE_W, 5.0, UPPER_Z - 0.2, UPPER_Z, grey))
    parts.append(_slab(3.7, 5.0, HOUSE_W, HOUSE_D, UPPER_Z - 0.2, UPPER_Z, grey))
    parts.append(_slab(0.0, 0.0, HOUSE_W, HOUSE_D, top - 0.2, top, grey))  # the roof
    return trimesh.util.concatenate(parts)
