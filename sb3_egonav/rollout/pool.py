"""The worker pool of the rollout engine: tasks, workers and the backends that run them.

A run is a list of :class:`Task` objects (a key, a seed, a payload) and a *worker factory*: a
picklable callable that builds one worker (its env, its agent: everything that is costly to
make) and is called once in every worker. A worker is a callable ``worker(task) -> result``
(with an optional ``close()``); it plays the task's episodes and returns what the client keeps.
A :class:`Backend` runs the tasks and hands each result to ``on_result(task, result)`` in the
calling process as soon as it arrives, in the order they finish: clients key the results by
``task.key``, never by arrival. Backends:

* :class:`InProcessBackend`: one worker in this process, tasks in order. A task's exception
  passes through unchanged (with a note naming the task).
* :class:`LocalProcessBackend`: ``n_workers`` spawned processes pulling the next task from a
  queue whenever they are free (so they stay equally busy however long the tasks are), each
  result sent to this process as soon as it is made. A task that raises is reported as a
  :class:`TaskError` carrying the worker's traceback. Ctrl-C is left to this process: it sets a
  shared stop event, after which no worker starts or sends another task, hands on the results
  already sent, ends the workers at once and re-raises the ``KeyboardInterrupt``. With
  ``max_tasks_per_worker``, a worker process ends after that many tasks and a fresh one takes
  its place (every task then starts in a fresh process, as behaviour cloning's chunks need).

Other backends plug in at the same seam, ``run(tasks, make_worker, on_result)``: the Ray backend
(``sb3_egonav.rollout.ray_backend``, one actor per worker, made by the same factory); a
batched backend stepping several tasks' envs together in one process is not built.
"""

from __future__ import annotations

import contextlib
import math
import multiprocessing as mp
import pickle
import queue
import signal
import sys
import threading
import traceback
from collections.abc import Callable, Hashable, Iterator, Sequence
from dataclasses import dataclass
from typing import Any, Protocol

from threadpoolctl import threadpool_limits

from sb3_egonav.rollout.seeding import derive_seed

__all__ = [
    "Backend",
    "InProcessBackend",
    "LocalProcessBackend",
    "Task",
    "TaskError",
    "backend_for",
    "run_tasks",
    "sigint_deferred",
]


@dataclass(frozen=True)
class Task:
    """One unit of work: its result depends on nothing but these fields (and the worker
    factory), never on the worker that runs it or the order of the tasks.

    Attributes:
        key: the task's identity in its run (hashable; a tuple of non-negative integers when
            the seed is derived from it).
        seed: the task's seed: :func:`~sb3_egonav.rollout.seeding.derive_seed` of the run's
            seed and ``key`` (:meth:`derived`), or given by the client (legacy seeds).
        payload: whatever else the worker needs (picklable for process backends).
    """

    key: Hashable
    seed: int | None = None
    payload: Any = None

    @classmethod
    def derived(cls, run_seed: int, key: tuple[int, ...], payload: Any = None) -> Task:
        """The task ``key`` of a run seeded ``run_seed``, its seed by the one rule."""
        return cls(tuple(key), derive_seed(run_seed, key), payload)


class Worker(Protocol):
    """Plays tasks (one at a time) and returns their results."""

    def __call__(self, task: Task) -> Any:
        """The result of ``task``."""


WorkerFactory = Callable[[], Worker]
ResultHandler = Callable[[Task, Any], None]


class TaskError(RuntimeError):
    """A task raised in a worker process; the message holds the worker's traceback.

    Attributes:
        key: the failed task's key (``None``: the worker failed outside a task).
        traceback: the worker's formatted traceback.
    """

    def __init__(self, key: Hashable | None, tb: str) -> None:
        self.key = key
        self.traceback = tb
        where = "a worker process" if key is None else f"task {key!r}"
        super().__init__(f"{where} failed:\n{tb}")


class Backend(Protocol):
    """Runs tasks with workers made by a factory."""

    def run(self, tasks: Sequence[Task], make_worker: WorkerFactory, on_result: ResultHandler) -> None:
        """Run every task and hand each result to ``on_result`` (in this process) as it arrives."""


def _close(worker: Any) -> None:
    close = getattr(worker, "close", None)
    if callable(close):
        close()


@contextlib.contextmanager
def _torch_threads_kept() -> Iterator[None]:
    """Torch's thread count of the calling process back as it was once the block ends: a worker
    factory sets its worker's own (one thread, as in a worker process), which must not outlast an
    in-process run (the caller's later torch work would run on that one thread)."""
    before = sys.modules["torch"].get_num_threads() if "torch" in sys.modules else None
    try:
        yield
    finally:
        if before is not None and sys.modules["torch"].get_num_threads() != before:
            sys.modules["torch"].set_num_threads(before)


