"""The pybullet world: builds a scene's geometry and renders the agent's camera.

pybullet is used only as a renderer here (one ``BulletClient`` in DIRECT mode per world);
agent motion and collisions are resolved on the navigation grid, as Habitat does on its navmesh.
Scene geometry is uploaded as few, merged meshes (one per colour), with faces that can never be
seen (box bottoms, wall tops at the ceiling) left out, because TinyRenderer's cost grows with
the triangles it draws — above all with the pixels it fills. Depth-only TinyRenderer worlds of
procedural houses therefore rasterise only the furniture: the floor and ceiling planes and, for an
untilted camera, the floor-to-ceiling boxes (the walls) are ray-cast in closed form, one 2-D ray
per image column (see :class:`BulletWorld`).
"""

from __future__ import annotations

import contextlib
import functools
import hashlib
import io
import math
import os
import sys
import tempfile
import zlib
from collections import defaultdict
from typing import Any

import numpy as np

from sb3_egonav.console import PYBULLET_BANNER, drop_c_output_lines
from sb3_egonav.scenes.mesh import load_mesh
from sb3_egonav.scenes.spec import Box, SceneSpec
from sb3_egonav.sim.camera import CameraSpec
from sb3_egonav.sim.textures import surface_texture, surface_uvs, write_tga

__all__ = ["BulletWorld", "RENDERERS", "box_triangles", "import_pybullet"]

RENDERERS = ("tiny", "egl")

# For each face: (axis, sign). Vertices of a face in counter-clockwise order seen from outside.
_FACES = [(0, 1), (0, -1), (1, 1), (1, -1), (2, 1), (2, -1)]
#: A frame with non-finite depths is rendered again up to this many times, each time this many
#: metres further along x and y (see :meth:`BulletWorld.render`).
_NUDGES, _NUDGE = 3, 1e-6


def _flush_c_stdout() -> None:
    try:
        import ctypes

        ctypes.CDLL(None).fflush(None)
    except (OSError, AttributeError):
        pass


@contextlib.contextmanager
def _quiet_stdout():
    """Silence C-level writes to stdout (file descriptor 1) for the duration."""
    try:
        sys.stdout.flush()
        saved = os.dup(1)
    except (OSError, ValueError, AttributeError):  # no real fd 1 (some notebook kernels)
        yield
        return
    try:
        with open(os.devnull, "w") as devnull:
            os.dup2(devnull.fileno(), 1)
            yield
            _flush_c_stdout()
    finally:
        os.dup2(saved, 1)
        os.close(saved)


def import_pybullet() -> Any:
    """The ``pybullet`` module, imported (the first time in a process) with its build-time
    banner filtered out of standard error; nothing else it prints is hidden.

    pybullet's extension prints ``pybullet build time: <date>`` from C when it is first imported,
    which in a run with worker processes (evaluation, egomotion collection, vector envs)
    interleaves one banner per worker with the progress bars.
    """
    if "pybullet" not in sys.modules:
        with drop_c_output_lines(PYBULLET_BANNER, fd=2):
            import pybullet  # noqa: F401
    return sys.modules["pybullet"]


class _BoxArrays:
    """Boxes as arrays (centres, yaw cosines and sines, half extents) for vectorised tests."""

    def __init__(self, boxes: list[Box]) -> None:
        self.centers = np.asarray([b.center for b in boxes], dtype=np.float64).reshape(-1, 3)
        yaw = np.asarray([b.yaw for b in boxes], dtype=np.float64)
        self.cos, self.sin = np.cos(yaw)[:, None], np.sin(yaw)[:, None]
        self.half = np.asarray([b.half_extents for b in boxes], dtype=np.float64).reshape(-1, 3)


