"""The Ray backend of the rollout engine: the workers are Ray actors, on one machine or a cluster.

:class:`RayBackend` runs a list of tasks like
:class:`~sb3_egonav.rollout.pool.LocalProcessBackend`: ``n_workers`` actors, each built once by
the worker factory, each handed the next task whenever it is free, and every result handed to
``on_result`` in this process as soon as it arrives. Because a task's result depends only on the
task (:mod:`sb3_egonav.rollout`), the results are those of the local backends.

Faults: an actor that dies (its node lost, its process killed) has its unfinished task run again
by a fresh actor, up to ``max_retries`` times per task; a finished task is never run twice and
never counted twice. A task that raises is a :class:`~sb3_egonav.rollout.pool.TaskError` with the
actor's traceback, and so is a worker factory that raises (no retry: it would raise again). A
worker that cannot import what it needs (a node without this package, or with another version)
is a ``RuntimeError`` naming the node (its host name and Ray node id, or its IP address when the
actor could not even load its class). On Ctrl-C the pending tasks are cancelled and the actors
ended; the results already handed on stay with the caller.

Ray is an optional dependency (``pip install "sb3_egonav[ray]"``).
"""

from __future__ import annotations

import collections
import re
import socket
from collections.abc import Sequence
from typing import Any

import cloudpickle

from sb3_egonav.envs.ray_vec_env import connect
from sb3_egonav.rollout.pool import ResultHandler, Task, TaskError, WorkerFactory, _close

__all__ = ["RayBackend"]


def _node_name() -> str:
    """This Ray worker's node: its host name and Ray node id."""
    import ray

    return f"{socket.gethostname()} (Ray node id {ray.get_runtime_context().get_node_id()})"


class _Actor:
    """The body of one Ray actor: a worker built by the run's factory."""

    def __init__(self, factory: bytes) -> None:
        try:
            self.worker = cloudpickle.loads(factory)()
        except ImportError as exc:  # the driver names the node in its error
            kind = ModuleNotFoundError if isinstance(exc, ModuleNotFoundError) else ImportError
            raise kind(f"{exc} [on node {_node_name()}]") from exc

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
        """See :class:`~sb3_egonav.rollout.pool.Backend`.

        Raises:
            TaskError: a task, or a worker's construction, raised (the actor's traceback).
            RuntimeError: a worker could not import what it needs (the message names the node),
                or a task lost its actor more than ``max_retries`` times.
        """
        tasks = list(tasks)
        if not tasks:
            return
        ray = connect(self.address)
        _RayRun(ray, self, tasks, cloudpickle.dumps(make_worker), on_result).run()


_IMPORT_ERROR = re.compile(r"^((?:ModuleNotFoundError|ImportError): .*)$", re.MULTILINE)
_ON_NODE = re.compile(r" \[on node (.*)\]$")
_IP = re.compile(r"\bip=([^,)\s]+)")
_ANSI = re.compile(r"\x1b\[[0-9;]*m")


def _start_error(exc: Exception) -> Exception:
    """The error for an actor whose creation failed: a ``RuntimeError`` naming the node when
    the worker could not import something, else a :class:`TaskError` with the actor's traceback."""
    text = _ANSI.sub("", str(exc))
    found = _IMPORT_ERROR.findall(text)
    if not found:
        return TaskError(None, text)
    message = found[-1]
    on_node = _ON_NODE.search(message)
    if on_node:
        node, message = on_node.group(1), message[: on_node.start()]
    else:  # the actor's class itself could not be loaded: Ray names the node's address
        ip = _IP.search(text)
        node = f"at {ip.group(1)}" if ip else "(unknown)"
    return RuntimeError(
        f"a Ray worker could not start on node {node}: {message.strip()}; every node needs "
        "sb3_egonav (the same version as here) and its dependencies installed"
    )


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

    def _close_workers(self, timeout_s: float = 30.0) -> None:
        """After a complete run, let every worker close (its envs), as the local backends do."""
        refs = [actor.close.remote() for actor in self.actors]
        self.ray.wait(refs, num_returns=len(refs), timeout=timeout_s)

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
                    if getattr(exc, "actor_init_failed", False):  # it would fail again: no retry
                        raise _start_error(exc) from None
                    actor = self._lost(actor, i, exc)
                else:
                    self.on_result(self.tasks[i], result)
                self._submit(actor)
            self._close_workers()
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
