"""PointNav episodes: sampling (following Habitat's generator) and gzipped-JSON split files.

Habitat's PointNav generator draws a start and a goal on the same navigable island, keeps the
pair when the geodesic distance lies in a range and the geodesic/euclidean ratio is at least
1.1 (a small share of near-straight episodes is kept), and rejects starts on small islands.

Episode files carry the version of the geometry their geodesic distances come from
(``geodesic_version``): 1, the navigation grid's fast-marching field (distances a few percent
long, bundled for comparison only); 2, the current geometry (exact for box scenes, see
:mod:`sb3_egonav.sim.exactnav`; the raster grid for meshes).
"""

from __future__ import annotations

import dataclasses
import gzip
import io
import json
import math
import os
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np

from sb3_egonav.fileio import atomic_write_bytes
from sb3_egonav.sim.navgrid import NavGrid

__all__ = [
    "Episode",
    "EpisodeCriteria",
    "sample_episodes",
    "save_episodes",
    "load_episodes",
    "EPISODE_FORMAT",
    "GEODESIC_VERSION",
]

EPISODE_FORMAT = "sb3_egonav.pointnav_episodes"
_VERSION = 1
#: Version of the geometry that new episodes' geodesic distances come from.
GEODESIC_VERSION = 2


@dataclass(frozen=True)
class Episode:
    """One PointNav episode: start pose and goal position in a scene."""

    episode_id: str
    scene_id: str
    start: tuple[float, float, float]
    goal: tuple[float, float]
    geodesic_distance: float
    euclidean_distance: float
    #: geometry the geodesic distance was computed on (see the module docstring)
    geodesic_version: int = GEODESIC_VERSION

    @classmethod
    def from_dict(cls, d: dict) -> Episode:
        """Build from the JSON form (validating the fields)."""
        try:
            start = tuple(float(v) for v in d["start"])
            goal = tuple(float(v) for v in d["goal"])
            ep = cls(
                str(d["episode_id"]),
                str(d["scene_id"]),
                start,  # type: ignore[arg-type]
                goal,  # type: ignore[arg-type]
                float(d["geodesic_distance"]),
                float(d["euclidean_distance"]),
                int(d.get("geodesic_version", 1)),
            )
        except (KeyError, TypeError, ValueError) as exc:
            raise ValueError(f"malformed episode record {d!r}: {exc}") from exc
        if len(ep.start) != 3 or len(ep.goal) != 2:
            raise ValueError(f"malformed episode record {d!r}: start needs 3 and goal 2 numbers")
        return ep


@dataclass(frozen=True)
class EpisodeCriteria:
    """What a sampled episode must satisfy (Habitat's generator settings).

    Attributes:
        min_geodesic, max_geodesic: the geodesic start-goal distance range, metres.
        min_ratio: least geodesic / euclidean ratio (near-straight episodes are rejected ...).
        straight_keep_prob: ... except with this probability.
        min_island_area: least area of the navigable island of start and goal, m².
        max_goal_tries: goals drawn per episode before giving up.
        starts_per_goal: start candidates drawn per goal.

    Raises:
        ValueError: a nonsensical range or ratio.
    """

    min_geodesic: float = 1.0
    max_geodesic: float = 30.0
    min_ratio: float = 1.1
    straight_keep_prob: float = 0.02
    min_island_area: float = 2.0
    max_goal_tries: int = 200
    starts_per_goal: int = 128

    def __post_init__(self) -> None:
        if not (0 < self.min_geodesic < self.max_geodesic):
            raise ValueError(
                f"need 0 < min_geodesic < max_geodesic, got {self.min_geodesic}, {self.max_geodesic}"
            )
        if self.min_ratio < 1.0:
            raise ValueError(f"min_ratio must be >= 1, got {self.min_ratio}")