def _inside_any(
    points: np.ndarray, boxes: list[Box] | _BoxArrays, skip: int, regions: np.ndarray | None
) -> np.ndarray:
    """Which of ``points`` (N, 3) lie inside a box other than ``skip`` or outside every region."""
    arr = boxes if isinstance(boxes, _BoxArrays) else _BoxArrays(boxes)
    d = points[None, :, :] - arr.centers[:, None, :]  # (B, N, 3)
    lx = arr.cos * d[..., 0] + arr.sin * d[..., 1]
    ly = -arr.sin * d[..., 0] + arr.cos * d[..., 1]
    inside = (
        (np.abs(lx) <= arr.half[:, 0:1])
        & (np.abs(ly) <= arr.half[:, 1:2])
        & (np.abs(d[..., 2]) <= arr.half[:, 2:3])
    )
    if 0 <= skip < len(inside):
        inside[skip] = False
    covered = inside.any(axis=0)
    if regions is not None and len(regions):
        x, y = points[:, 0:1], points[:, 1:2]
        inside = ((x >= regions[:, 0]) & (x <= regions[:, 2]) & (y >= regions[:, 1]) & (y <= regions[:, 3])).any(axis=1)
        covered |= ~inside
    return covered


def box_triangles(
    box: Box,
    ceiling: float,
    others: list[Box] | _BoxArrays | None = None,
    index: int = -1,
    regions: np.ndarray | None = None,
) -> tuple[list, list, list]:
    """Vertices, triangle indices and normals of the faces of a box that can ever be seen.

    Left out: the bottom face on the floor, a top face at the ceiling, and (when ``others`` /
    ``regions`` are given) faces entirely covered by other boxes or facing the outside of the
    house's floor regions.
    """
    c, s = math.cos(box.yaw), math.sin(box.yaw)
    hx, hy, hz = box.half_extents
    cx, cy, cz = box.center
    verts: list[list[float]] = []
    idx: list[int] = []
    nrm: list[list[float]] = []
    for axis, sign in _FACES:
        if axis == 2 and sign < 0 and box.z_min <= 1e-3:
            continue  # bottom face on the floor
        if axis == 2 and sign > 0 and box.z_max >= ceiling - 1e-3:
            continue  # top face hidden by the ceiling
        a1, a2 = (axis + 1) % 3, (axis + 2) % 3
        n_local = [0.0, 0.0, 0.0]
        n_local[axis] = float(sign)
        n_world = [c * n_local[0] - s * n_local[1], s * n_local[0] + c * n_local[1], n_local[2]]
        corners = []
        for s1, s2 in ((-1, -1), (1, -1), (1, 1), (-1, 1)):
            q = [0.0, 0.0, 0.0]
            q[axis] = float(sign)
            q[a1] = float(s1)
            q[a2] = float(s2)
            lx, ly, lz = q[0] * hx, q[1] * hy, q[2] * hz
            corners.append([cx + c * lx - s * ly, cy + s * lx + c * ly, cz + lz])
        if others is not None:
            pts = np.asarray(corners)
            centre = pts.mean(axis=0)
            samples = np.concatenate([centre + 0.9 * (pts - centre), centre[None]], axis=0)
            samples = samples + 0.02 * np.asarray(n_world)
            samples[:, 2] = np.clip(samples[:, 2], 0.01, ceiling - 0.01)
            face_regions = regions if axis != 2 else None
            if _inside_any(samples, others, index, face_regions).all():
                continue
        base = len(verts)
        verts.extend(corners)
        nrm.extend([n_world] * 4)
        tri = [0, 1, 2, 0, 2, 3] if sign > 0 else [0, 2, 1, 0, 3, 2]
        idx.extend(base + t for t in tri)
    return verts, idx, nrm


def _full_height_boxes(spec: SceneSpec) -> tuple[int, ...]:
    """Indices of the boxes standing from the floor to the ceiling (the analytic walls)."""
    top = spec.wall_height - 1e-3
    return tuple(k for k, b in enumerate(spec.boxes) if b.z_min <= 1e-3 and b.z_max >= top)


