"""The navigation grids of user scenes, cached in memory and on disk.

A mesh's grid is built once per machine: it is written to the user cache
(``$SB3_EGONAV_CACHE`` or ``~/.cache/sb3_egonav``, folder ``navgrids``), keyed by the content
hash of the geometry as read (the vertices and faces after scaling and rotation, so a URDF's
referenced meshes, ``scale`` and ``z_up`` all count), the scene's bounds, the agent's radius and
height and the grid resolution. Processes building the same grid at once take turns (a file
lock): the first builds it, the others load it. A slow build shows a progress bar.
"""

from __future__ import annotations

import contextlib
import hashlib
import io
import math
import os
import sys
import time
from collections.abc import Iterator
from functools import lru_cache
from pathlib import Path

import numpy as np

from sb3_egonav.fileio import atomic_write_bytes
from sb3_egonav.scenes import SceneSet, SceneSpec, get_scene, load_mesh
from sb3_egonav.scenes.collection import is_builtin_scene_id
from sb3_egonav.sim.exactnav import scene_navigation
from sb3_egonav.sim.navgrid import NavGrid, rasterize_scene
from sb3_egonav.tasks.splits import cache_dir, get_navgrid

__all__ = ["navgrid_of", "scene_and_grid", "geometry_key", "grid_cache_path", "cache_lock", "GRID_CACHE_VERSION"]

#: Bumped whenever the rasterization of meshes changes (old cache files are then ignored).
GRID_CACHE_VERSION = 1
#: Builds of meshes with more triangles than this show a progress bar.
PROGRESS_FACES = 20_000
_MAX_STEP = 0.1


@lru_cache(maxsize=16)
def _mesh_digest(path: str, _mtime: int, _size: int, scale: float, z_up: bool, floor: int = 0) -> str:
    mesh = load_mesh(path, scale=scale, z_up=z_up, floor=floor)
    h = hashlib.sha256()
    h.update(np.ascontiguousarray(mesh.vertices, dtype=np.float64).tobytes())
    h.update(np.ascontiguousarray(mesh.faces, dtype=np.int64).tobytes())
    return h.hexdigest()


def geometry_key(spec: SceneSpec) -> str:
    """A hash of a scene's geometry: its mesh's vertices and faces as read (placed at its floor),
    and its boxes."""
    h = hashlib.sha256(repr((spec.bounds, spec.boxes, spec.floor_regions)).encode())
    if spec.mesh_path is not None:
        st = os.stat(spec.mesh_path)
        h.update(_mesh_digest(spec.mesh_path, st.st_mtime_ns, st.st_size, spec.mesh_scale, spec.mesh_z_up,
                              spec.mesh_floor).encode())
    return h.hexdigest()


def grid_cache_path(spec: SceneSpec, agent_radius: float, agent_height: float, resolution: float) -> Path:
    """Where the grid of a mesh scene for an agent size and resolution is cached."""
    key = hashlib.sha256(repr((
        GRID_CACHE_VERSION, geometry_key(spec), round(float(agent_radius), 6), round(float(agent_height), 6),
        round(float(resolution), 6), _MAX_STEP,
    )).encode()).hexdigest()[:20]
    stem = Path(spec.mesh_path or spec.scene_id).stem + (f"_floor{spec.mesh_floor}" if spec.mesh_floor else "")
    return cache_dir() / "navgrids" / f"{stem}_{key}.npz"


@contextlib.contextmanager
def cache_lock(path: Path) -> Iterator[None]:
    """An exclusive lock on ``path`` + ``.lock`` (no lock where the platform has none)."""
    try:
        import fcntl
    except ImportError:  # Windows: processes may build the same grid twice
        yield
        return
    path.parent.mkdir(parents=True, exist_ok=True)
    with open(f"{path}.lock", "a+b") as fh:
        fcntl.flock(fh, fcntl.LOCK_EX)
        try:
            yield
        finally:
            fcntl.flock(fh, fcntl.LOCK_UN)


def _read(path: Path) -> tuple[np.ndarray, np.ndarray, tuple[float, float]] | None:
    try:
        with np.load(path) as z:
            shape = tuple(int(v) for v in z["shape"])
            n = shape[0] * shape[1]
            floor = np.unpackbits(z["floor"], count=n).reshape(shape).astype(bool)
            obstacle = np.unpackbits(z["obstacle"], count=n).reshape(shape).astype(bool)
            origin = (float(z["origin"][0]), float(z["origin"][1]))
    except (OSError, KeyError, ValueError, EOFError):  # missing or damaged: rebuild
        return None
    return floor, obstacle, origin


