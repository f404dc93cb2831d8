"""Habitat's PointNav dataset format, read and written.

A Habitat PointNav file is gzipped JSON ``{"episodes": [...]}``; an episode has
``episode_id``, ``scene_id`` (a path relative to Habitat's ``SCENES_DIR``, often with the prefix
``data/scene_datasets/``), ``start_position`` ``[x, y, z]``, ``start_rotation`` ``[x, y, z, w]``
(a quaternion about Habitat's y axis), ``goals[0].position`` and ``info.geodesic_distance``.

Positions are in Habitat's frame of the scene file, y up (see :mod:`sb3_egonav.geometry`):
a world point ``(x, y, z)`` is Habitat's ``(x, z, -y)`` up to the scene's ``scale`` and the height
its floor was moved by, and a yaw is Habitat's rotation by ``yaw - pi / 2`` about +y. Habitat reads
every scene file Y-up, so the scenes of a Habitat file are read Y-up unless their ``z_up`` is set.

A mesh scene of several floors (storeys): each episode is played on the floor its start lies on
(the floor nearest the start's height, within :data:`FLOOR_TOLERANCE`); its goal must lie on the
same floor, as in Habitat's PointNav datasets. A start or goal at no floor's height (a floor this
package did not find, or a stair) is an error naming the episode. The episode's scene id is then that floor's
(``"<scene id>#floor<k>"`` for an upper floor), and written back as the scene's id.

Reading a file computes each episode's geodesic distance on this package's grid (the metrics use
it), compares it with Habitat's and warns once, summarising the episodes that disagree by more
than :data:`GEODESIC_TOLERANCE`. The converted episodes are cached in the user cache folder.

A dataset split into one file per scene (a top file with no episodes beside a ``content``
folder of ``<scene>.json.gz`` files, Habitat's layout) is read one scene's file at a time.
"""

from __future__ import annotations

import contextlib
import gzip
import hashlib
import io
import json
import math
import multiprocessing
import os
import warnings
from collections.abc import Sequence
from pathlib import Path, PurePosixPath
from typing import Any

import numpy as np

from sb3_egonav import geometry
from sb3_egonav.fileio import atomic_write_bytes
from sb3_egonav.scenes import SceneSet, SceneSpec, get_scene
from sb3_egonav.scenes.collection import floor_scene_id, is_builtin_scene_id, split_floor_id
from sb3_egonav.sim.navgrid import NavGrid
from sb3_egonav.tasks.episodes import Episode, load_episodes, save_episodes
from sb3_egonav.tasks.navcache import cache_lock, geometry_key, scene_and_grid
from sb3_egonav.tasks.splits import cache_dir

__all__ = [
    "is_habitat_episode_file",
    "habitat_scene_set",
    "load_habitat_episodes",
    "save_habitat_episodes",
    "habitat_position_to_world",
    "world_to_habitat_position",
    "GEODESIC_TOLERANCE",
    "SNAP_DISTANCE",
    "FLOOR_TOLERANCE",
]

#: Geodesic distances of Habitat and of this package may differ by this much (m, and relative)
#: before an episode counts as a disagreement (different navigation meshes differ a little).
GEODESIC_TOLERANCE = (0.25, 0.05)
#: A start or goal this close to the navigable area (m) is moved onto it; farther is an error.
SNAP_DISTANCE = 0.1
#: In a scene of several floors, a start or goal lies on the floor nearest its height if that is
#: this close (m; Habitat's episode generator keeps start and goal within 0.5 m of height).
FLOOR_TOLERANCE = 0.5
_CACHE_VERSION = 2


