"""Episode files of the built-in splits: deterministic, cached, keyed by the scenes' geometry."""

from __future__ import annotations

import dataclasses

import pytest

from sb3_egonav.tasks import splits
from sb3_egonav.tasks.episodes import load_episodes


@pytest.fixture
def fresh_cache(tmp_path, monkeypatch):
    """An empty cache folder, and no in-memory caches of episode lists or fingerprints."""
    monkeypatch.setenv("SB3_EGONAV_CACHE", str(tmp_path))
    splits.split_episodes.cache_clear()
    splits.scenes_fingerprint.cache_clear()
    yield tmp_path
    splits.split_episodes.cache_clear()
    splits.scenes_fingerprint.cache_clear()


def test_generation_is_deterministic():
    a = splits.generate_split_episodes("tiny", n_episodes=6)
    b = splits.generate_split_episodes("tiny", n_episodes=6)
    assert a == b
    assert len(a) == 6
    assert sorted({e.scene_id for e in a}) == ["tiny_000", "tiny_001", "tiny_002"]  # spread evenly
    c = splits.generate_split_episodes("tiny", n_episodes=6, seed=12345)
    assert c != a


def test_split_episodes_cached_on_disk(fresh_cache, monkeypatch):
    eps = splits.split_episodes("tiny", 0.1, 1.5, 3)
    name = splits.episode_file_name("tiny", 0.1, 1.5, 3)
    path = fresh_cache / "episodes" / name
    assert path.exists()
    loaded, meta = load_episodes(path)
    assert tuple(loaded) == eps
    assert meta["split"] == "tiny" and meta["scenes_fingerprint"] == splits.scenes_fingerprint("tiny")
    # in memory: the same object again
    assert splits.split_episodes("tiny", 0.1, 1.5, 3) is eps
    # from disk, without generating
    splits.split_episodes.cache_clear()

    def no_generation(*args, **kwargs):
        raise AssertionError("episodes were generated again instead of read from the cache")

    monkeypatch.setattr(splits, "generate_split_episodes", no_generation)
    assert splits.split_episodes("tiny", 0.1, 1.5, 3) == eps


def test_file_name_keys(fresh_cache):
    base = splits.episode_file_name("tiny", 0.1, 1.5)
    assert base.startswith("tiny_r0.10_h1.50_n30_") and base.endswith(".json.gz")
    assert splits.episode_file_name("tiny", 0.18, 0.88) != base
    assert splits.episode_file_name("tiny", 0.1, 1.5, 5) != base
    assert splits.episode_file_name("val", 0.1, 1.5).startswith("val_r0.10_h1.50_n994_")


def test_fingerprint_changes_file_name_when_scenes_change(fresh_cache, monkeypatch):
    before = splits.episode_file_name("tiny", 0.1, 1.5)
    original = splits.split_scenes

    def moved_scenes(split, count=None):
        out = original(split, count)
        first = out[0]
        box = dataclasses.replace(first.boxes[0], center=(first.boxes[0].center[0] + 0.01, *first.boxes[0].center[1:]))
        return [dataclasses.replace(first, boxes=(box, *first.boxes[1:])), *out[1:]]

    monkeypatch.setattr(splits, "split_scenes", moved_scenes)
    splits.scenes_fingerprint.cache_clear()
    after = splits.episode_file_name("tiny", 0.1, 1.5)
    assert after != before
    # only the fingerprint differs (the name ends ..._<fingerprint>_v2.json.gz)
    assert after.split("_")[:-2] == before.split("_")[:-2] and after.split("_")[-1] == before.split("_")[-1]
    monkeypatch.setattr(splits, "split_scenes", original)
    splits.scenes_fingerprint.cache_clear()
    assert splits.episode_file_name("tiny", 0.1, 1.5) == before


def test_unknown_split(fresh_cache):
    with pytest.raises(ValueError, match="unknown split 'bogus'.*tiny"):
        splits.split_episodes("bogus")
    with pytest.raises(ValueError, match="unknown split"):
        splits.generate_split_episodes("bogus")
    with pytest.raises(ValueError, match="n_episodes"):
        splits.generate_split_episodes("tiny", n_episodes=0)


def test_cache_dir_follows_environment(monkeypatch, tmp_path):
    monkeypatch.setenv("SB3_EGONAV_CACHE", str(tmp_path / "c"))
    assert splits.cache_dir() == tmp_path / "c"
    monkeypatch.delenv("SB3_EGONAV_CACHE")
    assert splits.cache_dir().name == "sb3_egonav"


def test_get_navgrid_cached():
    a = splits.get_navgrid("tiny_000", 0.1, 1.5)
    assert splits.get_navgrid("tiny_000", 0.1, 1.5) is a
    assert a.free.any()