def sample_episodes(
    grid: NavGrid,
    scene_id: str,
    n: int,
    rng: np.random.Generator,
    criteria: EpisodeCriteria | None = None,
    *,
    id_prefix: str | None = None,
    **criteria_fields: Any,
) -> list[Episode]:
    """Sample ``n`` episodes in one scene.

    Each episode draws a goal (one shortest-path solve), then ``criteria.starts_per_goal``
    start candidates on the goal's island, keeping the first that passes the filters: geodesic
    distance in ``[min_geodesic, max_geodesic]`` and geodesic / euclidean ``>= min_ratio``
    (a candidate below the ratio passes with probability ``straight_keep_prob``).

    Args:
        grid: the scene's navigation grid.
        scene_id: the scene's id (and the episode ids' prefix unless ``id_prefix``).
        n: how many episodes.
        rng: the random generator (the same state gives the same episodes).
        criteria: the filters (default :class:`EpisodeCriteria`).
        id_prefix: prefix of the episode ids.
        **criteria_fields: :class:`EpisodeCriteria` fields overriding ``criteria``'s.

    Raises:
        ValueError: bad arguments, or no valid episode could be found within the bounded number
            of tries (the scene is too small for the requested distance range).
    """
    if n < 0:
        raise ValueError(f"number of episodes must be >= 0, got {n}")
    try:
        c = dataclasses.replace(criteria or EpisodeCriteria(), **criteria_fields)
    except TypeError as exc:
        raise ValueError(f"unknown episode criteria {sorted(criteria_fields)}: {exc}") from None
    min_geodesic, max_geodesic, min_ratio = c.min_geodesic, c.max_geodesic, c.min_ratio
    straight_keep_prob, min_island_area = c.straight_keep_prob, c.min_island_area
    max_goal_tries, starts_per_goal = c.max_goal_tries, c.starts_per_goal
    labels, areas = grid.islands()
    good_islands = np.nonzero(areas >= min_island_area)[0]
    good_islands = good_islands[good_islands > 0]
    if good_islands.size == 0:
        raise ValueError(
            f"scene {scene_id!r} has no navigable island of at least {min_island_area} m²"
        )
    ok = np.isin(labels, good_islands)
    cells = np.argwhere(ok)
    prefix = id_prefix if id_prefix is not None else scene_id
    episodes: list[Episode] = []
    res = grid.resolution
    for k in range(n):
        found = None
        for _ in range(max_goal_tries):
            gy, gx = cells[rng.integers(len(cells))]
            goal = grid.cell_center(int(gy), int(gx))
            field = grid.geodesic_field(goal)
            same = np.argwhere(labels == labels[gy, gx])
            cand = same[rng.integers(len(same), size=starts_per_goal)]
            sx = grid.origin[0] + (cand[:, 1] + 0.5) * res
            sy = grid.origin[1] + (cand[:, 0] + 0.5) * res
            d_geo = field.distances(np.stack([sx, sy], axis=1))
            d_euc = np.hypot(sx - goal[0], sy - goal[1])
            ratio = d_geo / np.maximum(d_euc, 1e-9)
            keep_straight = rng.random(starts_per_goal) < straight_keep_prob
            valid = (
                np.isfinite(d_geo)
                & (d_geo >= min_geodesic)
                & (d_geo <= max_geodesic)
                & ((ratio >= min_ratio) | keep_straight)
            )
            idx = np.nonzero(valid)[0]
            if idx.size:
                i = int(idx[0])
                start = (float(sx[i]), float(sy[i]), float(rng.uniform(-math.pi, math.pi)))
                found = Episode(
                    f"{prefix}_{k:05d}",
                    scene_id,
                    start,
                    (float(goal[0]), float(goal[1])),
                    float(d_geo[i]),
                    float(d_euc[i]),
                )
                break
        if found is None:
            raise ValueError(
                f"could not sample a valid episode in scene {scene_id!r} after {max_goal_tries} "
                f"goals (geodesic range [{min_geodesic}, {max_geodesic}] m, ratio >= {min_ratio})"
            )
        episodes.append(found)
    return episodes


def save_episodes(path: str | os.PathLike, episodes: list[Episode], **meta) -> Path:
    """Write episodes as gzipped JSON atomically (temp file + rename)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    doc = {"format": EPISODE_FORMAT, "version": _VERSION, **meta,
           "episodes": [asdict(e) for e in episodes]}
    raw = io.BytesIO()
    with gzip.GzipFile(fileobj=raw, mode="wb", mtime=0) as fh:
        fh.write(json.dumps(doc, separators=(",", ":")).encode())
    return atomic_write_bytes(path, raw.getvalue())


def load_episodes(path: str | os.PathLike) -> tuple[list[Episode], dict]:
    """Read an episode file written by :func:`save_episodes`.

    Returns:
        ``(episodes, metadata)``.

    Raises:
        FileNotFoundError: no such file.
        ValueError: the file is not a valid episode file.
    """
    path = Path(path)
    if not path.exists():
        raise FileNotFoundError(f"episode file not found: {path}")
    try:
        with gzip.open(path, "rb") as fh:
            doc = json.loads(fh.read().decode())
    except (OSError, EOFError, json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise ValueError(f"episode file {path} is corrupted or not gzipped JSON: {exc}") from exc
    if not isinstance(doc, dict) or doc.get("format") != EPISODE_FORMAT:
        raise ValueError(f"{path} is not an sb3_egonav episode file (format field missing)")
    if doc.get("version") != _VERSION:
        raise ValueError(f"{path}: unsupported episode file version {doc.get('version')!r}")
    eps = [Episode.from_dict(d) for d in doc.get("episodes", [])]
    meta = {k: v for k, v in doc.items() if k != "episodes"}
    return eps, meta
