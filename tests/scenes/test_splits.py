"""Tests of the fixed scene splits and scene id resolution."""

from __future__ import annotations

import pytest
import trimesh

from sb3_egonav.scenes import SPLITS, generate_house, get_scene, scene_ids, split_scenes
from sb3_egonav.scenes.splits import MAX_SCENES_PER_SPLIT, SPLIT_SEEDS


def test_default_counts():
    assert SPLITS == {"train": 72, "val": 14, "test": 14, "tiny": 3}
    for split in ("val", "test", "tiny"):
        scenes = split_scenes(split)
        assert len(scenes) == SPLITS[split]
        assert [s.scene_id for s in scenes] == scene_ids(split)
    assert scene_ids("val")[3] == "val_003"


def test_splits_are_disjoint():
    seeds, ids = {}, {}
    for split in SPLITS:
        scenes = split_scenes(split)
        seeds[split] = {s.metadata["seed"] for s in scenes}
        ids[split] = {s.scene_id for s in scenes}
        assert len(seeds[split]) == len(scenes)
        assert all(s.scene_id.startswith(split + "_") for s in scenes)
    names = list(SPLITS)
    for i, a in enumerate(names):
        for b in names[i + 1 :]:
            assert not seeds[a] & seeds[b]
            assert not ids[a] & ids[b]
    # the seed ranges cannot overlap however many scenes are asked for
    starts = sorted(SPLIT_SEEDS.values())
    assert all(b - a >= MAX_SCENES_PER_SPLIT for a, b in zip(starts, starts[1:]))


def test_scene_seeds_and_sizes():
    val = split_scenes("val")
    assert [s.metadata["seed"] for s in val] == [2000 + i for i in range(14)]
    assert all(s.metadata["size"] == "full" for s in val)
    assert all(s.metadata["size"] == "tiny" for s in split_scenes("tiny"))
    assert val[0].boxes == generate_house(2000).boxes


def test_cached_and_prefix_stable():
    a, b = split_scenes("val"), split_scenes("val")
    assert a is not b and a[0] is b[0]
    assert split_scenes("val", 3) == a[:3]
    assert split_scenes("tiny", 5)[:3] == split_scenes("tiny")


def test_count_errors():
    with pytest.raises(ValueError, match="train, val, test, tiny"):
        split_scenes("validation")
    for bad in (0, -1, MAX_SCENES_PER_SPLIT + 1):
        with pytest.raises(ValueError, match="count"):
            split_scenes("val", bad)
    with pytest.raises(TypeError, match="count"):
        split_scenes("val", 2.0)
    with pytest.raises(ValueError, match="valid splits"):
        scene_ids("nope")


def test_get_scene_resolves_ids():
    assert get_scene("val_003") is split_scenes("val")[3]
    t = get_scene("tiny_1")
    assert t.scene_id == "tiny_001" and t is split_scenes("tiny")[1]
    assert get_scene("house_5") == generate_house(5)
    assert get_scene("tiny_house_2") == generate_house(2, size="tiny")
    assert get_scene("train_999").metadata["seed"] == 1999


@pytest.mark.parametrize("bad", ["nope", "val-003", "train_1000", "house_x", ""])
def test_get_scene_bad_ids(bad):
    with pytest.raises(ValueError, match="scene id"):
        get_scene(bad)


def test_get_scene_mesh_path(tmp_path):
    box = trimesh.creation.box(extents=(3.0, 2.0, 1.0))
    path = tmp_path / "block.obj"
    box.export(path)
    spec = get_scene(str(path))
    assert spec.mesh_path == str(path.resolve())
    assert spec.scene_id == "block"
    with pytest.raises(FileNotFoundError, match="missing.glb"):
        get_scene(str(tmp_path / "missing.glb"))
