"""The one seeding rule of the rollout engine: a task's seed from the run's seed and its key.

:func:`derive_seed` is the only derivation: ``SeedSequence([seed, *key])``, its first 32-bit
word. A task's seed therefore depends on nothing but the run's seed and the task's key (never on
the worker that runs it, the number of workers or the order of the tasks). The evaluation's
seeds are this rule with the key ``(episode_index,)`` for the env and ``(episode_index, 1)`` for
the agent's own randomness; an egomotion shard's is the key ``(split code, house index, part)``.
"""

from __future__ import annotations

from collections.abc import Iterable

import numpy as np

__all__ = ["derive_seed", "episode_seed", "agent_seed"]

#: The key element that names the agent's stream of an episode (the env's stream has none).
AGENT_STREAM = 1


def derive_seed(seed: int, key: Iterable[int]) -> int:
    """The seed of the task ``key`` in a run seeded ``seed``: a 32-bit integer.

    Args:
        seed: the run's seed (``>= 0``).
        key: the task's key, non-negative integers (e.g. ``(episode_index,)``).

    Raises:
        ValueError: ``seed`` or an element of ``key`` is negative.
    """
    words = [int(seed), *(int(k) for k in key)]
    if any(w < 0 for w in words):
        raise ValueError(f"seed and task key must be >= 0, got seed {seed} and key {tuple(key)}")
    return int(np.random.SeedSequence(words).generate_state(1, np.uint32)[0])


def episode_seed(seed: int, index: int) -> int:
    """The ``env.reset`` seed of episode ``index`` under evaluation seed ``seed``.

    :func:`derive_seed` of ``(seed, (index,))``, so it is the same for every agent, process and
    worker count.

    Raises:
        ValueError: ``seed`` or ``index`` is negative.
    """
    if int(seed) < 0 or int(index) < 0:
        raise ValueError(f"seed and episode index must be >= 0, got {seed}, {index}")
    return derive_seed(seed, (index,))


def agent_seed(seed: int, index: int) -> int:
    """Seed of the agent's own randomness in episode ``index`` (a stream apart from the env's):
    :func:`derive_seed` of ``(seed, (index, 1))``."""
    return derive_seed(seed, (index, AGENT_STREAM))
