"""Scenes from a user's mesh file (OBJ, GLB/GLTF, PLY or URDF).

:func:`load_mesh` reads a file into a :class:`MeshData` in the simulator's world frame
(metres, z up, floor at z = 0); :func:`scene_from_mesh` wraps a file as a
:class:`~sb3_egonav.scenes.spec.SceneSpec`; :func:`mesh_navigability` rasterizes the mesh into
floor and obstacle grids, the input of the navigation grid.

Conventions:

* GLB/GLTF files are Y-up by the glTF convention; they are rotated to Z-up unless ``z_up=True``
  says the file is already Z-up. OBJ, PLY and URDF files are taken as Z-up unless
  ``z_up=False``. The rotation maps the file's ``+y`` to ``+z`` (``(x, y, z) -> (x, -z, y)``).
* The floor is the lowest *large* roughly horizontal surface: the lowest 5 cm height bin of
  horizontal faces whose area is at least a quarter of the largest bin's area. The mesh is
  shifted in z so that this floor is at z = 0 (stray geometry below it is kept).
* Upper floors (a building of several storeys) are the upward-facing horizontal surfaces at
  least 1.8 m above the floor below them whose 5 cm bin holds at least a quarter of the largest
  bin's area, with walls above them (side faces within 1.5 m above the floor, their area at
  least a tenth of the floor's). They are looked for in meshes whose faces are consistently
  oriented (the ground floor's faces face up), as scans and modelled buildings are; otherwise
  the mesh has one floor. ``load_mesh(..., floor=k)`` shifts floor ``k`` to z = 0 instead.
* URDF: every ``<visual>`` (or, for a link without visuals, ``<collision>``) element of every
  link is placed with its ``<origin>`` and the fixed (zero-position) joint origins above it.
  ``<mesh filename=... scale=...>`` files are resolved against the URDF's folder
  (``package://`` and ``file://`` prefixes are stripped); ``<box>``, ``<cylinder>`` and
  ``<sphere>`` primitives are supported; ``<material><color rgba=...>`` colours primitives and
  meshes without colours of their own.
"""

from __future__ import annotations

import math
import os
import xml.etree.ElementTree as ET
from collections.abc import Callable
from dataclasses import dataclass
from functools import lru_cache
from pathlib import Path
from typing import Any

import numpy as np

from sb3_egonav.scenes.spec import SceneSpec

__all__ = ["MeshData", "load_mesh", "scene_from_mesh", "mesh_navigability", "MESH_SUFFIXES"]

MESH_SUFFIXES = (".obj", ".glb", ".gltf", ".ply", ".urdf")
_Y_UP_SUFFIXES = (".glb", ".gltf")
_DEFAULT_RGBA = (0.7, 0.7, 0.7, 1.0)
_HORIZONTAL_COS = 0.9  # |n_z| above this: a roughly horizontal face (about 25 degrees)
_FLOOR_BIN = 0.05
_FLOOR_SHARE = 0.25
_MAX_POINTS_PER_CHUNK = 2_000_000
_EDGE_EPS = 1e-6  # in cells
_MIN_STOREY = 1.8  # m between the floors of two storeys
_STOREY_WALLS = 0.1  # side-face area within 1.5 m above an upper floor, per floor area
_ORIENTED_SHARE = 0.75  # of the ground floor's area facing up: the faces are consistently oriented


@dataclass(frozen=True, eq=False)
class MeshData:
    """A triangle mesh in the world frame (metres, z up, floor at z = 0).

    Attributes:
        vertices: ``(N, 3)`` float64 positions.
        faces: ``(M, 3)`` int64 vertex indices.
        vertex_colors: optional ``(N, 4)`` float RGBA in ``[0, 1]``.
        face_colors: optional ``(M, 4)`` float RGBA in ``[0, 1]`` (set instead of
            ``vertex_colors`` when a file mixes per-face and per-vertex colours).
        floor_offset: the height (in the file's scaled, Z-up frame) that was moved to z = 0.
        source: the file the mesh was read from.
        floors: the heights of the mesh's floors (storeys) in this frame, lowest first; the
            floor at z = 0 is ``floors[floor]``.
        floor: the index of the floor at z = 0 (0: the ground floor).
    """

    vertices: np.ndarray
    faces: np.ndarray
    vertex_colors: np.ndarray | None = None
    face_colors: np.ndarray | None = None
    floor_offset: float = 0.0
    source: str = ""
    floors: tuple[float, ...] = (0.0,)
    floor: int = 0

    def __post_init__(self) -> None:
        v, f = self.vertices, self.faces
        if v.ndim != 2 or v.shape[1] != 3:
            raise ValueError(f"vertices must have shape (N, 3), got {v.shape}")
        if f.ndim != 2 or f.shape[1] != 3:
            raise ValueError(f"faces must have shape (M, 3), got {f.shape}")
        if self.vertex_colors is not None and self.vertex_colors.shape != (len(v), 4):
            raise ValueError(f"vertex_colors must have shape ({len(v)}, 4)")
        if self.face_colors is not None and self.face_colors.shape != (len(f), 4):
            raise ValueError(f"face_colors must have shape ({len(f)}, 4)")

    @property
    def bounds(self) -> np.ndarray:
        """``(2, 3)`` array: minimum and maximum corner."""
        return np.stack([self.vertices.min(axis=0), self.vertices.max(axis=0)])

    def face_rgba(self) -> np.ndarray:
        """Per-face RGBA ``(M, 4)`` (averaged from vertex colours, or a default grey)."""
        if self.face_colors is not None:
            return self.face_colors
        if self.vertex_colors is not None:
            return self.vertex_colors[self.faces].mean(axis=1)
        return np.tile(np.asarray(_DEFAULT_RGBA), (len(self.faces), 1))


