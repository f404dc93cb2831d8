"""Fixed scene splits of procedural houses, and resolving a scene id back to its scene.

Each split draws its houses from its own range of seeds, so no house is in two splits:

=========  ===============  ===========  ==============
split      default count    seeds        ids
=========  ===============  ===========  ==============
``train``  72               1000 + i     ``train_000``
``val``    14               2000 + i     ``val_000``
``test``   14               3000 + i     ``test_000``
``tiny``   3                9000 + i     ``tiny_000``
=========  ===============  ===========  ==============

``tiny`` holds small 2-3 room houses (``size="tiny"``) for fast tests. Up to
:data:`MAX_SCENES_PER_SPLIT` scenes can be asked for in each split; the first ``n`` scenes of
a split never change when more are asked for.
"""

from __future__ import annotations

import re
from functools import lru_cache
from pathlib import Path

from sb3_egonav.scenes.mesh import scene_from_mesh
from sb3_egonav.scenes.procedural import generate_house
from sb3_egonav.scenes.spec import SceneSpec

__all__ = [
    "SPLITS",
    "SPLIT_SEEDS",
    "MAX_SCENES_PER_SPLIT",
    "split_scenes",
    "get_scene",
    "scene_ids",
]

SPLITS: dict[str, int] = {"train": 72, "val": 14, "test": 14, "tiny": 3}
"""Default number of scenes in each split."""

SPLIT_SEEDS: dict[str, int] = {"train": 1000, "val": 2000, "test": 3000, "tiny": 9000}
"""Seed of each split's first scene (scene ``i`` has seed ``SPLIT_SEEDS[split] + i``)."""

MAX_SCENES_PER_SPLIT = 1000
"""The seed ranges of the splits are this wide, so they never overlap."""

_SIZES = {"train": "full", "val": "full", "test": "full", "tiny": "tiny"}
_ID_RE = re.compile(r"^(train|val|test|tiny)_(\d+)$")
_HOUSE_RE = re.compile(r"^(tiny_)?house_(\d+)$")
_MESH_SUFFIXES = (".obj", ".glb", ".gltf", ".ply", ".urdf")


def _check_split(split: str) -> None:
    if split not in SPLITS:
        raise ValueError(f"unknown split {split!r}; valid splits: {', '.join(SPLITS)}")


def _check_count(split: str, count: int) -> None:
    if isinstance(count, bool) or not isinstance(count, int):
        raise TypeError(f"count must be an int or None, got {type(count).__name__}")
    if not 1 <= count <= MAX_SCENES_PER_SPLIT:
        raise ValueError(
            f"count for split {split!r} must be in [1, {MAX_SCENES_PER_SPLIT}], got {count}"
        )


@lru_cache(maxsize=2 * MAX_SCENES_PER_SPLIT)
def _split_scene(split: str, index: int) -> SceneSpec:
    return generate_house(
        SPLIT_SEEDS[split] + index, scene_id=f"{split}_{index:03d}", size=_SIZES[split]
    )


def scene_ids(split: str, count: int | None = None) -> list[str]:
    """The scene ids of a split, without generating the scenes.

    Args:
        split: one of ``"train"``, ``"val"``, ``"test"``, ``"tiny"``.
        count: number of scenes (default ``SPLITS[split]``), 1 to ``MAX_SCENES_PER_SPLIT``.

    Raises:
        ValueError: on an unknown split or a count out of range.
    """
    _check_split(split)
    n = SPLITS[split] if count is None else count
    _check_count(split, n)
    return [f"{split}_{i:03d}" for i in range(n)]


def split_scenes(split: str, count: int | None = None) -> list[SceneSpec]:
    """The procedural houses of a split (generated once, then cached).

    Args:
        split: one of ``"train"``, ``"val"``, ``"test"``, ``"tiny"``.
        count: number of scenes (default ``SPLITS[split]``), 1 to ``MAX_SCENES_PER_SPLIT``;
            the first scenes of a split are the same whatever the count.

    Returns:
        A new list of :class:`SceneSpec` (the specs themselves are immutable and shared).

    Raises:
        ValueError: on an unknown split or a count out of range.
        TypeError: if ``count`` is not an int.
    """
    _check_split(split)
    n = SPLITS[split] if count is None else count
    _check_count(split, n)
    return [_split_scene(split, i) for i in range(n)]


def get_scene(scene_id: str | Path) -> SceneSpec:
    """Resolve a scene id (or a mesh file path) to its :class:`SceneSpec`.

    Accepted forms:

    * a split scene id, ``"<split>_<index>"`` such as ``"train_000"`` or ``"tiny_2"``;
    * a procedural house by seed, ``"house_<seed>"`` or ``"tiny_house_<seed>"`` (the default
      ids of :func:`~sb3_egonav.scenes.procedural.generate_house`);
    * a path to a mesh file (``.obj``, ``.glb``, ``.gltf``, ``.ply`` or ``.urdf``), loaded
      with :func:`~sb3_egonav.scenes.mesh.scene_from_mesh`.

    Raises:
        ValueError: if the id has none of these forms or its index is out of range.
        FileNotFoundError: if it names a mesh file that does not exist.
    """
    if isinstance(scene_id, Path) or str(scene_id).lower().endswith(_MESH_SUFFIXES):
        return scene_from_mesh(scene_id)
    if not isinstance(scene_id, str):
        raise TypeError(f"scene_id must be a str or a path, got {type(scene_id).__name__}")
    m = _ID_RE.match(scene_id)
    if m is not None:
        split, index = m.group(1), int(m.group(2))
        if index >= MAX_SCENES_PER_SPLIT:
            raise ValueError(f"scene id {scene_id!r}: index must be below {MAX_SCENES_PER_SPLIT}")
        return _split_scene(split, index)
    m = _HOUSE_RE.match(scene_id)
    if m is not None:
        return generate_house(int(m.group(2)), size="tiny" if m.group(1) else "full")
    raise ValueError(
        f"unknown scene id {scene_id!r}; expected '<split>_<index>' with split in "
        f"{', '.join(SPLITS)} (e.g. 'val_003'), 'house_<seed>', 'tiny_house_<seed>', or a path "
        f"to a mesh file ({', '.join(_MESH_SUFFIXES)})"
    )