class InProcessBackend:
    """Runs the tasks in order with one worker in the calling process."""

    def run(self, tasks: Sequence[Task], make_worker: WorkerFactory, on_result: ResultHandler) -> None:
        """See :class:`Backend`. A task's exception passes through (a note names the task)."""
        if not tasks:
            return
        with _torch_threads_kept():
            self._run(tasks, make_worker, on_result)

    @staticmethod
    def _run(tasks: Sequence[Task], make_worker: WorkerFactory, on_result: ResultHandler) -> None:
        worker = make_worker()
        try:
            with threadpool_limits(limits=1, user_api="blas"):  # see _one_thread_per_process
                for task in tasks:
                    try:
                        result = worker(task)
                    except Exception as exc:
                        exc.add_note(f"(in rollout task {task.key!r})")
                        raise
                    on_result(task, result)
        finally:
            _close(worker)


def _one_thread_per_process() -> None:
    """Every native thread pool of a worker process at one thread: torch's (once imported) and
    the BLAS and OpenMP pools loaded so far. The workers share the cores, and a numpy BLAS pool
    left spinning beside torch's OpenMP pool in one process slows both by an order of magnitude
    (the classic agent with a learned odometer ran 30x slower)."""
    if "torch" in sys.modules:
        sys.modules["torch"].set_num_threads(1)
    threadpool_limits(limits=1)


@contextlib.contextmanager
def _sigint_handler(handler: Any) -> Iterator[Any]:
    """SIGINT handled by ``handler`` inside the block, the previous handler restored after; yields
    that previous handler, or ``None`` where nothing was swapped (not the main thread, or a
    handler installed outside Python, which cannot be put back)."""
    if threading.current_thread() is not threading.main_thread() or signal.getsignal(signal.SIGINT) is None:
        yield None
        return
    previous = signal.signal(signal.SIGINT, handler)
    try:
        yield previous
    finally:
        signal.signal(signal.SIGINT, previous)


def _children_ignore_sigint() -> contextlib.AbstractContextManager[Any]:
    """Processes started inside the block inherit an ignored SIGINT (Ctrl-C reaches the whole
    process group; the parent alone handles it). The parent's own handler is restored after."""
    return _sigint_handler(signal.SIG_IGN)


@contextlib.contextmanager
def sigint_deferred() -> Iterator[None]:
    """A SIGINT that arrives while the block runs is handed to the previous handler once the
    block is done (``KeyboardInterrupt`` by default), not in the middle of it, so that a step
    such as writing a result and counting it is not cut in two. Python runs signal handlers in
    the main thread whichever thread the signal reached, so a swapped handler defers it where a
    thread's signal mask would not."""
    received: list[int] = []
    try:
        with _sigint_handler(lambda signum, frame: received.append(signum)) as previous:
            yield
    finally:
        if received and callable(previous):
            previous(signal.SIGINT, None)
        elif received and previous == signal.SIG_DFL:
            signal.raise_signal(signal.SIGINT)


def _worker_main(make_worker: WorkerFactory, tasks: Any, out: Any, stop: Any, max_tasks: int | None) -> None:
    """A worker process: build the worker, then play the tasks taken from ``tasks`` (until a
    ``None``, or ``max_tasks`` of them) and send each result (pickled) to ``out`` at once. After
    ``stop`` is set it starts and sends nothing more; a worker whose parent has gone stops at
    its next task."""
    index = None
    try:
        signal.signal(signal.SIGINT, signal.SIG_IGN)
        _one_thread_per_process()
        parent = mp.parent_process()
        worker = make_worker()
        _one_thread_per_process()  # again for what building the worker loaded (an odometer: torch)
        try:
            played = 0
            while (max_tasks is None or played < max_tasks) and (item := tasks.get()) is not None:
                if stop.is_set() or (parent is not None and not parent.is_alive()):
                    return
                index, task = item
                payload = pickle.dumps(worker(task), protocol=pickle.HIGHEST_PROTOCOL)
                if stop.is_set():
                    return
                out.put(("result", index, payload))
                index, played = None, played + 1
        finally:
            _close(worker)
        out.put(("done", None, None))
    except BaseException:  # noqa: BLE001 - forwarded to the parent, which raises
        out.put(("error", index, traceback.format_exc()))


class LocalProcessBackend:
    """Runs the tasks in ``n_workers`` spawned processes on this machine (see the module
    docstring). Scripts that use it need the usual ``if __name__ == "__main__":`` guard.

    Args:
        n_workers: processes at a time (at most one per task).
        max_tasks_per_worker: a process ends after this many tasks and a fresh one takes its
            place (``None``: each process plays tasks until there are none left).
        poll_s: how often a silent run checks that its workers are alive.
    """

    def __init__(self, n_workers: int, max_tasks_per_worker: int | None = None, poll_s: float = 5.0) -> None:
        if int(n_workers) < 1:
            raise ValueError(f"n_workers must be >= 1, got {n_workers}")
        if max_tasks_per_worker is not None and int(max_tasks_per_worker) < 1:
            raise ValueError(f"max_tasks_per_worker must be >= 1 or None, got {max_tasks_per_worker}")
        self.n_workers = int(n_workers)
        self.max_tasks = None if max_tasks_per_worker is None else int(max_tasks_per_worker)
        self.poll_s = float(poll_s)

    def run(self, tasks: Sequence[Task], make_worker: WorkerFactory, on_result: ResultHandler) -> None:
        """See :class:`Backend`.

        Raises:
            TypeError: the worker factory or a task cannot be pickled.
            TaskError: a task (or a worker's start) raised; its traceback is in the message.
            RuntimeError: a worker process died.
            KeyboardInterrupt: Ctrl-C, after the results already sent were handed on.
        """
        if not tasks:
            return
        try:
            pickle.dumps((make_worker, list(tasks)))
        except Exception as exc:  # noqa: BLE001 - any pickling failure has the same remedy
            raise TypeError(f"the worker factory or its tasks cannot be sent to worker processes ({exc})") from exc
        _ProcessRun(self, list(tasks), make_worker, on_result).run()


