"""The Ray backend of the rollout engine: the workers are Ray actors, on one machine or a cluster.

:class:`RayBackend` runs a list of tasks like
:class:`~sb3_egonav.rollout.pool.LocalProcessBackend`: ``n_workers`` actors, each built once by
the worker factory, each handed the next task whenever it is free, and every result handed to
``on_result`` in this process as soon as it arrives. Because a task's result depends only on the
task (:mod:`sb3_egonav.rollout`), the results are those of the local backends.

Faults: an actor that dies (its node lost, its process killed) has its unfinished task run again
by a fresh actor, up to ``max_retries`` times per task; a finished task is never run twice and
never counted twice. A task that raises is a :class:`~sb3_egonav.rollout.pool.TaskError` with the
actor's traceback. On Ctrl-C the pending tasks are cancelled and the actors ended; the results
already handed on stay with the caller.

Ray is an optional dependency (``pip install "sb3_egonav[ray]"``).
"""

from __future__ import annotations

import collections
import socket
from collections.abc import Sequence
from typing import Any

import cloudpickle

from sb3_egonav.envs.ray_vec_env import connect
from sb3_egonav.rollout.pool import ResultHandler, Task, TaskError, WorkerFactory, _close

__all__ = ["RayBackend"]


class _Actor:
    """The body of one Ray actor: a worker built by the run's factory."""

    def __init__(self, factory: bytes) -> None:
        self.worker = cloudpickle.loads(factory)()

    def play(self, task: Task) -> Any:
        return self.worker(task)

    def node(self) -> str:
        return socket.gethostname()

    def close(self) -> None:
        _close(self.worker)


class RayBackend:
    """Runs tasks on ``n_workers`` Ray actors (see the module docstring).

    Args:
        n_workers: actors (at most one per task).
        address: the Ray cluster to join (``"HOST:PORT"`` or ``"auto"``); ``None``: the Ray
            instance of this process, else a new local one listening on 127.0.0.1.
        num_cpus_per_worker: CPUs Ray reserves for each actor.
        max_retries: how many times a task whose actor died is run again.

    Raises:
        ValueError: ``n_workers`` < 1 or ``max_retries`` < 0.
    """

    def __init__(self, n_workers: int, address: str | None = None, num_cpus_per_worker: float = 1.0,
                 max_retries: int = 3) -> None:
        if int(n_workers) < 1:
            raise ValueError(f"n_workers must be >= 1, got {n_workers}")
        if int(max_retries) < 0:
            raise ValueError(f"max_retries must be >= 0, got {max_retries}")
        self.n_workers, self.address = int(n_workers), address
        self.num_cpus_per_worker, self.max_retries = float(num_cpus_per_worker), int(max_retries)
        self.restarts = 0  # actors replaced after dying, in the last run

    def run(self, tasks: Sequence[Task], make_worker: WorkerFactory, on_result: ResultHandler) -> None:
        """See :class:`~sb3_egonav.rollout.pool.Backend`."""
        tasks = list(tasks)
        if not tasks:
            return
        ray = connect(self.address)
        _RayRun(ray, self, tasks, cloudpickle.dumps(make_worker), on_result).run()


class _RayRun:
    """One run of :class:`RayBackend`: actors, the queue of task indices, the calls in flight."""

    def __init__(self, ray: Any, backend: RayBackend, tasks: list[Task], factory: bytes,
                 on_result: ResultHandler) -> None:
        self.ray, self.backend, self.tasks, self.factory, self.on_result = ray, backend, tasks, factory, on_result
        self.actor_cls = ray.remote(num_cpus=backend.num_cpus_per_worker, max_restarts=0)(_Actor)
        self.todo = collections.deque(range(len(tasks)))
        self.pending: dict[Any, tuple[Any, int]] = {}  # object ref -> (actor, task index)
        self.tries = collections.Counter()
        self.actors: list[Any] = []
        backend.restarts = 0

    def _submit(self, actor: Any) -> None:
        if self.todo:
            i = self.todo.popleft()
            self.tries[i] += 1
            self.pending[actor.play.remote(self.tasks[i])] = (actor, i)

    def _new_actor(self) -> Any:
        actor = self.actor_cls.remote(self.factory)
        self.actors.append(actor)
        return actor

    def _lost(self, actor: Any, i: int, exc: Exception) -> Any | None:
        """An actor died while playing task ``i``: run it again on a fresh actor."""
        self.actors.remove(actor)
        if self.tries[i] > self.backend.max_retries:
            raise RuntimeError(f"task {self.tasks[i].key!r} lost its Ray actor {self.tries[i]} times: {exc}")
        self.todo.appendleft(i)
        self.backend.restarts += 1
        return self._new_actor()

    def run(self) -> None:
        ray = self.ray
        try:
            for _ in range(min(self.backend.n_workers, len(self.tasks))):
                self._submit(self._new_actor())
            while self.pending:
                (ref,), _ = ray.wait(list(self.pending), num_returns=1)
                actor, i = self.pending.pop(ref)
                try:
                    result = ray.get(ref)
                except ray.exceptions.RayTaskError as exc:
                    raise TaskError(self.tasks[i].key, str(exc)) from None
                except ray.exceptions.RayActorError as exc:
                    actor = self._lost(actor, i, exc)
                else:
                    self.on_result(self.tasks[i], result)
                self._submit(actor)
        except KeyboardInterrupt:
            for ref in self.pending:
                ray.cancel(ref, force=True)
            raise
        finally:
            for actor in self.actors:
                try:
                    ray.kill(actor)
                except Exception:  # noqa: BLE001 - already gone
                    pass