@functools.lru_cache(maxsize=256)
def _scene_shapes(
    spec: SceneSpec, walls: bool, planes: bool, max_verts: int, uvs: bool = False
) -> tuple[tuple[tuple, tuple], ...]:
    """The rasterised geometry of a scene: ``((surface kind, colour), (vertices, indices,
    normals, texture coordinates or None))`` per visual shape, in draw order.

    Remembered per scene (a few hundred vertices each), so that a worker switching between
    houses builds each one's triangles once. The remembered sequences are also what pybullet is
    handed: its ``createVisualShape`` keeps a reference to every sequence it is given, so a
    fresh list per scene load would stay alive for good, and these stay alive anyway.

    Draw order matters to TinyRenderer: walls first, then furniture, then the large floor and
    ceiling quads, so that the hidden parts of later bodies fail the cheap depth test instead of
    being shaded and overwritten.
    """
    groups: dict[tuple, tuple[list, list, list]] = defaultdict(lambda: ([], [], []))
    shapes: list[tuple[tuple, tuple]] = []

    def add(kind, color, tri):
        key = (kind, tuple(round(float(v), 3) for v in color))
        verts, idx, nrm = groups[key]
        if len(verts) + len(tri[0]) > max_verts:
            shapes.append((key, groups.pop(key)))
            verts, idx, nrm = groups[key]
        base = len(verts)
        verts.extend(tri[0])
        idx.extend(base + i for i in tri[1])
        nrm.extend(tri[2])

    boxes = list(spec.boxes)
    regions = np.asarray(spec.floor_regions, dtype=np.float64).reshape(-1, 4)
    arrays = _BoxArrays(boxes)
    analytic = set(_full_height_boxes(spec)) if walls else set()
    for k in sorted(range(len(boxes)), key=lambda k: boxes[k].kind != "wall"):
        if k not in analytic:
            add(boxes[k].kind, boxes[k].color, box_triangles(boxes[k], spec.wall_height, arrays, k, regions if len(regions) else None))
    for x0, y0, x1, y1 in spec.floor_regions if not planes else ():
        add("floor", spec.floor_color, _quad(x0, y0, x1, y1, 0.0, True))
        add("ceiling", spec.ceiling_color, _quad(x0, y0, x1, y1, spec.wall_height, False))
    shapes.extend(groups.items())
    return tuple(
        (key, (*(tuple(part) for part in data), tuple(surface_uvs(data[0], data[2]).tolist()) if uvs else None))
        for key, data in shapes
        if data[1]
    )


@functools.lru_cache(maxsize=64)
def _texture_image(kind: str, seed: int) -> np.ndarray:
    """A surface kind's texture for a scene seed (remembered: workers revisit houses)."""
    return surface_texture(kind, seed=seed)


def _quad(x0: float, y0: float, x1: float, y1: float, z: float, up: bool) -> tuple[list, list, list]:
    verts = [[x0, y0, z], [x1, y0, z], [x1, y1, z], [x0, y1, z]]
    idx = [0, 1, 2, 0, 2, 3] if up else [0, 2, 1, 0, 3, 2]
    n = [0.0, 0.0, 1.0 if up else -1.0]
    return verts, idx, [n] * 4