def _write(path: Path, floor: np.ndarray, obstacle: np.ndarray, origin: tuple[float, float]) -> None:
    buf = io.BytesIO()
    np.savez_compressed(buf, shape=np.array(floor.shape), floor=np.packbits(floor.ravel()),
                        obstacle=np.packbits(obstacle.ravel()), origin=np.array(origin))
    atomic_write_bytes(path, buf.getvalue())


def _build(spec: SceneSpec, agent_height: float, resolution: float, progress: bool | None):
    """Rasterize a mesh scene, with a progress bar for a big mesh."""
    faces = int(spec.metadata.get("num_faces", 0))
    show = faces > PROGRESS_FACES if progress is None else bool(progress)
    if not show:
        return rasterize_scene(spec, resolution, agent_height, _MAX_STEP)
    from tqdm.auto import tqdm

    bar = tqdm(total=None, desc=f"navigation grid of {spec.scene_id} ({resolution:g} m)", unit="pt",
               unit_scale=True, file=sys.stderr, leave=False, mininterval=1.0)

    def report(done: int, total: int) -> None:
        bar.total = total
        bar.update(done - bar.n)

    try:
        return rasterize_scene(spec, resolution, agent_height, _MAX_STEP, progress=report)
    finally:
        bar.close()


def _load_or_build(path: Path, spec: SceneSpec, agent_height: float, resolution: float,
                   progress: bool | None, write: bool):
    rasters = _read(path) if path.exists() else None
    if rasters is not None:
        return rasters
    t0 = time.perf_counter()
    rasters = _build(spec, agent_height, resolution, progress)
    took = time.perf_counter() - t0
    if write:
        with contextlib.suppress(OSError):
            _write(path, *rasters)
    if took > 5.0 and progress is not False:
        where = f"cached in {path}" if write else "not cached (the cache folder is not writable)"
        print(f"sb3_egonav: the navigation grid of {spec.scene_id} ({resolution:g} m) took {took:.0f} s; {where}",
              file=sys.stderr, flush=True)
    return rasters


def _mesh_grid(spec: SceneSpec, agent_radius: float, agent_height: float, resolution: float,
               progress: bool | None) -> NavGrid:
    path = grid_cache_path(spec, agent_radius, agent_height, resolution)
    try:
        with cache_lock(path):
            rasters = _load_or_build(path, spec, agent_height, resolution, progress, write=True)
    except PermissionError:  # a read-only cache folder: build in memory
        rasters = _load_or_build(path, spec, agent_height, resolution, progress, write=False)
    floor, obstacle, origin = rasters
    return NavGrid.from_rasters(spec, floor, obstacle, origin, resolution, agent_radius)


@lru_cache(maxsize=32)
def _cached_grid(spec: SceneSpec, agent_radius: float, agent_height: float, resolution: float,
                 progress: bool | None) -> NavGrid:
    if spec.mesh_path is None:
        return scene_navigation(spec, agent_radius, agent_height, resolution)
    try:
        return _mesh_grid(spec, agent_radius, agent_height, resolution, progress)
    except ValueError as exc:
        if spec.mesh_path in str(exc):
            raise
        raise ValueError(f"{exc} (mesh file {spec.mesh_path})") from exc


def navgrid_of(
    spec: SceneSpec,
    agent_radius: float,
    agent_height: float,
    resolution: float = 0.05,
    progress: bool | None = None,
) -> NavGrid:
    """The navigation grid of a scene (cached in memory; a mesh's also on disk).

    Args:
        spec: the scene.
        agent_radius, agent_height: the agent's disc.
        resolution: the grid's cell size, metres.
        progress: a progress bar while a mesh's grid is built: ``None`` for meshes of more than
            20 000 triangles, or always (``True``) / never (``False``).

    Raises:
        ValueError: a mesh without floor, or without a cell the agent fits in (the message
            names the file).
    """
    if not (math.isfinite(resolution) and resolution > 0):
        raise ValueError(f"resolution must be > 0, got {resolution}")
    return _cached_grid(spec, float(agent_radius), float(agent_height), float(resolution), progress)




def scene_and_grid(
    scene_id: str, scenes: SceneSet | None, agent_radius: float, agent_height: float, resolution: float
) -> tuple[SceneSpec, NavGrid]:
    """A scene and its grid: a built-in id as always (:func:`~sb3_egonav.tasks.splits.get_navgrid`),
    any other through ``scenes``."""
    if scenes is None or (scene_id not in scenes and is_builtin_scene_id(scene_id)):
        return get_scene(scene_id), get_navgrid(scene_id, agent_radius, agent_height, resolution)
    spec = scenes.spec(scene_id)
    return spec, navgrid_of(spec, agent_radius, agent_height, resolution)
