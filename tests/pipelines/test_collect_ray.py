"""Egomotion collection on Ray actors: the same shards as the local collection, nothing lost or
entered twice when an actor dies (a local Ray instance on 127.0.0.1, started and shut down
here)."""

from __future__ import annotations

import functools
import json
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from sb3_egonav.envs.ray_vec_env import ray_available
from sb3_egonav.pipelines import collect
from sb3_egonav.pipelines.collect import CollectionConfig, collect_egomotion
from tests.pipelines.collect_workers import DiesAfterWriting

pytestmark = pytest.mark.skipif(not ray_available(), reason='the Ray backend is an optional extra: pip install -e ".[ray]"')

# 3 houses of the tiny split, 2 shards each
KW = dict(split="train", env_split="tiny", pairs_per_scene=6, pairs_per_episode=3, shard_size=3, seed=5,
          preset="noisy", width=16, height=16, progress=False)


@pytest.fixture(scope="module", autouse=True)
def local_ray():
    from sb3_egonav.envs.ray_vec_env import connect

    ray = connect(num_cpus=2)
    yield ray
    ray.shutdown()


def _arrays(split_dir: Path) -> dict[str, dict[str, np.ndarray]]:
    """Every shard's arrays, by file name (as the behaviour fingerprint reads them)."""
    out = {}
    for shard in sorted(split_dir.glob("*.npz")):
        with np.load(shard) as z:
            out[shard.name] = {k: z[k] for k in sorted(z.files)}
    return out


def _assert_same_arrays(a: dict[str, dict[str, np.ndarray]], b: dict[str, dict[str, np.ndarray]]) -> None:
    assert list(a) == list(b)
    for name in a:
        assert list(a[name]) == list(b[name]), name
        for key in a[name]:
            x, y = a[name][key], b[name][key]
            assert x.dtype == y.dtype and x.shape == y.shape, (name, key)
            assert x.tobytes() == y.tobytes(), (name, key)


def _counts(split_dir: Path) -> dict[str, Any]:
    """The manifest's pair counts and shard list (not this run's timing)."""
    man = json.loads((split_dir / "manifest.json").read_text())
    return {k: man[k] for k in ("n_pairs", "n_collisions", "action_counts", "shards", "complete")}


@pytest.fixture(scope="module")
def local_split(tmp_path_factory) -> Path:
    return collect_egomotion(tmp_path_factory.mktemp("local"), n_workers=0, **KW)


def test_ray_shards_are_byte_identical_to_the_local_ones(tmp_path, local_split) -> None:
    remote = collect_egomotion(CollectionConfig(tmp_path, n_workers=2, backend="ray", **_config_kw()))
    assert len(_arrays(local_split)) == 6
    _assert_same_arrays(_arrays(remote), _arrays(local_split))
    assert _counts(remote) == _counts(local_split)


def test_a_dead_actor_loses_no_shard_and_counts_none_twice(tmp_path, monkeypatch, local_split) -> None:
    marker = tmp_path / "died"
    # the actor dies after writing the shard, before the driver hears of it
    monkeypatch.setattr(collect, "_start_collector", functools.partial(DiesAfterWriting, str(marker),
                                                                         "shard-0001-00.npz"))
    remote = collect_egomotion(tmp_path / "data", n_workers=2, backend="ray", **KW)
    assert marker.exists()
    assert _counts(remote) == _counts(local_split)  # every shard once: the pair counts of a clean run
    _assert_same_arrays(_arrays(remote), _arrays(local_split))


def _config_kw() -> dict[str, Any]:
    """``KW`` as :class:`CollectionConfig` fields (the camera size an env override)."""
    kw = {k: v for k, v in KW.items() if k not in ("width", "height")}
    return {**kw, "env_overrides": {"width": KW["width"], "height": KW["height"]}}