class BulletWorld:
    """A pybullet client holding one scene at a time, and the agent's camera.

    Args:
        camera: the camera to render.
        renderer: ``"tiny"`` (TinyRenderer, CPU, default) or ``"egl"`` (hardware OpenGL through
            pybullet's EGL plugin; raises ``RuntimeError`` where EGL is unavailable).
        rgb: whether RGB images are wanted (depth is always rendered).
        textures: with RGB, give the boxes, floor and ceiling of a scene seamless procedural
            textures (wood planks, plaster, fabric; :mod:`sb3_egonav.sim.textures`) that modulate
            their colours, drawn per scene from its id; False: flat colours. A user's mesh keeps
            its flat colour. Depth is the same either way.
        analytic_planes: for depth-only TinyRenderer cameras in procedural houses, leave the
            floor and ceiling out of the rasterised geometry and fill the pixels that hit
            nothing with the exact depth of the floor plane (rays going down) or the ceiling
            plane (rays going up). The house is closed by walls and every box stands between
            the two planes, so a ray that misses every box meets one of them first; the depth
            image equals the full rendering (tested) at a much lower rasterisation cost.
        analytic_walls: with analytic planes and an untilted camera, also leave the boxes that
            stand from the floor to the ceiling (the walls) out of the rasterised geometry: a
            pixel's ray then meets such a box where the 2-D ray of its image column enters the
            box's footprint, at an optical depth that is the same for the whole column (the
            column's rays differ only in their vertical slope), so one vectorised 2-D ray cast
            per column replaces filling most of the image. Each pixel's depth is the nearest of
            the rasterised furniture, the walls and the planes: the same image (tested).
    """

    # pybullet refuses meshes with more vertices than this in one shape
    _MAX_VERTS = 8000

    def __init__(
        self,
        camera: CameraSpec,
        renderer: str = "tiny",
        rgb: bool = False,
        textures: bool = False,
        analytic_planes: bool = True,
        analytic_walls: bool = True,
    ) -> None:
        self._tmpdir: tempfile.TemporaryDirectory | None = None
        self._egl_plugin = None
        self.client = None
        p = import_pybullet()
        with _quiet_stdout():
            from pybullet_utils import bullet_client

        if renderer not in RENDERERS:
            raise ValueError(f"unknown renderer {renderer!r}; choose one of {RENDERERS}")
        self._p = p
        with _quiet_stdout():  # pybullet prints its build banner on every connect
            self.client = bullet_client.BulletClient(connection_mode=p.DIRECT)
        self.camera = camera
        self.rgb = rgb
        self.textures = bool(textures)
        self._texture_ids: dict[str, int] = {}
        self.analytic_planes = bool(analytic_planes)
        self.analytic_walls = bool(analytic_walls)
        self._plane_depth: np.ndarray | None = None
        self._walls: _BoxArrays | None = None  # analytic full-height boxes
        self._column_dirs: np.ndarray | None = None
        self.renderer_name = renderer
        self._renderer = p.ER_TINY_RENDERER
        if renderer == "egl":
            self._load_egl()
        self.scene: SceneSpec | None = None
        self._bodies: list[int] = []
        self.set_camera(camera)

    def _load_egl(self) -> None:
        import pkgutil

        p = self._p
        egl = pkgutil.get_loader("eglRenderer")
        plugin = -1
        if egl is not None:
            plugin = self.client.loadPlugin(egl.get_filename(), "_eglRendererPlugin")
        if plugin < 0:
            plugin = self.client.loadPlugin("eglRendererPlugin")
        if plugin < 0:
            raise RuntimeError(
                "renderer='egl' requested but pybullet's EGL renderer plugin could not be loaded "
                "(needs libEGL and a GPU driver); use renderer='tiny'"
            )
        self._egl_plugin = plugin
        self._renderer = p.ER_BULLET_HARDWARE_OPENGL

    def set_camera(self, camera: CameraSpec) -> None:
        """Change the camera (resolution, field of view, mounting)."""
        self.camera = camera
        proj = list(self._p.computeProjectionMatrixFOV(camera.vfov, camera.aspect, camera.near, camera.far))
        if self._egl_plugin is None:
            # TinyRenderer samples pixel corners, not centres: shift the image by half a pixel so
            # that pixel (u, v) looks along the ray of CameraSpec.intrinsics()
            proj[8] += 1.0 / camera.width
            proj[9] += 1.0 / camera.height
        self._proj = tuple(proj)
        self._tilt = math.radians(camera.tilt)
        n, f = camera.near, camera.far
        self._zn, self._zf = n, f
        fx, _fy, cx, _cy = camera.intrinsics()
        # horizontal direction of every image column in the agent frame, per unit optical depth
        self._column_dirs = np.stack(
            [np.ones(camera.width), -(np.arange(camera.width, dtype=np.float64) - cx) / fx]
        )
        if self.scene is not None and (self._plane_depth is not None or self._walls is not None):
            self.load_scene(self.scene)  # which geometry is analytic depends on the camera

    def _planes_enabled(self, spec: SceneSpec) -> bool:
        return (
            self.analytic_planes
            and not self.rgb
            and self._egl_plugin is None
            and spec.mesh_path is None
            and len(spec.floor_regions) > 0
        )

    def _walls_enabled(self, spec: SceneSpec) -> bool:
        return self.analytic_walls and self._planes_enabled(spec) and abs(self.camera.tilt) < 1e-9

    def _walls_depth(self, x: float, y: float, yaw: float) -> np.ndarray:
        """Optical depth ``(W,)`` at which each image column's ray enters a full-height box."""
        w = self._walls
        cx, cy = w.centers[:, 0:1], w.centers[:, 1:2]  # (B, 1)
        cos_b, sin_b, hx, hy = w.cos, w.sin, w.half[:, 0:1], w.half[:, 1:2]
        c, s = math.cos(yaw), math.sin(yaw)
        dirs = self._column_dirs
        dwx = c * dirs[0] - s * dirs[1]  # (W,) world direction per unit optical depth
        dwy = s * dirs[0] + c * dirs[1]
        ox = cos_b * (x - cx) + sin_b * (y - cy)  # (B, 1) camera in each box's frame
        oy = -sin_b * (x - cx) + cos_b * (y - cy)
        dx = cos_b * dwx + sin_b * dwy  # (B, W) directions in each box's frame
        dy = -sin_b * dwx + cos_b * dwy
        dx = np.where(np.abs(dx) < 1e-12, 1e-12, dx)
        dy = np.where(np.abs(dy) < 1e-12, 1e-12, dy)
        t1, t2 = (-hx - ox) / dx, (hx - ox) / dx
        t3, t4 = (-hy - oy) / dy, (hy - oy) / dy
        near = np.maximum(np.minimum(t1, t2), np.minimum(t3, t4))
        far = np.minimum(np.maximum(t1, t2), np.maximum(t3, t4))
        hit = (near <= far) & (far > 0.0)
        depth = np.where(hit, np.maximum(near, 0.0), np.inf).min(axis=0)
        return np.minimum(depth, self._zf)

    def _planes_depth_map(self, ceiling: float) -> np.ndarray:
        """Depth along the optical axis at which every pixel's ray meets the floor or ceiling."""
        cam = self.camera
        fx, fy, cx, cy = cam.intrinsics()
        v = np.arange(cam.height, dtype=np.float64)[:, None]
        # world z component of the ray ((u - cx)/fx, (v - cy)/fy, 1): forward axis rises by
        # sin(tilt), the image's down axis sinks by cos(tilt); independent of u and of the yaw
        rz = np.sin(self._tilt) - (v - cy) / fy * np.cos(self._tilt)
        h = cam.camera_height
        with np.errstate(divide="ignore", invalid="ignore"):
            t = np.where(rz < 0, h / -rz, np.where(rz > 0, (ceiling - h) / rz, np.inf))
        t = np.minimum(t, self._zf)
        return np.broadcast_to(t, (cam.height, cam.width)).astype(np.float32)

    # ------------------------------------------------------------------ scene
    def load_scene(self, spec: SceneSpec) -> None:
        """Replace the current scene by ``spec`` (all previous bodies and shapes are freed)."""
        self.client.resetSimulation()
        self._bodies = []
        self._texture_ids = {}
        walls, planes = self._walls_enabled(spec), self._planes_enabled(spec)
        analytic = _full_height_boxes(spec) if walls else ()
        self._walls = _BoxArrays([spec.boxes[k] for k in analytic]) if analytic else None
        self._plane_depth = self._planes_depth_map(spec.wall_height) if planes else None
        seed = zlib.crc32(spec.scene_id.encode())
        textured = self.textures and self.rgb
        for key, data in _scene_shapes(spec, walls, planes, self._MAX_VERTS, textured):
            self._flush(key, data, seed)
        if spec.mesh_path is not None:
            self._load_mesh(spec)
        self.scene = spec

    def _flush(self, key: tuple, data: tuple, seed: int) -> None:
        kind, color = key
        verts, idx, nrm, uvs = data
        if not idx:
            return
        cl = self.client
        if self._egl_plugin is not None:
            # the EGL plugin crashes on vertex-list meshes: go through an OBJ file instead
            vs = cl.createVisualShape(
                self._p.GEOM_MESH, fileName=self._write_obj(verts, idx, nrm, uvs), rgbaColor=list(color)
            )
        else:
            extra = {} if uvs is None else {"uvs": uvs}
            vs = cl.createVisualShape(
                self._p.GEOM_MESH, vertices=verts, indices=idx, normals=nrm, rgbaColor=list(color), **extra
            )
        body = cl.createMultiBody(baseMass=0, baseVisualShapeIndex=vs)
        if uvs is not None:
            cl.changeVisualShape(body, -1, textureUniqueId=self._texture(kind, seed))
        self._bodies.append(body)

    def _texture(self, kind: str, seed: int) -> int:
        """The pybullet texture of a surface kind in the scene being loaded (loaded on first use).

        pybullet remembers every image file it loaded by its name for the life of the process,
        and hands the remembered image back for that name however the file changed since: each
        (kind, seed) gets its own file name.
        """
        if kind not in self._texture_ids:
            path = os.path.join(self._temp_dir(), f"texture_{kind}_{seed:08x}.tga")
            if not os.path.exists(path):
                write_tga(path, _texture_image(kind, seed))
            tex = self.client.loadTexture(path)
            if tex < 0:
                raise RuntimeError(f"pybullet could not load the {kind} texture {path}")
            self._texture_ids[kind] = tex
        return self._texture_ids[kind]

    def _temp_dir(self) -> str:
        if self._tmpdir is None:
            self._tmpdir = tempfile.TemporaryDirectory(prefix="sb3_egonav_mesh_")
        return self._tmpdir.name

    def _write_obj(self, verts, idx, nrm=None, uvs=None) -> str:
        """Write triangles (and optional per-vertex normals and texture coordinates) as an OBJ
        file in the world's temp folder, named by its content.

        pybullet remembers every mesh file it loaded by its name for the life of the process
        (a new name per load would grow the memory at every scene load) and hands the remembered
        mesh back for that name however the file changed since (one name for several meshes
        would show the wrong one): the name is a digest of the content.
        """
        tri = np.asarray(idx, dtype=np.int64).reshape(-1, 3) + 1
        fh = io.StringIO()
        np.savetxt(fh, np.asarray(verts, dtype=np.float64), fmt="v %.5f %.5f %.5f")
        if uvs is not None:
            np.savetxt(fh, np.asarray(uvs, dtype=np.float64), fmt="vt %.5f %.5f")
        if nrm is not None:
            np.savetxt(fh, np.asarray(nrm), fmt="vn %.5f %.5f %.5f")
        if nrm is None:
            np.savetxt(fh, tri, fmt="f %d %d %d")
        elif uvs is None:
            np.savetxt(fh, np.repeat(tri, 2, axis=1), fmt="f %d//%d %d//%d %d//%d")
        else:
            np.savetxt(fh, np.repeat(tri, 3, axis=1), fmt="f %d/%d/%d %d/%d/%d %d/%d/%d")
        text = fh.getvalue()
        path = os.path.join(self._temp_dir(), f"mesh_{hashlib.sha1(text.encode()).hexdigest()}.obj")
        if not os.path.exists(path):
            with open(path, "w") as out:
                out.write(text)
        return path

    def _load_mesh(self, spec: SceneSpec) -> None:
        mesh = load_mesh(spec.mesh_path, scale=spec.mesh_scale, z_up=spec.mesh_z_up, floor=spec.mesh_floor)
        path = self._write_obj(mesh.vertices, mesh.faces)
        cl = self.client
        vs = cl.createVisualShape(self._p.GEOM_MESH, fileName=path, rgbaColor=[0.75, 0.72, 0.68, 1])
        if vs < 0:
            raise ValueError(f"pybullet could not load the mesh of scene {spec.scene_id!r}")
        self._bodies.append(cl.createMultiBody(baseMass=0, baseVisualShapeIndex=vs))

    @property
    def num_bodies(self) -> int:
        """Number of bodies in the pybullet world (for leak checks)."""
        return self.client.getNumBodies()

    # ------------------------------------------------------------------ render
    def view_matrix(self, x: float, y: float, yaw: float) -> tuple:
        """pybullet view matrix of the agent camera at pose ``(x, y, yaw)``."""
        cam = self.camera
        ct, st = math.cos(self._tilt), math.sin(self._tilt)
        cy, sy = math.cos(yaw), math.sin(yaw)
        eye = (x, y, cam.camera_height)
        target = (x + cy * ct, y + sy * ct, cam.camera_height + st)
        up = (-cy * st, -sy * st, ct)
        return self._p.computeViewMatrix(eye, target, up)

    def _capture(self, x: float, y: float, yaw: float) -> tuple[Any, np.ndarray]:
        """pybullet's RGBA buffer and the ``(H, W)`` z-buffer of the camera at ``(x, y, yaw)``."""
        cam = self.camera
        _, _, rgba, zbuf, _ = self.client.getCameraImage(
            cam.width,
            cam.height,
            self.view_matrix(x, y, yaw),
            self._proj,
            renderer=self._renderer,
            flags=self._p.ER_NO_SEGMENTATION_MASK,
        )
        return rgba, np.asarray(zbuf, dtype=np.float32).reshape(cam.height, cam.width)

    def render(self, x: float, y: float, yaw: float) -> tuple[np.ndarray, np.ndarray | None]:
        """Render the camera at pose ``(x, y, yaw)``.

        Returns:
            ``(depth, rgb)``: depth ``float32 (H, W)`` in metres along the optical axis (``far``
            where nothing was hit), and RGB ``uint8 (H, W, 3)`` or ``None`` when RGB is off.
        """
        cam = self.camera
        rgba, zbuf = self._capture(x, y, yaw)
        for k in range(1, _NUDGES + 1):
            if np.isfinite(zbuf).all():
                break
            # At a few exact poses pybullet's TinyRenderer writes NaN depths for a band of pixels
            # (seen: a 7-column band in house val_004); a micrometre away it does not, and the
            # image is the same to well under a millimetre.
            rgba, zbuf = self._capture(x + k * _NUDGE, y + k * _NUDGE, yaw)
        zn, zf = self._zn, self._zf
        depth = (zf * zn) / (zf - (zf - zn) * zbuf)
        if self._plane_depth is not None:
            background = self._plane_depth
            if self._walls is not None:
                background = np.minimum(background, self._walls_depth(x, y, yaw)[None, :])
            depth = np.where(zbuf >= 1.0, background, np.minimum(depth, background))
        rgb = None
        if self.rgb:
            rgb = np.asarray(rgba, dtype=np.uint8).reshape(cam.height, cam.width, 4)[:, :, :3]
        return depth, rgb

    def close(self) -> None:
        """Disconnect from pybullet (idempotent)."""
        if getattr(self, "client", None) is not None:
            try:
                if self._egl_plugin is not None:
                    self.client.unloadPlugin(self._egl_plugin)
                self.client.disconnect()
            except Exception:  # already disconnected
                pass
            self.client = None
        if self._tmpdir is not None:
            self._tmpdir.cleanup()
            self._tmpdir = None

    def __del__(self) -> None:
        self.close()