# A part of a mesh: vertices, faces, vertex colours or None, face colours or None.
_Part = tuple[np.ndarray, np.ndarray, "np.ndarray | None", "np.ndarray | None"]


def _colors(geom) -> tuple[np.ndarray | None, np.ndarray | None]:
    """Vertex or face colours (float RGBA) of a trimesh geometry, if it defines any."""
    vis = geom.visual
    try:
        if vis.kind == "texture":
            vis = vis.to_color()
        kind = vis.kind
        if kind == "vertex":
            return np.asarray(vis.vertex_colors, dtype=np.float64)[:, :4] / 255.0, None
        if kind == "face":
            return None, np.asarray(vis.face_colors, dtype=np.float64)[:, :4] / 255.0
    except Exception:  # a broken texture or material: fall back to no colour
        return None, None
    return None, None


def _apply(transform: np.ndarray, v: np.ndarray) -> np.ndarray:
    return v @ transform[:3, :3].T + transform[:3, 3]


def _trimesh_parts(path: Path) -> list[_Part]:
    """The triangle meshes of a file trimesh can read, placed by the file's scene graph."""
    import trimesh

    try:
        loaded = trimesh.load(str(path), force="scene", process=False)
    except Exception as exc:
        raise ValueError(f"cannot read mesh file {path}: {exc}") from exc
    parts: list[_Part] = []
    for node in loaded.graph.nodes_geometry:
        transform, name = loaded.graph[node]
        geom = loaded.geometry.get(name)
        if not isinstance(geom, trimesh.Trimesh) or len(geom.faces) == 0:
            continue
        v = _apply(np.asarray(transform, dtype=np.float64), np.asarray(geom.vertices, np.float64))
        vc, fc = _colors(geom)
        parts.append((v, np.asarray(geom.faces, dtype=np.int64), vc, fc))
    return parts


def _floats(text: str | None, n: int, default: tuple[float, ...], what: str) -> tuple[float, ...]:
    if text is None:
        return default
    try:
        vals = tuple(float(x) for x in text.split())
    except ValueError as exc:
        raise ValueError(f"bad {what} {text!r}") from exc
    if len(vals) == 1 and n == 3 and what.endswith("scale"):
        vals = vals * 3
    if len(vals) != n:
        raise ValueError(f"bad {what} {text!r}: expected {n} numbers")
    return vals


def _origin(elem: ET.Element | None, where: str) -> np.ndarray:
    """4x4 transform of a URDF ``<origin xyz rpy>`` (fixed-axis roll, pitch, yaw)."""
    t = np.eye(4)
    if elem is None:
        return t
    x, y, z = _floats(elem.get("xyz"), 3, (0.0, 0.0, 0.0), f"{where} origin xyz")
    r, p, yw = _floats(elem.get("rpy"), 3, (0.0, 0.0, 0.0), f"{where} origin rpy")
    cr, sr, cp, sp, cy, sy = (
        math.cos(r),
        math.sin(r),
        math.cos(p),
        math.sin(p),
        math.cos(yw),
        math.sin(yw),
    )
    rx = np.array([[1, 0, 0], [0, cr, -sr], [0, sr, cr]])
    ry = np.array([[cp, 0, sp], [0, 1, 0], [-sp, 0, cp]])
    rz = np.array([[cy, -sy, 0], [sy, cy, 0], [0, 0, 1]])
    t[:3, :3] = rz @ ry @ rx
    t[:3, 3] = (x, y, z)
    return t


def _resolve_urdf_mesh(filename: str, urdf: Path) -> Path:
    base = urdf.parent
    name = filename
    for prefix in ("file://",):
        if name.startswith(prefix):
            name = name[len(prefix) :]
    candidates: list[Path] = []
    if name.startswith("package://"):
        rest = name[len("package://") :]
        pkg_rest = rest.split("/", 1)[1] if "/" in rest else rest
        candidates += [base / pkg_rest, base / rest, base.parent / rest]
    else:
        p = Path(name)
        candidates.append(p if p.is_absolute() else base / p)
    for c in candidates:
        if c.is_file():
            return c
    raise FileNotFoundError(
        f"mesh file {filename!r} referenced by {urdf} not found (looked at "
        f"{', '.join(str(c) for c in candidates)})"
    )


def _urdf_materials(root: ET.Element) -> dict[str, tuple[float, ...]]:
    """The URDF's named top-level materials -> RGBA."""
    named: dict[str, tuple[float, ...]] = {}
    for mat in root.findall("material"):
        color = mat.find("color")
        if color is not None and mat.get("name"):
            named[mat.get("name")] = _floats(color.get("rgba"), 4, _DEFAULT_RGBA, "material rgba")
    return named


