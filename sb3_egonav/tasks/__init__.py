"""PointNav task: episodes (sampling, files, built-in splits, user scenes, Habitat's format) and reward."""

from sb3_egonav.tasks.episodes import (
    Episode,
    EpisodeCriteria,
    load_episodes,
    sample_episodes,
    save_episodes,
)
from sb3_egonav.tasks.habitat import load_habitat_episodes, save_habitat_episodes
from sb3_egonav.tasks.navcache import navgrid_of
from sb3_egonav.tasks.reward import pointnav_reward
from sb3_egonav.tasks.scene_episodes import EpisodeSampling, resolve_episodes, sample_scene_episodes

__all__ = [
    "Episode",
    "EpisodeCriteria",
    "EpisodeSampling",
    "load_episodes",
    "sample_episodes",
    "save_episodes",
    "sample_scene_episodes",
    "resolve_episodes",
    "load_habitat_episodes",
    "save_habitat_episodes",
    "navgrid_of",
    "pointnav_reward",
]
