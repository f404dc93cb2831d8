"""Episodes of user scenes: sampled on first use (deterministic, cached on disk) or read from a
file (this package's format or Habitat's PointNav format, told apart by their content).

Episodes sampled in a scene get ids ``<scene id without suffix>_<index>`` (``"flat_00003"``) and
keep the scene id relative to its folder, so nothing in an episode file is an absolute path.
"""

from __future__ import annotations

import contextlib
import hashlib
import os
import zlib
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from sb3_egonav.scenes import SceneSet
from sb3_egonav.tasks.episodes import (
    GEODESIC_VERSION,
    Episode,
    EpisodeCriteria,
    load_episodes,
    sample_episodes,
    save_episodes,
)
from sb3_egonav.tasks.habitat import (
    habitat_scene_set,
    is_habitat_episode_file,
    load_habitat_episodes,
)
from sb3_egonav.tasks.navcache import cache_lock, geometry_key, scene_and_grid
from sb3_egonav.tasks.splits import cache_dir

__all__ = ["EpisodeSampling", "sample_scene_episodes", "resolve_episodes"]


@dataclass(frozen=True)
class EpisodeSampling:
    """How the episodes of user scenes are sampled (``make_env(scenes=..., episodes=...)``).

    Attributes:
        per_scene: episodes in each scene (a building's spread over its floors by navigable area).
        seed: the sampling seed: scene ``s`` draws from ``default_rng([seed, crc32(s)])``, so a
            scene's episodes do not depend on the other scenes of the set.
        criteria: the filters (Habitat's generator settings by default).
    """

    per_scene: int = 50
    seed: int = 0
    criteria: EpisodeCriteria = field(default_factory=EpisodeCriteria)

    def __post_init__(self) -> None:
        if isinstance(self.per_scene, bool) or not isinstance(self.per_scene, int) or self.per_scene < 1:
            raise ValueError(f"per_scene must be an int >= 1, got {self.per_scene!r}")
        if isinstance(self.seed, bool) or not isinstance(self.seed, int) or self.seed < 0:
            raise ValueError(f"seed must be an int >= 0, got {self.seed!r}")


def _floor_counts(grids: Sequence[Any], n: int, min_island_area: float) -> list[int]:
    """``n`` episodes spread over a building's floors in proportion to their islands' area
    (largest remainders; islands smaller than ``min_island_area`` do not count)."""
    if len(grids) == 1:
        return [n]
    areas = np.array([float(a[1:][a[1:] >= min_island_area].sum()) for a in (g.islands()[1] for g in grids)])
    if areas.sum() <= 0:
        return [n] + [0] * (len(grids) - 1)  # floor 0 then says why it has no episode
    quota = n * areas / areas.sum()
    counts = np.floor(quota).astype(int)
    for k in np.argsort(-(quota - counts), kind="stable")[: n - int(counts.sum())]:
        counts[k] += 1
    return [int(c) for c in counts]


def _sample(scenes: SceneSet, agent: tuple[float, float, float], sampling: EpisodeSampling) -> list[Episode]:
    out: list[Episode] = []
    for sid in scenes.ids:
        floors = scenes.floor_ids(sid)
        grids = [scene_and_grid(fid, scenes, *agent)[1] for fid in floors]
        counts = _floor_counts(grids, sampling.per_scene, sampling.criteria.min_island_area)
        for fid, grid, n in zip(floors, grids, counts):
            if n == 0:
                continue
            rng = np.random.default_rng([sampling.seed, zlib.crc32(fid.encode())])
            out.extend(sample_episodes(grid, fid, n, rng, sampling.criteria,
                                       id_prefix=SceneSet.episode_prefix(fid)))
    return out