def _urdf_rgba(mat: ET.Element | None, named: dict[str, tuple[float, ...]]) -> tuple[float, ...] | None:
    """The RGBA of a visual's ``<material>`` (inline colour, or a named material)."""
    if mat is None:
        return None
    color = mat.find("color")
    if color is not None:
        return _floats(color.get("rgba"), 4, _DEFAULT_RGBA, "material rgba")
    return named.get(mat.get("name", ""))


def _urdf_link_poses(root: ET.Element, path: Path) -> dict[str, np.ndarray]:
    """Each link's pose in the robot frame, through the joints' origins."""
    links = [link.get("name") for link in root.findall("link")]
    parent_of: dict[str, tuple[str, np.ndarray]] = {}
    for joint in root.findall("joint"):
        par, chi = joint.find("parent"), joint.find("child")
        if par is None or chi is None:
            raise ValueError(f"{path}: joint {joint.get('name')!r} lacks <parent> or <child>")
        parent_of[chi.get("link")] = (par.get("link"), _origin(joint.find("origin"), "joint"))

    def link_pose(name: str, depth: int = 0) -> np.ndarray:
        if depth > len(links) + 1:
            raise ValueError(f"{path}: the joints form a cycle at link {name!r}")
        if name not in parent_of:
            return np.eye(4)
        par, t = parent_of[name]
        return link_pose(par, depth + 1) @ t

    return {name: link_pose(name) for name in links}


def _urdf_primitive(shape: ET.Element, path: Path, link: str) -> Any:
    """The trimesh of a ``<box>``, ``<cylinder>`` or ``<sphere>``."""
    import trimesh

    if shape.tag == "box":
        if shape.get("size") is None:
            raise ValueError(f"{path}: <box> without size in link {link!r}")
        return trimesh.creation.box(extents=_floats(shape.get("size"), 3, (), "box size"))
    if shape.tag == "cylinder":
        radius = float(shape.get("radius", "nan"))
        length = float(shape.get("length", "nan"))
        if not (radius > 0 and length > 0):
            raise ValueError(f"{path}: bad <cylinder> in link {link!r}")
        return trimesh.creation.cylinder(radius=radius, height=length, sections=24)
    if shape.tag == "sphere":
        radius = float(shape.get("radius", "nan"))
        if not radius > 0:
            raise ValueError(f"{path}: bad <sphere> in link {link!r}")
        return trimesh.creation.icosphere(subdivisions=2, radius=radius)
    raise ValueError(
        f"{path}: unsupported URDF geometry <{shape.tag}> in link {link!r} "
        "(supported: mesh, box, cylinder, sphere)"
    )


def _urdf_parts(path: Path) -> list[_Part]:
    """The visual geometry of a URDF file, placed by link, joint and visual origins."""
    try:
        root = ET.parse(path).getroot()
    except (ET.ParseError, OSError) as exc:
        raise ValueError(f"cannot read URDF file {path}: {exc}") from exc
    if root.tag != "robot":
        raise ValueError(f"{path}: not a URDF file (root element <{root.tag}>, expected <robot>)")
    named = _urdf_materials(root)
    poses = _urdf_link_poses(root, path)
    parts: list[_Part] = []
    for name, link in {link.get("name"): link for link in root.findall("link")}.items():
        for vis in link.findall("visual") or link.findall("collision"):
            geom = vis.find("geometry")
            if geom is None or len(geom) == 0:
                continue
            t = poses[name] @ _origin(vis.find("origin"), f"link {name!r}")
            rgba = _urdf_rgba(vis.find("material"), named)
            shape = geom[0]
            if shape.tag == "mesh":
                fname = shape.get("filename")
                if not fname:
                    raise ValueError(f"{path}: <mesh> without filename in link {name!r}")
                scale = np.array(_floats(shape.get("scale"), 3, (1.0, 1.0, 1.0), "mesh scale"))
                for v, f, vc, fc in _trimesh_parts(_resolve_urdf_mesh(fname, path)):
                    if vc is None and fc is None and rgba is not None:
                        fc = np.tile(np.asarray(rgba, dtype=np.float64), (len(f), 1))
                    parts.append((_apply(t, v * scale), f, vc, fc))
                continue
            prim = _urdf_primitive(shape, path, name)
            f = np.asarray(prim.faces, dtype=np.int64)
            fc = np.tile(np.asarray(rgba or _DEFAULT_RGBA, dtype=np.float64), (len(f), 1))
            parts.append((_apply(t, np.asarray(prim.vertices, np.float64)), f, None, fc))
    return parts


