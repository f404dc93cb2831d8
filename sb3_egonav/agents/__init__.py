"""Non-learned agents: the shortest-path expert, a random agent, a blind collision walk, the classic
mapping planner."""

from __future__ import annotations

from typing import Any

from sb3_egonav.agents.classic import ClassicAgent
from sb3_egonav.agents.expert import CollisionWalker, RandomAgent, ShortestPathExpert

__all__ = ["ShortestPathExpert", "RandomAgent", "CollisionWalker", "ClassicAgent"]


def __getattr__(name: str) -> Any:
    if name == "ClassicAgent":
        return ClassicAgent
    raise AttributeError(f"module 'sb3_egonav.agents' has no attribute {name!r}")


def __dir__() -> list[str]:
    """Module attributes including the lazily imported ``ClassicAgent``."""
    return sorted(set(globals()) | set(__all__))
