"""PointNav task: episodes (sampling, files, built-in splits) and reward."""

from sb3_egonav.tasks.episodes import (
    Episode,
    EpisodeCriteria,
    load_episodes,
    sample_episodes,
    save_episodes,
)
from sb3_egonav.tasks.reward import pointnav_reward

__all__ = ["Episode", "EpisodeCriteria", "load_episodes", "sample_episodes", "save_episodes", "pointnav_reward"]