def _merge(
    parts: list[_Part],
) -> tuple[np.ndarray, np.ndarray, np.ndarray | None, np.ndarray | None]:
    """Concatenate parts, keeping vertex colours when every coloured part has them."""
    verts, faces, offset = [], [], 0
    for v, f, _, _ in parts:
        verts.append(v)
        faces.append(f + offset)
        offset += len(v)
    vertices = np.concatenate(verts) if verts else np.zeros((0, 3))
    all_faces = np.concatenate(faces) if faces else np.zeros((0, 3), dtype=np.int64)
    has_v = [vc is not None for _, _, vc, _ in parts]
    has_f = [fc is not None for _, _, _, fc in parts]
    if not any(has_v) and not any(has_f):
        return vertices, all_faces, None, None
    default = np.asarray(_DEFAULT_RGBA, dtype=np.float64)
    if not any(has_f):
        vcols = [vc if vc is not None else np.tile(default, (len(v), 1)) for v, _, vc, _ in parts]
        return vertices, all_faces, np.concatenate(vcols), None
    fcols = []
    for _v, f, vc, fc in parts:
        if fc is not None:
            fcols.append(fc)
        elif vc is not None:
            fcols.append(vc[f].mean(axis=1))
        else:
            fcols.append(np.tile(default, (len(f), 1)))
    return vertices, all_faces, None, np.concatenate(fcols)