def _read_doc(path: Path) -> Any:
    raw = path.read_bytes()
    try:
        text = gzip.decompress(raw) if raw[:2] == b"\x1f\x8b" else raw
        return json.loads(text.decode())
    except (OSError, EOFError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise ValueError(f"episode file {path} is not (gzipped) JSON: {exc}") from exc


def is_habitat_episode_file(path: str | os.PathLike) -> bool:
    """Whether a file is in Habitat's PointNav format (not this package's own format)."""
    try:
        doc = _read_doc(Path(path))
    except (OSError, ValueError):
        return False
    if not isinstance(doc, dict) or "format" in doc or not isinstance(doc.get("episodes"), list):
        return False
    eps = doc["episodes"]
    return not eps or (isinstance(eps[0], dict) and "start_position" in eps[0])


def habitat_scene_set(scenes: SceneSet) -> SceneSet:
    """The scenes read as Habitat reads scene files: Y-up, unless their ``z_up`` is set."""
    return scenes.with_z_up(False) if scenes.z_up is None else scenes


def _scale_and_floor(spec: SceneSpec) -> tuple[float, float]:
    """The scene's scale and floor height; refuses a mesh read Z-up (Habitat reads files Y-up)."""
    if spec.mesh_path is not None and spec.mesh_z_up:
        raise ValueError(
            f"scene {spec.scene_id!r} ({spec.mesh_path}) is read Z-up, and Habitat reads scene files "
            "Y-up, so Habitat's positions cannot be those of this scene: read it Y-up (z_up=False, "
            "as Habitat does) or keep its episodes in this package's format"
        )
    return float(spec.mesh_scale), float(spec.metadata.get("floor_offset", 0.0))


def habitat_position_to_world(position: Sequence[float], spec: SceneSpec) -> tuple[float, float, float]:
    """A position of Habitat's frame of a scene file as a world point of the scene.

    Raises:
        ValueError: a mesh scene read Z-up (Habitat reads every scene file Y-up).
    """
    s, floor = _scale_and_floor(spec)
    x, y, z = geometry.habitat_to_world(position)
    return (s * x, s * y, s * z - floor)


def world_to_habitat_position(point: Sequence[float], spec: SceneSpec) -> list[float]:
    """A world point of a scene (``(x, y)`` on the floor, or ``(x, y, z)``) in Habitat's frame.

    Raises:
        ValueError: a mesh scene read Z-up (Habitat reads every scene file Y-up).
    """
    s, floor = _scale_and_floor(spec)
    x, y = float(point[0]), float(point[1])
    z = float(point[2]) if len(point) > 2 else 0.0
    return list(geometry.world_to_habitat((x / s, y / s, (z + floor) / s)))


def _floats(value: Any, n: int, what: str, where: str) -> list[float]:
    try:
        out = [float(v) for v in value]
    except (TypeError, ValueError):
        out = []
    if len(out) != n or not all(math.isfinite(v) for v in out):
        raise ValueError(f"{where}: {what} must be {n} finite numbers, got {value!r}")
    return out


def _parse(rec: Any, i: int, path: Path) -> dict[str, Any]:
    """The fields of one Habitat episode record (validated)."""
    if not isinstance(rec, dict):
        raise ValueError(f"{path}: episode record {i} is not an object")
    eid = str(rec.get("episode_id", i))
    where = f"{path}: episode {eid}"
    if "scene_id" not in rec:
        raise ValueError(f"{where}: no scene_id")
    goals = rec.get("goals")
    if not isinstance(goals, list) or not goals or not isinstance(goals[0], dict):
        raise ValueError(f"{where}: no goals[0].position")
    info = rec.get("info") if isinstance(rec.get("info"), dict) else {}
    geo = info.get("geodesic_distance")
    return {
        "episode_id": eid,
        "scene_id": str(rec["scene_id"]),
        "start": _floats(rec.get("start_position"), 3, "start_position", where),
        "rotation": _floats(rec.get("start_rotation", (0, 0, 0, 1)), 4, "start_rotation", where),
        "goal": _floats(goals[0].get("position"), 3, "goals[0].position", where),
        "habitat_geodesic": None if geo is None else float(geo),
    }


def _snap(grid: NavGrid, xy: tuple[float, float], what: str, where: str) -> tuple[float, float]:
    """``xy``, or the nearest navigable cell centre within :data:`SNAP_DISTANCE`."""
    if grid.is_navigable(*xy):
        return xy
    iy, ix = grid.world_to_cell(*xy)
    r = int(math.ceil(SNAP_DISTANCE / grid.resolution)) + 1
    j0, i0 = max(iy - r, 0), max(ix - r, 0)
    block = grid.free[j0:iy + r + 1, i0:ix + r + 1]
    best = None
    for j, i in np.argwhere(block):
        c = grid.cell_center(int(j + j0), int(i + i0))
        d = math.hypot(c[0] - xy[0], c[1] - xy[1])
        if d <= SNAP_DISTANCE and (best is None or d < best[0]):
            best = (d, c)
    if best is None:
        raise ValueError(
            f"{where}: the {what} {tuple(round(v, 3) for v in xy)} is off the navigable area (more than "
            f"{SNAP_DISTANCE} m from it, for an agent of radius {grid.agent_radius} m)"
        )
    return best[1]


def _floor_of(rec: dict[str, Any], ground: SceneSpec, where: str) -> int:
    """The floor an episode is played on: that of its start's height (its goal's must agree)."""
    if "floors" not in ground.metadata:  # a built-in house: one floor, at 0
        return 0
    floors = tuple(ground.metadata["floors"])
    found = []
    for what in ("start", "goal"):
        z = habitat_position_to_world(rec[what], ground)[2]
        k = int(np.argmin([abs(z - h) for h in floors]))
        if abs(z - floors[k]) > FLOOR_TOLERANCE:
            raise ValueError(
                f"{where}: its {what} is {z:.2f} m above the ground floor of scene {ground.scene_id!r}, on none "
                f"of its floors (at {', '.join(f'{h:.2f}' for h in floors)} m, within {FLOOR_TOLERANCE} m)"
            )
        found.append(k)
    if found[0] != found[1]:
        raise ValueError(
            f"{where}: its start is on floor {found[0]} and its goal on floor {found[1]} of scene "
            f"{ground.scene_id!r} (floors at {', '.join(f'{h:.2f}' for h in floors)} m); stairs are not "
            "navigable here, an episode must stay on one floor"
        )
    return found[0]


def _convert(rec: dict[str, Any], spec: SceneSpec, grid: NavGrid, where: str) -> tuple[Episode, float | None]:
    """One Habitat record as an :class:`Episode` (our geodesic), and Habitat's geodesic."""
    sx, sy, _ = habitat_position_to_world(rec["start"], spec)
    gx, gy, _ = habitat_position_to_world(rec["goal"], spec)
    start = _snap(grid, (sx, sy), "start", where)
    goal = _snap(grid, (gx, gy), "goal", where)
    d = grid.geodesic_field(goal).distance(*start)
    if not math.isfinite(d):
        raise ValueError(f"{where}: its goal is not reachable from its start on the navigable area")
    yaw = geometry.habitat_rotation_to_yaw(rec["rotation"])
    s = spec.mesh_scale
    hab = None if rec["habitat_geodesic"] is None else s * rec["habitat_geodesic"]
    ep = Episode(rec["episode_id"], rec["scene_id"], (start[0], start[1], yaw), goal, float(d),
                 float(math.hypot(goal[0] - start[0], goal[1] - start[1])))
    return ep, hab


def _summary(path: Path, pairs: list[tuple[Episode, float | None]], tolerance: tuple[float, float]) -> str:
    """One line on the episodes whose geodesic distances disagree ("" when none do)."""
    abs_tol, rel_tol = tolerance
    bad = [(e, h) for e, h in pairs if h is not None
           and abs(e.geodesic_distance - h) > max(abs_tol, rel_tol * h)]
    if not bad:
        return ""
    worst_e, worst_h = max(bad, key=lambda p: abs(p[0].geodesic_distance - p[1]))
    diffs = np.array([e.geodesic_distance - h for e, h in pairs if h is not None])
    return (
        f"{path}: {len(bad)} of {len(pairs)} episodes have a geodesic distance here that differs from "
        f"Habitat's by more than {abs_tol} m or {100 * rel_tol:g} % (largest: episode {worst_e.episode_id}, "
        f"{worst_e.geodesic_distance:.2f} m here, {worst_h:.2f} m in the file; median difference over all "
        f"episodes {np.median(diffs):+.3f} m); the metrics use the distances computed here"
    )


def _convert_all(path: Path, raw: list[Any], scenes: SceneSet, agent: tuple[float, float, float],
                 tolerance: tuple[float, float], id_prefix: str = "") -> tuple[list[Episode], str]:
    recs = [_parse(r, i, path) for i, r in enumerate(raw)]
    for rec in recs:
        rec["episode_id"] = id_prefix + rec["episode_id"]
    seen: set[str] = set()
    for rec in recs:
        if rec["episode_id"] in seen:
            raise ValueError(f"{path}: two episodes have the id {rec['episode_id']!r}")
        seen.add(rec["episode_id"])
        if rec["scene_id"] not in scenes.ids and not scenes.has(rec["scene_id"]):
            where = ", ".join(str(f) for f in scenes.folders) or "no scene folder"
            raise FileNotFoundError(
                f"{path}: scene {rec['scene_id']!r} of episode {rec['episode_id']} resolves to no file "
                f"under the scene folder ({where}); pass Habitat's SCENES_DIR (scenes=DIR, --scene-dir DIR)"
            )
    pairs = []
    for rec in recs:
        where = f"{path}: episode {rec['episode_id']}"
        sid = rec["scene_id"]
        ground = get_scene(sid) if sid not in scenes and is_builtin_scene_id(sid) else scenes.spec(sid)
        rec["scene_id"] = floor_scene_id(sid, _floor_of(rec, ground, where))
        spec, grid = scene_and_grid(rec["scene_id"], scenes, *agent)
        pairs.append(_convert(rec, spec, grid, where))
    return [e for e, _ in pairs], _summary(path, pairs, tolerance)


def load_habitat_episodes(
    path: str | os.PathLike,
    scenes: SceneSet,
    agent_radius: float = 0.1,
    agent_height: float = 1.5,
    resolution: float = 0.05,
    tolerance: tuple[float, float] = GEODESIC_TOLERANCE,
    content_scenes: Sequence[str] | None = None,
) -> list[Episode]:
    """Read a Habitat PointNav file as :class:`Episode` objects (geodesics computed here).

    A dataset split into one file per scene, as Habitat's larger ones are (``val/val.json.gz``
    with no episodes, and ``val/content/<scene>.json.gz``), is read from its ``content`` folder
    one file at a time. Its episode ids are ``<scene>/<id>`` (Habitat numbers each scene's
    episodes from 0). Only the files of the scenes needed are read: those named by
    ``content_scenes``, else those of the scene files ``scenes`` holds (a folder given as
    ``scenes`` holds its files), else (only a scene folder to resolve ids against) every file.

    Args:
        path: the ``.json.gz`` (or ``.json``) file.
        scenes: the scene ids resolve here (its folders play Habitat's ``SCENES_DIR``).
        agent_radius, agent_height, resolution: the agent and its grid.
        tolerance: ``(metres, relative)`` beyond which a geodesic disagreement is reported.
        content_scenes: of a dataset split per scene, the scenes to read (the names of their
            files in ``content/``, e.g. ``["Cantwell"]``); ``None``: see above.

    Raises:
        FileNotFoundError: the file, a scene of ``content_scenes`` without its file, or a scene id
            that resolves to no file (all named).
        ValueError: a malformed file or record, or an episode whose start or goal is off the
            navigable area or unreachable (the message names the episode).
    """
    path = Path(path)
    doc = _read_habitat(path)
    scenes = habitat_scene_set(scenes)
    agent = (float(agent_radius), float(agent_height), float(resolution))
    files = _content_files(path, doc, scenes, content_scenes)
    if files is None:
        return _load_file(path, doc["episodes"], scenes, agent, tolerance, "")
    del doc
    out: list[Episode] = []
    for f in files:  # one scene's file in memory at a time
        out.extend(_load_file(f, _read_habitat(f)["episodes"], scenes, agent, tolerance, f"{_stem(f.name)}/"))
    return out


def _read_habitat(path: Path) -> dict[str, Any]:
    if not path.exists():
        raise FileNotFoundError(f"episode file not found: {path}")
    doc = _read_doc(path)
    if not isinstance(doc, dict) or not isinstance(doc.get("episodes"), list):
        raise ValueError(f"{path} is not a Habitat PointNav episode file (no 'episodes' list)")
    return doc


def _stem(name: str) -> str:
    return name.split(".")[0]


def _content_files(path: Path, doc: dict[str, Any], scenes: SceneSet,
                   content_scenes: Sequence[str] | None) -> list[Path] | None:
    """The per-scene files to read of a dataset split per scene (``None``: not split)."""
    content = path.parent / "content"
    if doc["episodes"] or not content.is_dir():
        if content_scenes is not None:
            raise ValueError(f"content_scenes given, but {path} is not a dataset split per scene "
                             f"(it has episodes of its own, or there is no folder {content})")
        return None
    files = {_stem(f.name): f for f in sorted(content.iterdir())
             if f.is_file() and f.name.endswith((".json.gz", ".json"))}
    if content_scenes is not None:
        missing = [s for s in content_scenes if s not in files]
        if missing:
            raise FileNotFoundError(f"{path}: no per-scene file for scene(s) {missing} in {content} "
                                    f"(it has {sorted(files)})")
        return [files[s] for s in content_scenes]
    if not scenes.ids:
        return list(files.values())
    wanted = {_stem(PurePosixPath(split_floor_id(sid)[0]).name) for sid in scenes.ids}
    chosen = [f for s, f in files.items() if s in wanted]
    if not chosen:
        raise FileNotFoundError(f"{path}: none of the per-scene files in {content} ({sorted(files)}) is of the "
                                f"scenes given ({sorted(scenes.ids)})")
    return chosen


def _load_file(path: Path, raw: list[Any], scenes: SceneSet, agent: tuple[float, float, float],
               tolerance: tuple[float, float], id_prefix: str) -> list[Episode]:
    """The episodes of one file: converted, or read from the cache."""
    key = _cache_key(path, raw, scenes, agent, (tolerance, id_prefix))
    cached = cache_dir() / "episodes" / f"habitat_{_stem(path.name)}_{key}.json.gz"
    with contextlib.ExitStack() as stack:
        with contextlib.suppress(PermissionError):
            stack.enter_context(cache_lock(cached))
        if cached.exists():
            with contextlib.suppress(ValueError):
                eps, meta = load_episodes(cached)
                _warn(meta.get("geodesic_summary", ""), first=False)
                return eps
        eps, summary = _convert_all(path, raw, scenes, agent, tolerance, id_prefix)
        with contextlib.suppress(OSError):
            save_episodes(cached, eps, source=path.name, geodesic_summary=summary)
    _warn(summary, first=True)
    return eps


def _cache_key(path: Path, raw: list[Any], scenes: SceneSet, agent: tuple[float, float, float],
               tolerance: Any) -> str:
    h = hashlib.sha256(repr((_CACHE_VERSION, agent, tolerance, SNAP_DISTANCE, scenes.scale, scenes.z_up)).encode())
    h.update(path.read_bytes())
    for sid in sorted({str(r.get("scene_id")) for r in raw if isinstance(r, dict)}):
        if scenes.has(sid):
            h.update(f"{sid}:{geometry_key(scenes.spec(sid))}".encode())
    return h.hexdigest()[:20]


def _warn(summary: str, first: bool) -> None:
    """Warn once per evaluation: where the episodes were converted, or in the main process."""
    if summary and (first or multiprocessing.parent_process() is None):
        warnings.warn(summary, UserWarning, stacklevel=3)


def save_habitat_episodes(
    path: str | os.PathLike, episodes: Sequence[Episode], scenes: SceneSet | None = None, scene_prefix: str = ""
) -> Path:
    """Write episodes in Habitat's PointNav format (gzipped JSON, atomically).

    Args:
        path: the output ``.json.gz``.
        episodes: the episodes (those of an upper floor, ``<scene id>#floor<k>``, are written
            with the scene's id and the floor's height).
        scenes: where their scene ids resolve (for each scene's scale and floor height);
            ``None``: built-in ids.
        scene_prefix: prepended to every scene id (e.g. ``"data/scene_datasets/"``).
    """
    out = []
    specs: dict[str, SceneSpec] = {}
    for e in episodes:
        spec = specs.get(e.scene_id)
        if spec is None:
            spec = specs[e.scene_id] = scenes.spec(e.scene_id) if scenes is not None else get_scene(e.scene_id)
        out.append({
            "episode_id": e.episode_id,
            "scene_id": f"{scene_prefix}{split_floor_id(e.scene_id)[0]}",
            "start_position": world_to_habitat_position(e.start[:2], spec),
            "start_rotation": list(geometry.yaw_to_habitat_rotation(e.start[2])),
            "info": {"geodesic_distance": e.geodesic_distance / spec.mesh_scale,
                     "euclidean_distance": e.euclidean_distance / spec.mesh_scale},
            "goals": [{"position": world_to_habitat_position(e.goal, spec), "radius": None}],
            "shortest_paths": None,
            "start_room": None,
        })
    raw = io.BytesIO()
    with gzip.GzipFile(fileobj=raw, mode="wb", mtime=0) as fh:
        fh.write(json.dumps({"episodes": out}, separators=(",", ":")).encode())
    return atomic_write_bytes(Path(path), raw.getvalue())
