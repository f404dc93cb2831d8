"""The rollout engine's worker pool: backends give the same results, whatever the worker count
and the task order; failures carry their traceback; a stop keeps what had finished."""

from __future__ import annotations

import functools
import multiprocessing as mp
import signal

import pytest

from sb3_egonav.rollout.pool import (
    InProcessBackend,
    LocalProcessBackend,
    Task,
    TaskError,
    backend_for,
    run_tasks,
)
from tests.rollout.workers import (
    Draws,
    ExpertEpisodes,
    OneTorchThread,
    ThreadPools,
    WhoAmI,
    reference_draws,
)

SEED = 11
KEYS = [(i, j) for i in range(4) for j in range(2)]


def _tasks(keys=KEYS) -> list[Task]:
    return [Task.derived(SEED, key, payload=f"p{key}") for key in keys]


def _by_key(tasks, backend, factory=Draws) -> dict:
    seen: dict = {}
    results = run_tasks(tasks, factory, backend, on_result=lambda t, r: seen.setdefault(t.key, r))
    assert [seen[t.key] for t in tasks] == results  # streamed results are the returned ones
    return dict(zip([t.key for t in tasks], results))


def test_results_depend_only_on_the_tasks() -> None:
    """In-process, one process and three processes, tasks in order and reversed: each task's
    result is the reference computed without the engine."""
    want = {key: {"draws": reference_draws(SEED, key), "payload": f"p{key}"} for key in KEYS}
    assert _by_key(_tasks(), InProcessBackend()) == want
    assert _by_key(_tasks(KEYS[::-1]), InProcessBackend()) == want
    assert _by_key(_tasks(KEYS[::-1]), LocalProcessBackend(1)) == want
    assert _by_key(_tasks(), LocalProcessBackend(3)) == want


def test_real_episodes_are_the_same_on_every_backend() -> None:
    """Expert episodes with exploration and actuation noise in a real env: the same records in
    this process and in two worker processes that take the tasks in another order."""
    tasks = [Task.derived(7, (i,)) for i in range(4)]
    here = _by_key(tasks, InProcessBackend(), ExpertEpisodes)
    there = _by_key(tasks[::-1], LocalProcessBackend(2), ExpertEpisodes)
    assert here == there
    assert len({tuple(r["actions"]) for r in here.values()}) == 4


def test_workers_run_every_thread_pool_on_one_thread() -> None:
    """Worker processes share the cores: torch (imported while the worker is built, after the
    process started) and numpy's BLAS run on one thread there; in this process the BLAS pools
    are held to one thread while the tasks run, then given back."""
    import numpy  # noqa: F401  (its BLAS pool loaded)
    from threadpoolctl import threadpool_info

    tasks = [Task((i,)) for i in range(2)]
    for result in run_tasks(tasks, ThreadPools, LocalProcessBackend(2)):
        assert result == {"torch": 1, "blas": [1]}
    before = sorted({p["num_threads"] for p in threadpool_info() if p["user_api"] == "blas"})
    assert [r["blas"] for r in run_tasks(tasks, ThreadPools, InProcessBackend())] == [[1], [1]]
    assert sorted({p["num_threads"] for p in threadpool_info() if p["user_api"] == "blas"}) == before


def test_an_in_process_worker_leaves_the_callers_torch_threads() -> None:
    """A worker built in this process runs with its own thread count, and the caller's comes back
    after the run (a PPO after an in-process collection would otherwise run on one thread)."""
    import torch

    original = torch.get_num_threads()
    try:
        torch.set_num_threads(3)
        assert run_tasks([Task((0,)), Task((1,))], OneTorchThread, InProcessBackend()) == [1, 1]
        assert torch.get_num_threads() == 3
    finally:
        torch.set_num_threads(original)


def test_max_tasks_per_worker_starts_fresh_processes() -> None:
    tasks = [Task((i,)) for i in range(5)]
    fresh = run_tasks(tasks, WhoAmI, LocalProcessBackend(2, max_tasks_per_worker=1))
    assert [calls for _pid, calls in fresh] == [1] * 5
    assert len({pid for pid, _calls in fresh}) == 5
    reused = run_tasks(tasks, WhoAmI, LocalProcessBackend(2))
    assert len({pid for pid, _calls in reused}) <= 2
    assert sorted(calls for _pid, calls in reused)[-1] >= 3  # a worker played several tasks
    assert not mp.active_children()


def test_a_failing_task_is_reported_with_its_traceback() -> None:
    factory = functools.partial(Draws, fail_on=(2, 1))
    with pytest.raises(ValueError, match=r"task \(2, 1\) is the one that fails") as info:
        run_tasks(_tasks(), factory, InProcessBackend())
    assert any("(2, 1)" in note for note in info.value.__notes__)
    with pytest.raises(TaskError) as info:
        run_tasks(_tasks(), factory, LocalProcessBackend(2))
    err = info.value
    assert err.key == (2, 1) and isinstance(err, RuntimeError)
    assert "Traceback" in err.traceback and "in __call__" in err.traceback
    assert "ValueError: task (2, 1) is the one that fails" in str(err)
    with pytest.raises(TaskError, match="OSError: this worker cannot start") as info:
        run_tasks(_tasks(), functools.partial(Draws, fail_at_start=True), LocalProcessBackend(2))
    assert info.value.key is None
    assert not mp.active_children()


def test_ctrl_c_stops_the_workers_and_keeps_what_was_sent() -> None:
    """A real SIGINT in this process after the first result: the workers start nothing more,
    the results sent before it are handed on, the interrupt propagates, no worker is left."""
    tasks = [Task.derived(SEED, (i,)) for i in range(40)]
    kept: dict = {}

    def on_result(task: Task, result) -> None:
        kept[task.key] = result
        if len(kept) == 1:
            signal.raise_signal(signal.SIGINT)

    with pytest.raises(KeyboardInterrupt):
        LocalProcessBackend(2).run(tasks, functools.partial(Draws, sleep_s=0.1), on_result)
    assert not mp.active_children()
    assert 1 <= len(kept) <= 5, len(kept)  # the workers stopped at once
    for key, result in kept.items():
        assert result["draws"] == reference_draws(SEED, key)


def test_an_interrupt_in_process_keeps_the_finished_tasks() -> None:
    class Interrupting(Draws):
        def __call__(self, task):
            if task.key == (3,):
                raise KeyboardInterrupt
            return super().__call__(task)

    kept = []
    with pytest.raises(KeyboardInterrupt):
        InProcessBackend().run([Task.derived(SEED, (i,)) for i in range(6)], Interrupting,
                               lambda t, r: kept.append(t.key))
    assert kept == [(0,), (1,), (2,)]


def test_arguments() -> None:
    with pytest.raises(ValueError, match="distinct keys"):
        run_tasks([Task((1,)), Task((1,))], Draws)
    with pytest.raises(TypeError, match="cannot be sent to worker processes"):
        run_tasks(_tasks(), lambda: Draws(), LocalProcessBackend(2))
    with pytest.raises(ValueError, match="n_workers"):
        LocalProcessBackend(0)
    with pytest.raises(ValueError, match="max_tasks_per_worker"):
        LocalProcessBackend(2, max_tasks_per_worker=0)
    assert isinstance(backend_for(1), InProcessBackend) and isinstance(backend_for(0), InProcessBackend)
    assert backend_for(3).n_workers == 3
    assert run_tasks([], Draws, LocalProcessBackend(2)) == []
    assert Task.derived(SEED, (1, 2)).seed == Task.derived(SEED, [1, 2]).seed