def _cross_z_share(a: np.ndarray, b: np.ndarray, c: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Signed ``n_z / |n|`` of the face normals and twice the face areas ``|n|``."""
    u, w = b - a, c - a
    nx = u[:, 1] * w[:, 2] - u[:, 2] * w[:, 1]
    ny = u[:, 2] * w[:, 0] - u[:, 0] * w[:, 2]
    nz = u[:, 0] * w[:, 1] - u[:, 1] * w[:, 0]
    norm = np.sqrt(nx * nx + ny * ny + nz * nz)
    with np.errstate(invalid="ignore", divide="ignore"):
        share = np.where(norm > 0, nz / norm, 0.0)
    return share, norm


def _floor_height(v: np.ndarray, f: np.ndarray, source: str) -> float:
    """Height of the lowest large horizontal surface (see the module docstring)."""
    a, b, c = v[f[:, 0]], v[f[:, 1]], v[f[:, 2]]
    share, norm = _cross_z_share(a, b, c)
    horiz = (norm > 0) & (np.abs(share) >= _HORIZONTAL_COS)
    if not horiz.any():
        raise ValueError(f"{source}: no floor found (the mesh has no horizontal surface)")
    z = (a[horiz, 2] + b[horiz, 2] + c[horiz, 2]) / 3.0
    w = 0.5 * norm[horiz]
    up = share[horiz] > 0
    idx = np.floor((z - z.min()) / _FLOOR_BIN).astype(np.int64)
    hist = np.bincount(idx, weights=w)
    lo = int(np.flatnonzero(hist >= _FLOOR_SHARE * hist.max())[0])
    sel = (idx >= lo - 1) & (idx <= lo + 1)
    # Prefer the upward-facing faces there (the top of a floor slab, not its underside).
    if w[sel & up].sum() >= _FLOOR_SHARE * w[sel].sum():
        sel &= up
    zs, ws = z[sel], w[sel]
    order = np.argsort(zs)
    cum = np.cumsum(ws[order])
    return float(zs[order][np.searchsorted(cum, 0.5 * cum[-1])])  # area-weighted median


def _storey_floor(z: np.ndarray, w: np.ndarray, xy: np.ndarray, side: tuple[np.ndarray, ...],
                  sel: np.ndarray) -> float | None:
    """The height of the upward faces ``sel`` if walls stand on them (else ``None``)."""
    zs, ws = z[sel], w[sel]
    order = np.argsort(zs)
    cum = np.cumsum(ws[order])
    h = float(zs[order][np.searchsorted(cum, 0.5 * cum[-1])])  # area-weighted median
    lo, hi = xy[sel].min(axis=0), xy[sel].max(axis=0)
    s_lo, s_hi, s_w = side  # (n, 3) corners' minimum and maximum, areas of the side faces
    near = ((s_lo[:, 2] < h + 1.5) & (s_hi[:, 2] > h + 0.1)
            & (s_hi[:, :2] >= lo).all(axis=1) & (s_lo[:, :2] <= hi).all(axis=1))
    return h if s_w[near].sum() >= _STOREY_WALLS * ws.sum() else None


def _upper_floors(v: np.ndarray, f: np.ndarray) -> tuple[float, ...]:
    """Heights of the floors of the upper storeys of a mesh whose ground floor is at z = 0."""
    a, b, c = v[f[:, 0]], v[f[:, 1]], v[f[:, 2]]
    share, norm = _cross_z_share(a, b, c)
    z = (a[:, 2] + b[:, 2] + c[:, 2]) / 3.0
    w = 0.5 * norm
    horiz = (norm > 0) & (np.abs(share) >= _HORIZONTAL_COS)
    up = horiz & (share > 0)
    ground = horiz & (np.abs(z) <= 1.5 * _FLOOR_BIN)
    if not w[up & ground].sum() >= _ORIENTED_SHARE * w[ground].sum():
        return ()  # faces not consistently oriented: floors and ceilings cannot be told apart
    side = (norm > 0) & (np.abs(share) < _HORIZONTAL_COS)
    lo = np.minimum(np.minimum(a[side], b[side]), c[side])
    hi = np.maximum(np.maximum(a[side], b[side]), c[side])
    zu, wu = z[up], w[up]
    xyu = (a[up, :2] + b[up, :2] + c[up, :2]) / 3.0
    idx = np.round(zu / _FLOOR_BIN).astype(np.int64)
    keep = idx >= 0
    hist = np.bincount(idx[keep], weights=wu[keep])
    floors, last = [], 0.0
    for i in np.flatnonzero(hist >= _FLOOR_SHARE * hist.max()):
        if i * _FLOOR_BIN < last + _MIN_STOREY:
            continue
        h = _storey_floor(zu, wu, xyu, (lo, hi, w[side]), (idx >= i - 1) & (idx <= i + 1))
        if h is not None and h >= last + _MIN_STOREY - _FLOOR_BIN:
            floors.append(h)
            last = h
    return tuple(floors)


def _facing_areas(v: np.ndarray, f: np.ndarray) -> np.ndarray:
    """Total area of the faces facing each axis (normal within about 25 degrees of it)."""
    n = np.cross(v[f[:, 1]] - v[f[:, 0]], v[f[:, 2]] - v[f[:, 0]])
    area = np.linalg.norm(n, axis=1)
    ok = area > 0
    facing = np.abs(n[ok]) >= _HORIZONTAL_COS * area[ok, None]
    return 0.5 * (facing * area[ok, None]).sum(axis=0)


def _check_faces(v: np.ndarray, f: np.ndarray, p: Path) -> None:
    """Refuse a mesh without usable triangles (bad indices, or every face of zero area)."""
    if len(f) == 0:
        raise ValueError(f"mesh file {p} has no faces")
    if f.min() < 0 or f.max() >= len(v):
        raise ValueError(f"mesh file {p}: faces index vertices that do not exist (the file is corrupt)")
    if not np.isfinite(v).all():
        raise ValueError(f"mesh file {p} has non-finite vertex coordinates")
    if not (np.linalg.norm(np.cross(v[f[:, 1]] - v[f[:, 0]], v[f[:, 2]] - v[f[:, 0]]), axis=1) > 0).any():
        raise ValueError(f"mesh file {p} is degenerate: all its {len(f)} faces have zero area")


def _axis_and_units_notes(v: np.ndarray, f: np.ndarray, p: Path, z_up: bool, assumed: bool,
                          scale: float) -> list[str]:
    """Warnings on a mesh as read (world frame, z up): an up axis that looks wrong, odd sizes."""
    notes = []
    areas, extent = _facing_areas(v, f), np.ptp(v, axis=0)
    # in the world frame the other candidate up axis is y (a file read Z-up that is Y-up, or the reverse)
    if assumed and areas[1] > 2.0 * areas[2] and extent[2] > extent[1]:
        told = "Z-up (the default for OBJ, PLY and URDF files)" if z_up else "Y-up (the glTF convention)"
        other, flag = ("Y-up", "z_up=False, on the command line --scene-up y") if z_up else (
            "Z-up", "z_up=True, on the command line --scene-up z")
        notes.append(
            f"mesh file {p} is read {told}, but it looks {other}: its horizontal faces would cover "
            f"{areas[2]:.0f} m² against {areas[1]:.0f} m² facing the other axis, and it would reach "
            f"{float(v[:, 2].max()):.0f} m above its floor; if it is {other}, pass {flag}")
    width = float(max(extent[0], extent[1]))
    if width > 100.0 or width < 1.0 or extent[2] > 50.0:
        hint = "if its units are not metres, pass scale= (0.01 for centimetres, 0.001 for millimetres)" \
            if width > 100.0 or extent[2] > 50.0 else "if its units are not metres, pass scale= (e.g. 1000 for km)"
        notes.append(
            f"mesh file {p} is {extent[0]:.1f} m x {extent[1]:.1f} m and {extent[2]:.1f} m tall at scale "
            f"{scale:g}, unusual for an indoor scene; {hint}")
    return notes


def _warn_once(notes: list[str]) -> None:
    """Warn in the process that loads a scene first (not again in each worker process)."""
    import multiprocessing
    import warnings

    if multiprocessing.parent_process() is None:
        for note in notes:
            warnings.warn(note, UserWarning, stacklevel=4)


@lru_cache(maxsize=16)
def _notes(path: str, mtime: int, size: int, scale: float, z_up: bool, assumed: bool) -> tuple[str, ...]:
    """The warnings on a mesh as read (computed once per file and reading)."""
    mesh = _load_cached(path, mtime, size, scale, z_up)
    notes = _axis_and_units_notes(mesh.vertices, mesh.faces, Path(path), z_up, assumed, scale)
    _warn_once(notes)
    return tuple(notes)


@lru_cache(maxsize=4)
def _load_cached(path: str, _mtime: int, _size: int, scale: float, z_up: bool) -> MeshData:
    p = Path(path)
    parts = _urdf_parts(p) if p.suffix.lower() == ".urdf" else _trimesh_parts(p)
    v, f, vc, fc = _merge(parts)
    _check_faces(v, f, p)
    if not z_up:  # Y-up -> Z-up: (x, y, z) -> (x, -z, y)
        v = np.stack([v[:, 0], -v[:, 2], v[:, 1]], axis=1)
    v = v * scale
    if not np.isfinite(v).all():
        raise ValueError(f"mesh file {p} has non-finite vertex coordinates")
    floor_z = _floor_height(v, f, str(p))
    v = v - np.array([0.0, 0.0, floor_z])
    floors = (0.0, *_upper_floors(v, f))
    arrays = [v, f, vc, fc]
    for a in arrays:
        if a is not None:
            a.flags.writeable = False
    return MeshData(
        vertices=v.astype(np.float64, copy=False),
        faces=f.astype(np.int64, copy=False),
        vertex_colors=vc,
        face_colors=fc,
        floor_offset=floor_z,
        source=str(p),
        floors=floors,
    )


@lru_cache(maxsize=4)
def _load_floor(path: str, mtime: int, size: int, scale: float, z_up: bool, floor: int) -> MeshData:
    """The mesh shifted so that its floor ``floor`` lies at z = 0."""
    mesh = _load_cached(path, mtime, size, scale, z_up)
    if floor == 0:
        return mesh
    if not 0 <= floor < len(mesh.floors):
        raise ValueError(
            f"mesh file {path} has {len(mesh.floors)} floor(s) (at "
            f"{', '.join(f'{h:.2f}' for h in mesh.floors)} m), no floor {floor}")
    h = mesh.floors[floor]
    v = mesh.vertices - np.array([0.0, 0.0, h])
    v.flags.writeable = False
    return MeshData(vertices=v, faces=mesh.faces, vertex_colors=mesh.vertex_colors,
                    face_colors=mesh.face_colors, floor_offset=mesh.floor_offset + h, source=mesh.source,
                    floors=tuple(x - h for x in mesh.floors), floor=floor)


def _check_path(path: str | os.PathLike) -> Path:
    p = Path(path)
    if not p.exists():
        raise FileNotFoundError(f"mesh file not found: {p}")
    if not p.is_file():
        raise ValueError(f"mesh path is not a file: {p}")
    if p.suffix.lower() not in MESH_SUFFIXES:
        raise ValueError(
            f"unsupported mesh file extension {p.suffix!r} of {p}; supported: "
            f"{', '.join(MESH_SUFFIXES)}"
        )
    return p


def _resolve_z_up(p: Path, z_up: bool | None) -> bool:
    if z_up is None:
        return p.suffix.lower() not in _Y_UP_SUFFIXES
    if not isinstance(z_up, (bool, np.bool_)):
        raise TypeError(f"z_up must be True, False or None, got {z_up!r}")
    return bool(z_up)


def _check_scale(scale: float) -> float:
    try:
        s = float(scale)
    except (TypeError, ValueError) as exc:
        raise TypeError(f"scale must be a number, got {scale!r}") from exc
    if not (math.isfinite(s) and s > 0):
        raise ValueError(f"scale must be a positive finite number, got {scale!r}")
    return s


def load_mesh(path: str | os.PathLike, scale: float = 1.0, z_up: bool | None = None, floor: int = 0) -> MeshData:
    """Read a mesh file into the world frame (metres, z up, floor at z = 0).

    Results are cached per (file, modification time, scale, z_up); the arrays are read-only.

    Args:
        path: an ``.obj``, ``.glb``, ``.gltf``, ``.ply`` or ``.urdf`` file.
        scale: uniform scale to metres, applied before the floor is found.
        z_up: whether the file is Z-up. ``None``: GLB/GLTF are Y-up (rotated), others Z-up.
        floor: which floor (storey) lies at z = 0: 0 the ground floor, 1 the one above, ...
            (``MeshData.floors`` lists their heights).

    Returns:
        A :class:`MeshData`.

    Raises:
        FileNotFoundError: if the file (or a mesh a URDF references) does not exist.
        ValueError: for an unsupported extension, an unreadable file, a mesh without faces,
            a degenerate one (every face of zero area, or faces indexing missing vertices), or a
            mesh without a horizontal floor surface.
        TypeError: for a non-numeric ``scale`` or a non-boolean ``z_up``.

    Warns:
        UserWarning: once per file, when the up axis was not given and the file looks like it
            has the other one (faces facing y cover twice the area of those facing z, and the
            height would exceed the depth), or when its size is unusual for an indoor scene
            (wider than 100 m or narrower than 1 m, taller than 50 m): both name the file, the
            figures and the argument to pass. A mesh need not be watertight (scans never are):
            only its surfaces are used.
    """
    p = _check_path(path)
    s = _check_scale(scale)
    up = _resolve_z_up(p, z_up)
    st = p.stat()
    key = (str(p.resolve()), st.st_mtime_ns, st.st_size, s, up)
    if isinstance(floor, bool) or not isinstance(floor, (int, np.integer)):
        raise TypeError(f"floor must be an int, got {floor!r}")
    mesh = _load_floor(*key, int(floor))
    _notes(*key, z_up is None)
    return mesh


def scene_from_mesh(
    path: str | os.PathLike,
    scene_id: str | None = None,
    scale: float = 1.0,
    z_up: bool | None = None,
    floor: int = 0,
) -> SceneSpec:
    """A :class:`SceneSpec` for a mesh file (see :func:`load_mesh` for the arguments).

    The scene's ``bounds`` are the mesh's x-y extent plus 0.1 m, ``wall_height`` its top above
    the scene's floor (at least 0.5 m), ``mesh_path`` the absolute file path, ``mesh_z_up`` the
    resolved axis convention and ``mesh_floor`` the floor, so ``load_mesh(spec.mesh_path,
    spec.mesh_scale, spec.mesh_z_up, spec.mesh_floor)`` gives the same mesh back. ``scene_id``
    defaults to the file's stem. ``metadata["floors"]`` holds the heights of all the mesh's
    floors above its ground floor.

    Raises:
        FileNotFoundError, ValueError, TypeError: as :func:`load_mesh`; ValueError also when
            the mesh is flat in x or y.
    """
    p = _check_path(path)
    up = _resolve_z_up(p, z_up)
    mesh = load_mesh(p, scale=scale, z_up=z_up, floor=floor)
    lo, hi = mesh.bounds
    if not (hi[0] > lo[0] and hi[1] > lo[1]):
        raise ValueError(f"mesh file {p} has no extent in x or y (bounds {lo} .. {hi})")
    pad = 0.1
    bounds = (float(lo[0] - pad), float(lo[1] - pad), float(hi[0] + pad), float(hi[1] + pad))
    ground = mesh.floors[0]
    return SceneSpec(
        scene_id=scene_id if scene_id is not None else p.stem,
        bounds=bounds,
        wall_height=max(float(hi[2]), 0.5),
        mesh_path=str(p.resolve()),
        mesh_scale=_check_scale(scale),
        mesh_z_up=up,
        mesh_floor=int(floor),
        metadata={
            "source": "mesh",
            "num_vertices": int(len(mesh.vertices)),
            "num_faces": int(len(mesh.faces)),
            "floor_offset": mesh.floor_offset,
            "z_range": (float(lo[2]), float(hi[2])),
            "floors": tuple(float(h - ground) for h in mesh.floors),
        },
    )


def _bucket(k: np.ndarray) -> np.ndarray:
    """Round subdivision counts up to a few values (exact up to 8, then x1.25 steps)."""
    k = np.maximum(k, 1)
    big = k > 8
    steps = np.ceil(np.log(np.where(big, k, 8) / 8.0) / np.log(1.25) - 1e-9)
    return np.where(big, np.ceil(8.0 * 1.25**steps).astype(np.int64), k)


def _barycentric(k: int) -> np.ndarray:
    """``(P, 3)`` barycentric weights of a triangle's grid with ``k`` steps per edge."""
    i, j = np.meshgrid(np.arange(k + 1), np.arange(k + 1), indexing="ij")
    keep = i + j <= k
    a, b = i[keep] / k, j[keep] / k
    return np.stack([a, b, 1.0 - a - b], axis=1)


def _subdivisions(tri: np.ndarray, resolution: float) -> np.ndarray:
    """Steps per edge of each triangle's sample grid (points at most ``resolution / 2`` apart)."""
    if len(tri) == 0:
        return np.zeros(0, dtype=np.int64)
    edges = np.stack(
        [
            np.linalg.norm(tri[:, 1] - tri[:, 0], axis=1),
            np.linalg.norm(tri[:, 2] - tri[:, 1], axis=1),
            np.linalg.norm(tri[:, 0] - tri[:, 2], axis=1),
        ],
        axis=1,
    )
    return _bucket(np.ceil(edges.max(axis=1) / (resolution / 2.0)).astype(np.int64))


def _n_points(k: np.ndarray) -> int:
    """Number of sample points of triangles with ``k`` steps per edge."""
    return int(((k + 1) * (k + 2) // 2).sum())


def _splat(
    grid: np.ndarray,
    tri: np.ndarray,
    origin: tuple[float, float],
    resolution: float,
    z_lo: float,
    z_hi: float,
    strict: bool,
    both_sides: bool,
    progress: Callable[[int], None] | None = None,
) -> None:
    """Mark the cells hit by points sampled on triangles (spacing <= resolution / 2) in a z band.

    ``progress(n)`` is called after each chunk of ``n`` sample points.
    """
    if len(tri) == 0:
        return
    ny, nx = grid.shape
    k = _subdivisions(tri, resolution)
    flat = grid.reshape(-1)
    itype = np.int32 if grid.size < 2**31 - 1 else np.int64  # half the memory traffic of int64
    # triangle corners in cell units: a point's cell coordinates are then one matrix product
    cells = np.empty_like(tri)
    cells[..., 0] = (tri[..., 0] - origin[0]) / resolution
    cells[..., 1] = (tri[..., 1] - origin[1]) / resolution
    cells[..., 2] = tri[..., 2]
    for kv in np.unique(k):
        bary_t = np.ascontiguousarray(_barycentric(int(kv)).T)  # (3, P)
        sel = np.flatnonzero(k == kv)
        chunk = max(1, _MAX_POINTS_PER_CHUNK // bary_t.shape[1])
        for start in range(0, len(sel), chunk):
            t = cells[sel[start : start + chunk]]
            z = t[:, :, 2] @ bary_t  # (T, P), BLAS
            band = (z > z_lo) & (z < z_hi) if strict else (z >= z_lo) & (z <= z_hi)
            whole = bool(band.all())
            gx, gy = t[:, :, 0] @ bary_t, t[:, :, 1] @ bary_t
            gx, gy = (gx.ravel(), gy.ravel()) if whole else (gx[band], gy[band])
            for eps in (-_EDGE_EPS, _EDGE_EPS) if both_sides else (0.0,):
                # a point on a cell edge marks both cells when ``both_sides`` (conservative)
                ix = np.floor(gx + eps if eps else gx).astype(itype)
                iy = np.floor(gy + eps if eps else gy).astype(itype)
                if ix.size and (ix.min() < 0 or ix.max() >= nx or iy.min() < 0 or iy.max() >= ny):
                    ok = (ix >= 0) & (ix < nx) & (iy >= 0) & (iy < ny)
                    ix, iy = ix[ok], iy[ok]
                flat[iy * nx + ix] = True
            if progress is not None:
                progress(z.size)


def mesh_navigability(
    mesh: MeshData,
    bounds: tuple[float, float, float, float],
    resolution: float,
    agent_height: float,
    max_step: float = 0.1,
    progress: Callable[[int, int], None] | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """Floor and obstacle grids of a mesh.

    Cell ``(iy, ix)`` is centred at ``(xmin + (ix + 0.5) * res, ymin + (iy + 0.5) * res)``; the
    grids have shape ``(ceil((ymax - ymin) / res), ceil((xmax - xmin) / res))``. The triangles
    are sampled densely (points at most ``resolution / 2`` apart) and the points binned:

    * ``floor``: a point of a roughly horizontal face (within about 25 degrees) at
      ``|z| <= max_step`` lies in the cell;
    * ``obstacle``: a point of any face at ``max_step < z < agent_height`` lies in the cell.

    Only surfaces are seen: the inside of a closed solid whose top is above ``agent_height``
    (a hollow pillar) is enclosed by obstacle cells but not marked itself; it stays an
    unreachable island of the navigation grid. Points on a cell edge mark both cells of the
    obstacle grid (conservative).

    Args:
        mesh: from :func:`load_mesh` (floor at z = 0).
        bounds: ``(xmin, ymin, xmax, ymax)`` of the grid.
        resolution: cell size in metres.
        agent_height: geometry at or above this height does not block the agent.
        max_step: the highest step the agent climbs; lower geometry is floor, not obstacle.
        progress: called as ``progress(done, total)`` with the points sampled so far.

    Returns:
        ``(floor, obstacle)``, boolean arrays of shape ``(ny, nx)``.

    Raises:
        ValueError: on bad bounds or sizes, or when no floor lies inside ``bounds``.
    """
    xmin, ymin, xmax, ymax = (float(b) for b in bounds)
    if not (xmax > xmin and ymax > ymin):
        raise ValueError(f"empty bounds {bounds}")
    if not (resolution > 0 and math.isfinite(resolution)):
        raise ValueError(f"resolution must be > 0, got {resolution}")
    if not max_step >= 0:
        raise ValueError(f"max_step must be >= 0, got {max_step}")
    if not agent_height > max_step:
        raise ValueError(f"agent_height ({agent_height}) must exceed max_step ({max_step})")
    nx = int(math.ceil((xmax - xmin) / resolution))
    ny = int(math.ceil((ymax - ymin) / resolution))
    floor = np.zeros((ny, nx), dtype=bool)
    obstacle = np.zeros((ny, nx), dtype=bool)
    v, f = mesh.vertices, mesh.faces
    a, b, c = v[f[:, 0]], v[f[:, 1]], v[f[:, 2]]
    lo = np.minimum(np.minimum(a, b), c)
    hi = np.maximum(np.maximum(a, b), c)
    inside = (hi[:, 0] >= xmin) & (lo[:, 0] <= xmax) & (hi[:, 1] >= ymin) & (lo[:, 1] <= ymax)
    share, _ = _cross_z_share(a, b, c)
    floor_faces = (
        inside
        & (np.abs(share) >= _HORIZONTAL_COS)
        & (lo[:, 2] <= max_step)
        & (hi[:, 2] >= -max_step)
    )
    obst_faces = inside & (hi[:, 2] > max_step) & (lo[:, 2] < agent_height)
    del a, b, c, lo, hi, share
    origin = (xmin, ymin)
    floor_tri, obst_tri = v[f[floor_faces]], v[f[obst_faces]]
    total = _n_points(_subdivisions(floor_tri, resolution)) + _n_points(_subdivisions(obst_tri, resolution))
    done = [0]

    def step(n: int) -> None:
        done[0] += n
        if progress is not None:
            progress(done[0], total)

    _splat(floor, floor_tri, origin, resolution, -max_step, max_step,
           strict=False, both_sides=False, progress=step)
    del floor_tri
    _splat(obstacle, obst_tri, origin, resolution, max_step, agent_height,
           strict=True, both_sides=True, progress=step)
    if not floor.any():
        raise ValueError(
            f"no floor found in bounds {bounds}: no horizontal surface at |z| <= {max_step} m"
            f" ({mesh.source or 'mesh'})"
        )
    return floor, obstacle
