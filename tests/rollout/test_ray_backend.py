"""The Ray backend: the same results as the local backends, and nothing lost or counted twice when
an actor dies (a local Ray instance on 127.0.0.1, started and shut down here)."""

from __future__ import annotations

import functools
import socket
import sys
import textwrap

import pytest

from sb3_egonav.envs.ray_vec_env import ray_available
from sb3_egonav.rollout.pool import InProcessBackend, Task, TaskError, run_tasks
from tests.rollout.workers import CannotImport, DiesOnce, Draws, ExpertEpisodes, reference_draws

pytestmark = pytest.mark.skipif(not ray_available(), reason='the Ray backend is an optional extra: pip install -e ".[ray]"')


@pytest.fixture(scope="module", autouse=True)
def _with_ray(local_ray):
    """Every test of this module runs with the local Ray instance."""
    return local_ray


def _ray(n: int, **kw):
    from sb3_egonav.rollout.ray_backend import RayBackend

    return RayBackend(n, **kw)


def test_results_match_the_reference_in_any_order() -> None:
    tasks = [Task.derived(7, (i,), payload=i) for i in range(12)]
    out = run_tasks(tasks, Draws, _ray(2))
    assert [r["draws"] for r in out] == [reference_draws(7, (i,)) for i in range(12)]
    assert [r["payload"] for r in out] == list(range(12))


def test_real_episodes_are_the_same_as_in_process() -> None:
    tasks = [Task.derived(3, (i,)) for i in range(4)]
    assert run_tasks(tasks, ExpertEpisodes, _ray(2)) == run_tasks(tasks, ExpertEpisodes, InProcessBackend())


def test_a_dead_actor_s_task_runs_again_and_nothing_is_counted_twice(tmp_path) -> None:
    tasks = [Task.derived(1, (i,)) for i in range(10)]
    seen: list = []
    backend = _ray(2)
    backend.run(tasks, functools.partial(DiesOnce, (4,), str(tmp_path / "died")),
                lambda task, result: seen.append((task.key, result["draws"])))
    assert (tmp_path / "died").exists() and backend.restarts == 1
    assert sorted(k for k, _ in seen) == [t.key for t in tasks]  # each exactly once
    assert dict(seen) == {(i,): reference_draws(1, (i,)) for i in range(10)}


def test_a_failing_task_is_a_task_error() -> None:
    with pytest.raises(TaskError, match="the one that fails") as info:
        run_tasks([Task.derived(0, (i,)) for i in range(3)], functools.partial(Draws, (1,)), _ray(2))
    assert info.value.key == (1,)
    with pytest.raises(ValueError, match="n_workers must be >= 1"):
        _ray(0)


def test_a_worker_that_cannot_import_names_its_node() -> None:
    tasks = [Task.derived(0, (i,)) for i in range(3)]
    with pytest.raises(RuntimeError, match="could not start on node") as info:
        run_tasks(tasks, CannotImport, _ray(2))
    message = str(info.value)
    assert socket.gethostname() in message and "Ray node id" in message
    assert "ModuleNotFoundError: No module named 'sb3_egonav'" in message
    assert "Traceback" not in message


def test_an_actor_whose_class_cannot_be_loaded_names_its_node(tmp_path, monkeypatch) -> None:
    # an actor class from a module only this process can import: the actors cannot load it
    (tmp_path / "driver_only_module.py").write_text(textwrap.dedent("""
        from sb3_egonav.rollout.ray_backend import _Actor

        class DriverOnlyActor(_Actor):
            pass
    """))
    monkeypatch.syspath_prepend(str(tmp_path))
    import driver_only_module

    from sb3_egonav.rollout import ray_backend

    monkeypatch.setattr(ray_backend, "_Actor", driver_only_module.DriverOnlyActor)
    try:
        with pytest.raises(RuntimeError, match=r"could not start on node at \S+: ModuleNotFoundError: "
                           r"No module named 'driver_only_module'"):
            run_tasks([Task.derived(0, (0,))], Draws, _ray(1))
    finally:
        sys.modules.pop("driver_only_module", None)


def test_a_worker_that_fails_to_start_is_a_task_error_without_retries() -> None:
    backend = _ray(1)
    with pytest.raises(TaskError, match="this worker cannot start") as info:
        run_tasks([Task.derived(0, (0,))], functools.partial(Draws, fail_at_start=True), backend)
    assert info.value.key is None and backend.restarts == 0
