"""Sets of user scenes: mesh files, folders of them, or :class:`SceneSpec` objects, by scene id.

A mesh file's scene id is its path relative to the folder it was found in (a file given on
its own: its name), e.g. ``"samurai.urdf"`` or ``"flats/a.glb"``, so episode files name scenes
without absolute paths, as Habitat's datasets name them relative to their ``SCENES_DIR``. Scene
ids that are not in the set resolve against the set's folders (a leading
``data/scene_datasets/``, Habitat's default prefix, is dropped), then as built-in ids.

A mesh of several floors (storeys) is one scene per floor: the ground floor's id is the file's,
an upper floor's the file's with ``#floor<k>`` appended (``"house.glb#floor1"``). Stairs and
ramps between floors are not navigable: an episode stays on one floor, as Habitat's PointNav
episodes do.
"""

from __future__ import annotations

import os
import re
from collections.abc import Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path, PurePosixPath
from typing import Any, Union

from sb3_egonav.scenes.mesh import MESH_SUFFIXES, scene_from_mesh
from sb3_egonav.scenes.spec import SceneSpec
from sb3_egonav.scenes.splits import get_scene

__all__ = ["MeshScenes", "SceneSet", "scene_set", "is_builtin_scene_id", "HABITAT_SCENE_PREFIX", "ScenesArg",
           "floor_scene_id", "split_floor_id"]

#: The prefix of scene ids in Habitat's datasets, stripped before resolving against a folder.
HABITAT_SCENE_PREFIX = "data/scene_datasets/"
_BUILTIN_ID = re.compile(r"^((train|val|test|tiny)_\d+|(tiny_)?house_\d+)$")
_FLOOR_ID = re.compile(r"^(.+)#floor(\d+)$")


def floor_scene_id(scene_id: str, floor: int) -> str:
    """The id of a floor of a scene: the scene's own id for the ground floor (0), else
    ``<id>#floor<k>``."""
    return scene_id if floor == 0 else f"{scene_id}#floor{int(floor)}"


def split_floor_id(scene_id: str) -> tuple[str, int]:
    """The scene id and the floor of a floor's id (``"a.glb#floor1"`` -> ``("a.glb", 1)``)."""
    m = _FLOOR_ID.match(scene_id)
    return (m.group(1), int(m.group(2))) if m else (scene_id, 0)


def is_builtin_scene_id(scene_id: str) -> bool:
    """Whether an id names a procedural house (``"val_003"``, ``"house_1234"``, ...)."""
    return bool(_BUILTIN_ID.match(scene_id))


@dataclass(frozen=True)
class MeshScenes:
    """Mesh files as scenes: files and folders (every mesh file under a folder, recursively).

    Attributes:
        paths: mesh files (``.obj``, ``.glb``, ``.gltf``, ``.ply``, ``.urdf``) and folders.
        scale: uniform scale to metres of every file.
        z_up: whether the files are Z-up (``None``: GLB/GLTF Y-up, the others Z-up; see
            :func:`~sb3_egonav.scenes.mesh.load_mesh`).
        stairs: whether stairs and ramps between floors are navigable. Only ``False`` is
            supported: each floor of a building is navigated on its own grid and an episode
            stays on its floor (as in Habitat's PointNav datasets); ``True`` raises a
            ``ValueError``.

    Example:
        >>> MeshScenes("meshes/flat.obj", scale=0.01).paths
        ('meshes/flat.obj',)
    """

    paths: tuple[str, ...]
    scale: float = 1.0
    z_up: bool | None = None
    stairs: bool = False

    def __post_init__(self) -> None:
        if self.stairs:
            raise ValueError(
                "MeshScenes(stairs=True): stairs and ramps between floors are not navigable here; each "
                "floor of a building is its own scene (its id '<file>#floor<k>') and an episode stays on "
                "one floor, as Habitat's PointNav episodes do"
            )
        raw = self.paths
        items = [raw] if isinstance(raw, (str, os.PathLike)) else list(raw)
        if not items:
            raise ValueError("MeshScenes needs at least one path")
        for p in items:
            if not isinstance(p, (str, os.PathLike)):
                raise TypeError(f"MeshScenes paths must be str or os.PathLike, got {p!r}")
        object.__setattr__(self, "paths", tuple(os.fspath(p) for p in items))


#: What ``make_env(scenes=...)`` takes.
ScenesArg = Union[str, os.PathLike, SceneSpec, MeshScenes, "SceneSet", Sequence[Any]]