def sample_scene_episodes(
    scenes: SceneSet,
    agent_radius: float,
    agent_height: float,
    resolution: float = 0.05,
    sampling: EpisodeSampling | None = None,
) -> tuple[Episode, ...]:
    """Sample the episodes of a scene set (deterministic; cached in the user cache folder).

    A building of several floors gets ``sampling.per_scene`` episodes in all, spread over its
    floors in proportion to their navigable area; each episode's scene id is its floor's.

    Raises:
        ValueError: an empty set, or a scene too small for the criteria (the message names it).
    """
    sampling = sampling or EpisodeSampling()
    if not scenes.ids:
        raise ValueError("no scenes to sample episodes in (the scene set has only folders)")
    agent = (float(agent_radius), float(agent_height), float(resolution))
    key = hashlib.sha256(repr((
        GEODESIC_VERSION, [(sid, geometry_key(scenes.spec(sid)), scenes.floor_ids(sid)) for sid in scenes.ids],
        agent, sampling,
    )).encode()).hexdigest()[:20]
    path = cache_dir() / "episodes" / f"scenes_{key}.json.gz"
    try:
        with cache_lock(path):
            if path.exists():
                with contextlib.suppress(ValueError):
                    return tuple(load_episodes(path)[0])
            eps = _sample(scenes, agent, sampling)
            with contextlib.suppress(OSError):
                save_episodes(path, eps, scenes=list(scenes.ids), agent_radius=agent[0], agent_height=agent[1],
                              seed=sampling.seed)
    except PermissionError:  # a read-only cache folder
        eps = _sample(scenes, agent, sampling)
    return tuple(eps)


def _check_scene_ids(episodes: Sequence[Episode], scenes: SceneSet, source: str) -> None:
    for sid in dict.fromkeys(e.scene_id for e in episodes):
        if not scenes.has(sid):
            ep = next(e.episode_id for e in episodes if e.scene_id == sid)
            where = ", ".join(str(f) for f in scenes.folders) or "no scene folder"
            raise FileNotFoundError(
                f"{source}: scene {sid!r} of episode {ep} resolves to no file under the scene folder "
                f"({where}); pass the folder its scene ids are relative to (scenes=DIR, --scene-dir DIR)"
            )


def resolve_episodes(
    episodes: Any,
    scenes: SceneSet | None,
    agent_radius: float,
    agent_height: float,
    resolution: float = 0.05,
) -> tuple[tuple[Episode, ...], SceneSet | None]:
    """The episodes an env draws from, and the scene set their scene ids resolve in.

    Args:
        episodes: ``None`` or an :class:`EpisodeSampling` (sampled in ``scenes``), an episode
            file (this package's or Habitat's format), or a sequence of :class:`Episode`.
        scenes: the user scenes (``None``: built-in ids, or mesh files beside an episode file).
        agent_radius, agent_height, resolution: the agent and its grid.

    Raises:
        ValueError: sampling without scenes, an empty episode set, or a bad file.
        FileNotFoundError: a missing file, or a scene id that resolves to no file.
        TypeError: anything else.
    """
    agent = (agent_radius, agent_height, resolution)
    if episodes is None or isinstance(episodes, EpisodeSampling):
        if scenes is None:
            raise ValueError("sampling episodes needs scenes (make_env(scenes=...))")
        eps = sample_scene_episodes(scenes, *agent, sampling=episodes)
    elif isinstance(episodes, (str, bytes, os.PathLike)):
        path = Path(os.fsdecode(episodes))
        if not path.exists():
            raise FileNotFoundError(f"episode file not found: {path}")
        if scenes is None:  # scene ids relative to the episode file's folder
            scenes = SceneSet({}, folders=[path.resolve().parent])
        if is_habitat_episode_file(path):
            scenes = habitat_scene_set(scenes)
            eps = tuple(load_habitat_episodes(path, scenes, *agent))
        else:
            eps = tuple(load_episodes(path)[0])
            _check_scene_ids(eps, scenes, f"episode file {path}")
    else:
        eps = tuple(episodes)
        if not all(isinstance(e, Episode) for e in eps):
            raise TypeError("episodes must be a path, an EpisodeSampling or a sequence of Episode objects")
        if scenes is not None:
            _check_scene_ids(eps, scenes, "episodes")
    if not eps:
        raise ValueError("the episode set is empty")
    return eps, scenes
