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