def _mesh_files(folder: Path) -> list[Path]:
    return sorted(p for p in folder.rglob("*") if p.is_file() and p.suffix.lower() in MESH_SUFFIXES)


def _relative_id(path: Path, folder: Path) -> str:
    return PurePosixPath(*path.relative_to(folder).parts).as_posix()


class SceneSet:
    """Scenes by id, built lazily (a mesh is read when its scene is first asked for).

    Args:
        entries: scene id -> a :class:`SceneSpec` or a mesh file.
        folders: where ids that are not entries are looked up (as relative paths).
        scale, z_up: how the mesh files are read (see :class:`MeshScenes`).
    """

    def __init__(
        self,
        entries: dict[str, SceneSpec | Path],
        folders: Sequence[Path] = (),
        scale: float = 1.0,
        z_up: bool | None = None,
    ) -> None:
        self._entries = dict(entries)
        self.folders = tuple(Path(f) for f in folders)
        self.scale = float(scale)
        self.z_up = z_up
        self._specs: dict[str, SceneSpec] = {}

    @property
    def ids(self) -> tuple[str, ...]:
        """The ids of the scenes given (not those only resolvable through ``folders``)."""
        return tuple(self._entries)

    def __len__(self) -> int:
        return len(self._entries)

    def __iter__(self) -> Iterator[str]:
        return iter(self._entries)

    def __contains__(self, scene_id: object) -> bool:
        return scene_id in self._entries

    def with_z_up(self, z_up: bool | None) -> SceneSet:
        """The same scenes read with another axis convention (mesh files only)."""
        return SceneSet(self._entries, self.folders, self.scale, z_up)

    def has(self, scene_id: str) -> bool:
        """Whether an id names a scene: an entry, a file under a folder, a built-in id or a file
        (or a floor of one of these: ``<id>#floor<k>``)."""
        scene_id = split_floor_id(scene_id)[0]
        return (scene_id in self._entries or self.resolve(scene_id) is not None
                or is_builtin_scene_id(scene_id) or Path(scene_id).is_file())

    def resolve(self, scene_id: str) -> Path | None:
        """The mesh file of a scene id under ``folders`` (``None`` when none has it)."""
        scene_id = split_floor_id(scene_id)[0]
        rel = scene_id[len(HABITAT_SCENE_PREFIX):] if scene_id.startswith(HABITAT_SCENE_PREFIX) else scene_id
        for folder in self.folders:
            cand = folder / rel
            if cand.is_file():
                return cand
        return None

    def spec(self, scene_id: str) -> SceneSpec:
        """The scene of an id: an entry, a file under a folder, a built-in id, or a mesh path.

        Raises:
            FileNotFoundError: an id that names no scene (the message names the folders).
        """
        spec = self._specs.get(scene_id)
        if spec is not None:
            return spec
        base, floor = split_floor_id(scene_id)
        if floor:
            spec = self._floor_spec(scene_id, self.spec(base), floor)
            self._specs[scene_id] = spec
            return spec
        entry = self._entries.get(scene_id)
        if isinstance(entry, SceneSpec):
            spec = entry
        else:
            path = entry if entry is not None else self.resolve(scene_id)
            if path is not None:
                spec = scene_from_mesh(path, scene_id=scene_id, scale=self.scale, z_up=self.z_up)
            elif is_builtin_scene_id(scene_id) or Path(scene_id).is_file():
                spec = get_scene(scene_id)
            else:
                where = ", ".join(str(f) for f in self.folders) or "no scene folder given"
                raise FileNotFoundError(
                    f"scene {scene_id!r} resolves to no file under the scene folder ({where}); "
                    "pass the folder the episode file's scene ids are relative to (scenes=DIR, "
                    "on the command line --scene-dir DIR)"
                )
        self._specs[scene_id] = spec
        return spec

    @staticmethod
    def _floor_spec(scene_id: str, base: SceneSpec, floor: int) -> SceneSpec:
        if base.mesh_path is None:
            raise ValueError(f"scene {scene_id!r}: scene {base.scene_id!r} is not a mesh, it has one floor")
        return scene_from_mesh(base.mesh_path, scene_id=scene_id, scale=base.mesh_scale, z_up=base.mesh_z_up,
                               floor=floor)

    def floor_ids(self, scene_id: str) -> tuple[str, ...]:
        """The ids of a scene's floors, the ground floor (the scene's own id) first (a scene given
        as an upper floor's :class:`SceneSpec` is that floor alone)."""
        spec = self.spec(scene_id)
        n = 1 if spec.mesh_floor or split_floor_id(scene_id)[1] else len(spec.metadata.get("floors", (0.0,)))
        return tuple(floor_scene_id(scene_id, k) for k in range(n))

    @staticmethod
    def episode_prefix(scene_id: str) -> str:
        """The prefix of the episode ids of a scene: its id without a mesh file suffix (an upper
        floor's: ``<prefix>_floor<k>``)."""
        base, floor = split_floor_id(scene_id)
        p = PurePosixPath(base)
        prefix = p.with_suffix("").as_posix() if p.suffix.lower() in MESH_SUFFIXES else base
        return f"{prefix}_floor{floor}" if floor else prefix

    def __repr__(self) -> str:
        return f"SceneSet({list(self._entries)!r}, folders={[str(f) for f in self.folders]!r})"


