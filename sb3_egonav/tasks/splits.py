"""Episode files of the built-in scene splits: bundled, cached, or generated on demand.

Episodes depend on the agent (its radius and height decide the navigable area), so a split's
episode file is keyed by ``(split, agent_radius, agent_height)``, and by the geometry version
its geodesics come from (``_v2`` in the name; the version-1 files, on the older grid geometry,
stay bundled and load with ``split_episodes(split, version=1)``). Lookup order:

1. the package's bundled files (``sb3_egonav/data/episodes``),
2. the user cache (``$SB3_EGONAV_CACHE`` or ``~/.cache/sb3_egonav``),
3. generation, deterministic from the split's seed, written to the cache.
"""

from __future__ import annotations

import os
from functools import lru_cache
from pathlib import Path

import numpy as np

from sb3_egonav.scenes import get_scene, scene_ids, split_scenes
from sb3_egonav.sim.exactnav import scene_navigation
from sb3_egonav.tasks.episodes import (
    GEODESIC_VERSION,
    Episode,
    load_episodes,
    sample_episodes,
    save_episodes,
)

__all__ = [
    "DEFAULT_EPISODE_COUNTS",
    "EPISODE_SEEDS",
    "episode_file_name",
    "generate_split_episodes",
    "save_split_episodes",
    "split_episodes",
    "get_navgrid",
    "cache_dir",
    "scenes_fingerprint",
    "BUNDLED_EPISODE_DIR",
]

#: Default number of episodes per split, like Habitat's Gibson PointNav (~8.8k train, ~1k val).
DEFAULT_EPISODE_COUNTS = {"train": 8784, "val": 994, "test": 994, "tiny": 30}
#: Seed of each split's episode generator.
EPISODE_SEEDS = {"train": 11, "val": 22, "test": 33, "tiny": 44}

BUNDLED_EPISODE_DIR = Path(__file__).resolve().parent.parent / "data" / "episodes"


def cache_dir() -> Path:
    """The user cache folder for generated files."""
    root = os.environ.get("SB3_EGONAV_CACHE") or os.path.join(os.path.expanduser("~"), ".cache", "sb3_egonav")
    return Path(root)


@lru_cache(maxsize=8)
def scenes_fingerprint(split: str) -> str:
    """A short hash of the geometry of a split's scenes: episode files are only valid for it."""
    import hashlib

    h = hashlib.sha1()
    for spec in split_scenes(split):
        h.update(repr((spec.scene_id, spec.bounds, spec.floor_regions, spec.boxes)).encode())
    return h.hexdigest()[:10]


def episode_file_name(split: str, agent_radius: float, agent_height: float, n_episodes: int | None = None,
                      version: int = GEODESIC_VERSION) -> str:
    """File name of a split's episodes for an agent size (includes the scenes' fingerprint and,
    from version 2 on, the geometry version)."""
    n = DEFAULT_EPISODE_COUNTS[split] if n_episodes is None else n_episodes
    tag = "" if version == 1 else f"_v{int(version)}"
    return f"{split}_r{agent_radius:.2f}_h{agent_height:.2f}_n{n}_{scenes_fingerprint(split)}{tag}.json.gz"


@lru_cache(maxsize=96)
def get_navgrid(scene_id: str, agent_radius: float, agent_height: float, resolution: float = 0.05):
    """The (cached) navigation geometry of a scene for an agent size (exact for box scenes)."""

    return scene_navigation(get_scene(scene_id), agent_radius, agent_height, resolution)


def generate_split_episodes(
    split: str,
    agent_radius: float = 0.1,
    agent_height: float = 1.5,
    n_episodes: int | None = None,
    seed: int | None = None,
    n_scenes: int | None = None,
    resolution: float = 0.05,
    progress: bool = False,
) -> list[Episode]:
    """Sample a split's episodes, spread evenly over its scenes (deterministic from ``seed``)."""

    if split not in DEFAULT_EPISODE_COUNTS:
        raise ValueError(f"unknown split {split!r}; choose one of {sorted(DEFAULT_EPISODE_COUNTS)}")
    n_total = DEFAULT_EPISODE_COUNTS[split] if n_episodes is None else int(n_episodes)
    if n_total < 1:
        raise ValueError(f"n_episodes must be >= 1, got {n_total}")
    seed = EPISODE_SEEDS[split] if seed is None else int(seed)
    ids = scene_ids(split, n_scenes)
    per = [n_total // len(ids) + (1 if i < n_total % len(ids) else 0) for i in range(len(ids))]
    it = zip(ids, per)
    if progress:
        from tqdm.auto import tqdm

        it = tqdm(list(it), desc=f"episodes {split}", unit="scene")
    out: list[Episode] = []
    for k, (sid, n) in enumerate(it):
        if n == 0:
            continue
        grid = get_navgrid(sid, agent_radius, agent_height, resolution)
        rng = np.random.default_rng([seed, k])
        out.extend(sample_episodes(grid, sid, n, rng))
    return out


def save_split_episodes(
    path: str | os.PathLike,
    episodes: list[Episode],
    split: str,
    agent_radius: float,
    agent_height: float,
    seed: int | None = None,
) -> Path:
    """Write a split's episodes with the metadata that identifies them (agent, seed, scenes)."""
    return save_episodes(
        path,
        episodes,
        split=split,
        agent_radius=agent_radius,
        agent_height=agent_height,
        seed=EPISODE_SEEDS[split] if seed is None else int(seed),
        scenes_fingerprint=scenes_fingerprint(split),
    )


@lru_cache(maxsize=8)
def split_episodes(
    split: str, agent_radius: float = 0.1, agent_height: float = 1.5, n_episodes: int | None = None,
    version: int = GEODESIC_VERSION,
) -> tuple[Episode, ...]:
    """The episodes of a built-in split for an agent size (bundled, cached or generated).

    ``version`` picks the geometry the episodes were made on: the current one by default, or 1
    for the older bundled files (kept so results can be compared; never regenerated).
    """
    if split not in DEFAULT_EPISODE_COUNTS:
        raise ValueError(f"unknown split {split!r}; choose one of {sorted(DEFAULT_EPISODE_COUNTS)}")
    if version not in (1, GEODESIC_VERSION):
        raise ValueError(f"unknown episode geometry version {version!r}; choose 1 or {GEODESIC_VERSION}")
    name = episode_file_name(split, agent_radius, agent_height, n_episodes, version)
    for folder in (BUNDLED_EPISODE_DIR, cache_dir() / "episodes"):
        path = folder / name
        if path.exists():
            return tuple(load_episodes(path)[0])
    if version != GEODESIC_VERSION:
        raise FileNotFoundError(
            f"no version-{version} episode file {name} is bundled: only the current geometry's "
            f"episodes (version {GEODESIC_VERSION}) can be generated"
        )
    eps = generate_split_episodes(split, agent_radius, agent_height, n_episodes)
    try:
        save_split_episodes(cache_dir() / "episodes" / name, eps, split, agent_radius, agent_height)
    except OSError:  # read-only home: keep the episodes in memory only
        pass
    return tuple(eps)
