"""`SceneSpec`: a pure-data description of an indoor world (no pybullet here)."""

from __future__ import annotations

import math
from dataclasses import dataclass, field

__all__ = ["BOX_KINDS", "Box", "SceneSpec"]

Color = tuple[float, float, float, float]

#: What a box can be (the renderer gives each kind its own surface texture).
BOX_KINDS = ("wall", "furniture", "obstacle")


@dataclass(frozen=True)
class Box:
    """An oriented box resting in the world.

    Attributes:
        center: ``(x, y, z)`` of the box centre in metres (world frame, z up, floor at 0).
        half_extents: half sizes ``(hx, hy, hz)`` along the box's own axes.
        yaw: rotation about +z in radians (counter-clockwise).
        color: RGBA in ``[0, 1]``.
        kind: ``"wall"``, ``"furniture"`` or ``"obstacle"`` (free-standing or low items).
    """

    center: tuple[float, float, float]
    half_extents: tuple[float, float, float]
    yaw: float = 0.0
    color: Color = (0.8, 0.8, 0.8, 1.0)
    kind: str = "wall"

    def __post_init__(self) -> None:
        if self.kind not in BOX_KINDS:
            raise ValueError(f"unknown box kind {self.kind!r}; choose one of {BOX_KINDS}")

    @property
    def z_min(self) -> float:
        """Height of the bottom face."""
        return self.center[2] - self.half_extents[2]

    @property
    def z_max(self) -> float:
        """Height of the top face."""
        return self.center[2] + self.half_extents[2]

    def footprint(self) -> list[tuple[float, float]]:
        """The four footprint corners (counter-clockwise) in world x, y."""
        c, s = math.cos(self.yaw), math.sin(self.yaw)
        hx, hy = self.half_extents[0], self.half_extents[1]
        cx, cy = self.center[0], self.center[1]
        return [
            (cx + c * ax - s * ay, cy + s * ax + c * ay)
            for ax, ay in ((hx, hy), (-hx, hy), (-hx, -hy), (hx, -hy))
        ]


@dataclass(frozen=True)
class SceneSpec:
    """Everything the simulator needs to build a world.

    Either a list of boxes on a floor (procedural houses), or a user's mesh file
    (``mesh_path``, loaded by the simulator; the navigable area is then derived from the
    geometry by ray casting), or both.

    Attributes:
        scene_id: unique name, e.g. ``"house_val_0003"``.
        bounds: ``(xmin, ymin, xmax, ymax)`` of the region that may be navigable.
        boxes: walls and furniture.
        floor_regions: axis-aligned rectangles ``(xmin, ymin, xmax, ymax)`` that have floor
            (the inside of the house); the outside of all of them is not navigable.
        wall_height: ceiling height in metres (a ceiling is drawn there).
        floor_color, ceiling_color: RGBA.
        mesh_path: optional path to an OBJ, GLB/GLTF or URDF file.
        mesh_scale: uniform scale applied to the mesh.
        mesh_z_up: whether the mesh is already Z-up (False: Y-up files such as GLB are rotated).
        mesh_floor: which floor (storey) of the mesh the scene is: the mesh is placed with that
            floor at z = 0 (0: the ground floor; see :func:`~sb3_egonav.scenes.load_mesh`).
        metadata: free-form extra data (room count, seed, generator version, ...).
    """

    scene_id: str
    bounds: tuple[float, float, float, float]
    boxes: tuple[Box, ...] = ()
    floor_regions: tuple[tuple[float, float, float, float], ...] = ()
    wall_height: float = 2.6
    floor_color: Color = (0.55, 0.45, 0.35, 1.0)
    ceiling_color: Color = (0.95, 0.95, 0.93, 1.0)
    mesh_path: str | None = None
    mesh_scale: float = 1.0
    mesh_z_up: bool = True
    mesh_floor: int = 0
    metadata: dict = field(default_factory=dict, compare=False, hash=False)

    def __post_init__(self) -> None:
        xmin, ymin, xmax, ymax = self.bounds
        if not (xmax > xmin and ymax > ymin):
            raise ValueError(f"SceneSpec {self.scene_id!r}: empty bounds {self.bounds}")
        if self.wall_height <= 0:
            raise ValueError(f"SceneSpec {self.scene_id!r}: wall_height must be > 0")
        if isinstance(self.mesh_floor, bool) or not isinstance(self.mesh_floor, int) or self.mesh_floor < 0:
            raise ValueError(f"SceneSpec {self.scene_id!r}: mesh_floor must be an int >= 0, got {self.mesh_floor!r}")
        if self.mesh_floor and self.mesh_path is None:
            raise ValueError(f"SceneSpec {self.scene_id!r}: mesh_floor needs a mesh_path")
        if self.mesh_path is None and not self.floor_regions:
            raise ValueError(
                f"SceneSpec {self.scene_id!r}: needs floor_regions (procedural scene) or a mesh_path"
            )