def _add(entries: dict[str, SceneSpec | Path], scene_id: str, value: SceneSpec | Path) -> None:
    old = entries.get(scene_id)
    if old is not None and old != value:
        raise ValueError(
            f"two scenes have the id {scene_id!r} ({old} and {value}); give their common folder "
            "instead, so their ids are their paths relative to it"
        )
    entries[scene_id] = value


def _expand(mesh: MeshScenes, entries: dict[str, SceneSpec | Path], folders: list[Path]) -> None:
    for raw in mesh.paths:
        p = Path(raw).expanduser()
        if p.is_dir():
            files = _mesh_files(p)
            if not files:
                raise ValueError(f"scene folder {p} holds no mesh file ({', '.join(MESH_SUFFIXES)})")
            for f in files:
                _add(entries, _relative_id(f, p), f.resolve())
            folders.append(p.resolve())
        elif p.is_file():
            if p.suffix.lower() not in MESH_SUFFIXES:
                raise ValueError(
                    f"scene file {p}: unsupported extension {p.suffix!r}; supported: {', '.join(MESH_SUFFIXES)}"
                )
            _add(entries, p.name, p.resolve())
        else:
            raise FileNotFoundError(f"scene file or folder not found: {p}")


def scene_set(scenes: ScenesArg, scene_dir: str | os.PathLike | None = None) -> SceneSet:
    """A :class:`SceneSet` from what ``make_env(scenes=...)`` takes.

    Args:
        scenes: a mesh file, a folder of mesh files, a :class:`SceneSpec`, a :class:`MeshScenes`,
            a :class:`SceneSet`, a list of these, or ``None`` (only ``scene_dir``).
        scene_dir: a further folder scene ids resolve against (Habitat's ``SCENES_DIR``).

    Raises:
        FileNotFoundError: a file or folder that does not exist.
        ValueError: a folder without mesh files, an unsupported file, two scenes with one id,
            or mesh files given with different ``scale`` / ``z_up``.
        TypeError: anything else.
    """
    if isinstance(scenes, SceneSet) and scene_dir is None:
        return scenes
    items: list[Any] = [] if scenes is None else (
        [scenes] if isinstance(scenes, (str, os.PathLike, SceneSpec, MeshScenes, SceneSet)) else list(scenes)
    )
    entries: dict[str, SceneSpec | Path] = {}
    folders: list[Path] = []
    reading: set[tuple[float, bool | None]] = set()
    for item in items:
        if isinstance(item, (str, os.PathLike)):
            item = MeshScenes(os.fspath(item))
        if isinstance(item, SceneSpec):
            _add(entries, item.scene_id, item)
        elif isinstance(item, MeshScenes):
            _expand(item, entries, folders)
            reading.add((item.scale, item.z_up))
        elif isinstance(item, SceneSet):
            for sid in item.ids:
                _add(entries, sid, item._entries[sid])
            folders.extend(item.folders)
            reading.add((item.scale, item.z_up))
        else:
            raise TypeError(
                f"scenes must be mesh paths, folders, SceneSpec or MeshScenes objects, got {type(item).__name__}"
            )
    if len(reading) > 1:
        raise ValueError(f"mesh scenes read with different scale / z_up in one set: {sorted(reading, key=str)}")
    if scene_dir is not None:
        d = Path(scene_dir).expanduser()
        if not d.is_dir():
            raise FileNotFoundError(f"scene folder not found: {d}")
        folders.append(d.resolve())
    scale, z_up = next(iter(reading)) if reading else (1.0, None)
    return SceneSet(entries, folders, scale, z_up)
