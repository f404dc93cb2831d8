"""Workers and envs for the rollout engine's tests (a module of their own, so that spawned worker
processes can import them by name)."""

from __future__ import annotations

import os
import time
from typing import Any

import numpy as np

from sb3_egonav.rollout.pool import Task


def reference_draws(run_seed: int, key: tuple[int, ...], n: int = 4) -> list[int]:
    """What :class:`Draws` returns for task ``key``, computed without the engine:
    ``SeedSequence([run_seed, *key])``'s first 32-bit word seeds a generator."""
    word = np.random.SeedSequence([run_seed, *key]).generate_state(1, dtype=np.uint32)[0]
    return np.random.default_rng(int(word)).integers(0, 2**31, size=n).tolist()


class Draws:
    """A worker whose result depends only on its task: draws from the task's seed. It counts the
    tasks it played, which must not leak into the results."""

    def __init__(self, fail_on: Any = None, sleep_s: float = 0.0, fail_at_start: bool = False) -> None:
        if fail_at_start:
            raise OSError("this worker cannot start")
        self.fail_on, self.sleep_s, self.calls = fail_on, sleep_s, 0

    def __call__(self, task: Task) -> dict[str, Any]:
        self.calls += 1
        if task.key == self.fail_on:
            raise ValueError(f"task {task.key} is the one that fails")
        time.sleep(self.sleep_s)
        return {"draws": np.random.default_rng(task.seed).integers(0, 2**31, size=4).tolist(),
                "payload": task.payload}


class WhoAmI:
    """A worker that says which process played a task and how many tasks that worker played."""

    def __init__(self) -> None:
        self.calls = 0

    def __call__(self, task: Task) -> tuple[int, int]:
        self.calls += 1
        time.sleep(0.05)
        return os.getpid(), self.calls


class ExpertEpisodes:
    """A worker playing a real env: the shortest-path expert with exploration on the tiny split,
    episode ``key[0]`` reset with the task's seed; the result is the actions and the last pose."""

    def __init__(self) -> None:
        import sb3_egonav
        from sb3_egonav.agents import ShortestPathExpert
        from sb3_egonav.rollout import make_runner

        self.env = sb3_egonav.make_env("noisy", "tiny", width=16, height=16, max_episode_steps=80)
        self.agent = make_runner(ShortestPathExpert(self.env, exploration=0.3), self.env)

    def __call__(self, task: Task) -> dict[str, Any]:
        from sb3_egonav.rollout import agent_seed, play_episode

        actions: list[int] = []
        end = play_episode(self.env, self.agent, seed=task.seed, options={"episode_index": task.key[0]},
                           agent_seed=agent_seed(7, task.key[0]),
                           on_step=lambda step: actions.append(step.action))
        return {"actions": actions, "pose": np.asarray(end.info["pose"]).tolist(), "steps": end.steps}

    def close(self) -> None:
        self.env.close()


class DiesOnce:
    """A worker whose process dies (``os._exit``) the first time it plays task ``key`` — the
    marker file says it did — and otherwise draws as :class:`Draws`."""

    def __init__(self, key: Any, marker: str) -> None:
        self.key, self.marker, self.draws = key, marker, Draws()

    def __call__(self, task: Task) -> dict[str, Any]:
        if task.key == self.key and not os.path.exists(self.marker):
            open(self.marker, "w").close()
            os._exit(1)
        return self.draws(task)


class CannotImport:
    """A worker whose construction fails as on a machine without the package."""

    def __init__(self) -> None:
        raise ModuleNotFoundError("No module named 'sb3_egonav'", name="sb3_egonav")

    def __call__(self, task: Task) -> None:  # pragma: no cover - never built
        return None


class ThreadPools:
    """A worker that imports torch while it is built (as an env with an odometer does) and
    reports the thread counts its tasks run with: torch's and the BLAS pools'."""

    def __init__(self) -> None:
        import torch  # noqa: F401

    def __call__(self, task: Task) -> dict[str, Any]:
        import torch
        from threadpoolctl import threadpool_info

        return {"torch": torch.get_num_threads(),
                "blas": sorted({p["num_threads"] for p in threadpool_info() if p["user_api"] == "blas"})}


class OneTorchThread:
    """A worker that sets torch to one thread while it is built (as the collection's and the
    evaluation's workers do) and reports the count its tasks run with."""

    def __init__(self) -> None:
        import torch

        torch.set_num_threads(1)

    def __call__(self, task: Task) -> int:
        import torch

        return torch.get_num_threads()