class _ProcessRun:
    """One run of :class:`LocalProcessBackend`: its queues, processes and bookkeeping."""

    def __init__(self, backend: LocalProcessBackend, tasks: list[Task], make_worker: WorkerFactory,
                 on_result: ResultHandler) -> None:
        self.tasks, self.make_worker, self.on_result = tasks, make_worker, on_result
        self.max_tasks, self.poll_s = backend.max_tasks, backend.poll_s
        at_once = min(backend.n_workers, len(tasks))
        # each process plays at most max_tasks tasks (then a fresh one starts); else one per worker
        self.n_processes = at_once if self.max_tasks is None else math.ceil(len(tasks) / self.max_tasks)
        self.n_alive = min(at_once, self.n_processes)
        self.ctx = mp.get_context("spawn")
        self.out, self.queue, self.stop = self.ctx.Queue(), self.ctx.Queue(), self.ctx.Event()
        self.procs: list[Any] = []
        self.received = 0

    def _start(self, n: int) -> None:
        new = [self.ctx.Process(target=_worker_main, daemon=True,
                                args=(self.make_worker, self.queue, self.out, self.stop, self.max_tasks))
               for _ in range(n)]
        with _children_ignore_sigint():
            for p in new:
                p.start()
        self.procs += new

    def _handle(self, kind: str, index: int | None, payload: Any) -> None:
        if kind == "result":
            self.on_result(self.tasks[index], pickle.loads(payload))
            self.received += 1
        elif kind == "error":
            raise TaskError(None if index is None else self.tasks[index].key, payload)

    def run(self) -> None:
        for i, task in enumerate(self.tasks):
            self.queue.put((i, task))
        for _ in range(self.n_processes):
            self.queue.put(None)
        self._start(self.n_alive)
        finished, completed = 0, False
        try:
            while finished < self.n_processes:
                try:
                    kind, index, payload = self.out.get(timeout=self.poll_s)
                except queue.Empty:
                    dead = [p for p in self.procs if not p.is_alive() and p.exitcode not in (0, None)]
                    if dead:
                        raise RuntimeError(f"a rollout worker died with exit code {dead[0].exitcode}") from None
                    continue
                self._handle(kind, index, payload)
                if kind == "done":
                    finished += 1
                    if len(self.procs) < self.n_processes:  # a fresh process takes its place
                        self._start(1)
            completed = True
        except KeyboardInterrupt:
            self.stop.set()  # nothing new is started or sent: the drain below ends
            self._drain()
            raise
        finally:
            self.stop.set()
            self._shutdown(completed)
        if self.received != len(self.tasks):
            raise RuntimeError(f"the workers returned {self.received} of {len(self.tasks)} results")

    def _drain(self) -> None:
        """Hand on the results that were sent before the interrupt."""
        while True:
            try:
                kind, index, payload = self.out.get(timeout=0.05)
            except (queue.Empty, OSError, EOFError, ValueError):
                return
            if kind == "result":
                self.on_result(self.tasks[index], pickle.loads(payload))

    def _shutdown(self, completed: bool) -> None:
        for p in self.procs:
            if completed:
                p.join(timeout=10.0)
            if p.is_alive():
                p.terminate()
                p.join()


def backend_for(n_workers: int, **kwargs: Any) -> Backend:
    """:class:`InProcessBackend` for ``n_workers <= 1``, else :class:`LocalProcessBackend`."""
    return InProcessBackend() if int(n_workers) <= 1 else LocalProcessBackend(int(n_workers), **kwargs)


def run_tasks(
    tasks: Sequence[Task],
    make_worker: WorkerFactory,
    backend: Backend | None = None,
    on_result: ResultHandler | None = None,
) -> list[Any]:
    """Run ``tasks`` on ``backend`` (default in-process) and return their results in task order.

    ``on_result(task, result)``, if given, sees each result as it arrives (also the ones handed
    on after a Ctrl-C, before the ``KeyboardInterrupt`` propagates).

    Raises:
        ValueError: two tasks share a key.
    """
    keys = [t.key for t in tasks]
    if len(set(keys)) != len(keys):
        raise ValueError("the tasks of a run need distinct keys")
    results: dict[Hashable, Any] = {}

    def keep(task: Task, result: Any) -> None:
        results[task.key] = result
        if on_result is not None:
            on_result(task, result)

    (backend or InProcessBackend()).run(tasks, make_worker, keep)
    return [results[k] for k in keys]
