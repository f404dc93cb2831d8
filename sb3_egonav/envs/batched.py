"""A batched vector env: several envs per worker process, observations in shared memory.

:class:`BatchedVecEnv` is an SB3 ``VecEnv`` that runs ``n_envs`` environments in ``workers``
processes, ``n_envs // workers`` consecutive envs in each (env ``i`` lives in worker
``i // envs_per_worker``). A vector step sends one pipe message to each worker (its slice of the
actions) and gets one back (rewards, dones, infos); the workers write the observations straight
into shared-memory arrays (one per observation key, ``(n_envs, *shape)``), so no observation is
pickled except the ``terminal_observation`` of an episode that ended. The semantics are SB3's
(``DummyVecEnv`` / ``SubprocVecEnv``): a finished env is reset at once and its last observation
is kept in ``info["terminal_observation"]``, ``info["TimeLimit.truncated"]`` is set, seeds and
options given with :meth:`seed` / :meth:`set_options` are used at the next :meth:`reset`, and
``env_method`` / ``get_attr`` / ``set_attr`` / ``env_is_wrapped`` reach env ``i`` wherever it runs.
An exception raised by an env inside a worker is raised again in the main process (the worker
stays alive), so ``has_attr`` and ``swap_odometer`` work on it as on ``SubprocVecEnv``.

It takes the same ``env_fns`` list as ``SubprocVecEnv``, so SB3's ``make_vec_env(...,
vec_env_cls=BatchedVecEnv)`` and rl-baselines3-zoo (:func:`install_zoo_hook`) can build it;
:func:`sb3_egonav.make_vec_env` builds it with ``vec_env_cls="batched"`` and seeds env ``i``
exactly as its other backends do.

Command line for the zoo: ``sb3-egonav zoo-train --workers 2 <rl_zoo3.train args>`` runs
``rl_zoo3.train`` with every vector env of the run built as a :class:`BatchedVecEnv`
(:func:`install_zoo_hook`).
"""

from __future__ import annotations

import multiprocessing as mp
import os
import sys
import time
import traceback
import warnings
import weakref
from collections.abc import Callable, Sequence
from multiprocessing import shared_memory
from typing import Any

import cloudpickle
import gymnasium as gym
import numpy as np
from stable_baselines3.common.vec_env.base_vec_env import (
    VecEnv,
    VecEnvIndices,
    VecEnvObs,
    VecEnvStepReturn,
)
from stable_baselines3.common.vec_env.util import dict_to_obs, obs_space_info

__all__ = ["BatchedVecEnv", "default_workers", "usable_cores", "check_workers", "install_zoo_hook"]

_CLOSE_TIMEOUT_S = 10.0


def usable_cores() -> int:
    """The CPU cores this process may run on."""
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:  # not on Linux
        return os.cpu_count() or 1


def default_workers(n_envs: int, cores: int | None = None) -> int:
    """The most worker processes (at most ``cores``, default: the usable cores) dividing ``n_envs``."""
    cores = usable_cores() if cores is None else int(cores)
    return max(w for w in range(1, max(1, min(n_envs, cores)) + 1) if n_envs % w == 0)


def check_workers(n_envs: int, workers: int | None) -> int:
    """The worker count to use for ``n_envs`` envs (``None``: :func:`default_workers`).

    Raises:
        ValueError: ``n_envs`` < 1, ``workers`` < 1, more workers than envs, or ``n_envs`` not
            divisible by ``workers``.
    """
    if int(n_envs) < 1:
        raise ValueError(f"n_envs must be >= 1, got {n_envs}")
    if workers is None:
        return default_workers(int(n_envs))
    if int(workers) != workers or int(workers) < 1:
        raise ValueError(f"workers must be an integer >= 1, got {workers!r}")
    workers = int(workers)
    if workers > n_envs:
        raise ValueError(f"more workers ({workers}) than envs ({n_envs}): use at most {n_envs} workers")
    if n_envs % workers:
        divisors = [w for w in range(1, n_envs + 1) if n_envs % w == 0]
        raise ValueError(
            f"n_envs ({n_envs}) is not divisible by workers ({workers}); every worker runs the same "
            f"number of envs, so choose workers among {divisors}"
        )
    return workers


def _send_error(conn: Any, exc: BaseException) -> None:
    """Send an exception (with the worker's traceback as a note) back to the main process."""
    tb = "".join(traceback.format_exception(exc))
    try:
        payload = cloudpickle.dumps(exc)
    except Exception:  # an exception that cannot be pickled: its text survives
        payload = cloudpickle.dumps(RuntimeError(f"{type(exc).__name__}: {exc}"))
    conn.send(("err", (payload, tb)))


def _has_wrapper_attr(env: gym.Env, name: str) -> bool:
    try:
        env.get_wrapper_attr(name)
    except AttributeError:
        return False
    return True


def _exit_with_parent(period_s: float = 1.0) -> None:
    """Exit this worker when its parent is gone, even while it is busy (building envs, stepping):
    a killed main process must not leave workers behind."""
    import threading

    parent = os.getppid()

    def watch() -> None:
        while True:
            time.sleep(period_s)
            if os.getppid() != parent:
                os._exit(1)

    threading.Thread(target=watch, daemon=True, name="parent-watch").start()


class _WorkerEnvs:
    """A worker's envs and their shared-memory observation views; one method per command."""

    def __init__(self, envs: list[gym.Env]) -> None:
        self.envs = envs
        self.shms: list[shared_memory.SharedMemory] = []
        self.views: dict[Any, np.ndarray] = {}

    def _write(self, j: int, obs: Any) -> None:
        for key, view in self.views.items():
            view[j] = obs if key is None else obs[key]

    def step(self, actions: Any) -> Any:
        rews = np.zeros(len(self.envs), dtype=np.float32)
        dones = np.zeros(len(self.envs), dtype=bool)
        infos, reset_infos = [], {}
        for j, env in enumerate(self.envs):
            obs, rew, terminated, truncated, info = env.step(actions[j])
            done = terminated or truncated
            info["TimeLimit.truncated"] = truncated and not terminated
            if done:
                info["terminal_observation"] = obs
                obs, reset_infos[j] = env.reset()
            self._write(j, obs)
            rews[j], dones[j] = rew, done
            infos.append(info)
        return rews, dones, infos, reset_infos

    def reset(self, data: Any) -> list[dict[str, Any]]:
        result = []
        for j, (env, seed, options) in enumerate(zip(self.envs, *data)):
            obs, info = env.reset(seed=seed, **({"options": options} if options else {}))
            self._write(j, obs)
            result.append(info)
        return result

    def env_method(self, data: Any) -> list[Any]:
        name, args, kwargs, local = data
        return [self.envs[j].get_wrapper_attr(name)(*args, **kwargs) for j in local]

    def get_attr(self, data: Any) -> list[Any]:
        return [self.envs[j].get_wrapper_attr(data[0]) for j in data[1]]

    def has_attr(self, data: Any) -> list[bool]:
        return [_has_wrapper_attr(self.envs[j], data[0]) for j in data[1]]

    def set_attr(self, data: Any) -> None:
        for j in data[2]:
            setattr(self.envs[j], data[0], data[1])

    def is_wrapped(self, data: Any) -> list[bool]:
        from stable_baselines3.common.env_util import is_wrapped

        return [is_wrapped(self.envs[j], data[0]) for j in data[1]]

    def render(self, data: Any) -> list[Any]:
        return [env.render() for env in self.envs]

    def attach(self, data: Any) -> None:
        layout, first = data
        for key, (name, shape, dtype) in layout.items():
            shm = shared_memory.SharedMemory(name=name)
            self.shms.append(shm)
            full = np.ndarray(shape, dtype=dtype, buffer=shm.buf)
            self.views[key] = full[first : first + len(self.envs)]

    COMMANDS = ("step", "reset", "env_method", "get_attr", "has_attr", "set_attr", "is_wrapped", "render", "attach")

    def run(self, cmd: str, data: Any) -> Any:
        """The result of one command."""
        if cmd not in self.COMMANDS:
            raise NotImplementedError(f"unknown worker command {cmd!r}")
        return getattr(self, cmd)(data)

    def close(self) -> None:
        for env in self.envs:
            try:
                env.close()
            except Exception:  # noqa: BLE001 - closing anyway
                pass
        self.views.clear()
        for shm in self.shms:
            shm.close()


def _worker(conn: Any, parent_conn: Any, payloads: list[bytes], torch_threads: int | None) -> None:
    """Worker process: builds its envs, then answers one command per message until ``close``."""
    from stable_baselines3.common.vec_env.patch_gym import _patch_env

    _exit_with_parent()
    parent_conn.close()
    envs: list[gym.Env] = []
    try:
        for payload in payloads:
            envs.append(_patch_env(cloudpickle.loads(payload)()))
        if torch_threads is not None and "torch" in sys.modules:  # an odometer's network
            sys.modules["torch"].set_num_threads(int(torch_threads))
        conn.send(("ok", (envs[0].observation_space, envs[0].action_space)))
    except BaseException as exc:  # noqa: BLE001 - reported to the main process
        _send_error(conn, exc)
        for env in envs:  # those built before the failure
            env.close()
        conn.close()
        return
    worker = _WorkerEnvs(envs)
    try:
        while True:
            cmd, data = conn.recv()
            if cmd == "close":
                break
            try:
                conn.send(("ok", worker.run(cmd, data)))
            except Exception as exc:  # noqa: BLE001 - reported to the main process
                _send_error(conn, exc)
    except (EOFError, KeyboardInterrupt, BrokenPipeError):
        pass
    finally:
        worker.close()
        conn.close()


def _shutdown(conns: list[Any], processes: list[Any], shms: list[Any], buffers: dict[Any, np.ndarray]) -> None:
    """Stop the workers (close message, join, terminate the stragglers) and free the shared memory."""
    for conn in conns:
        try:
            conn.send(("close", None))
        except (OSError, ValueError):  # the worker is gone already
            pass
    deadline = time.monotonic() + _CLOSE_TIMEOUT_S
    for conn, proc in zip(conns, processes):
        while proc.is_alive() and time.monotonic() < deadline:
            try:  # drain an answer in flight, so the worker never blocks on a full pipe
                if conn.poll(0.05):
                    conn.recv()
            except (EOFError, OSError):
                proc.join(max(0.0, deadline - time.monotonic()))
                break
        if proc.is_alive():
            proc.terminate()
        proc.join(1.0)
        if proc.is_alive():
            proc.kill()
            proc.join()
        conn.close()
    buffers.clear()
    for shm in shms:
        try:
            shm.close()
        except BufferError:  # a view is still held somewhere: the mapping goes with it
            pass
        try:
            shm.unlink()
        except FileNotFoundError:
            pass
    shms.clear()


class BatchedVecEnv(VecEnv):
    """An SB3 ``VecEnv`` of ``len(env_fns)`` envs in ``workers`` processes, shared-memory observations.

    Args:
        env_fns: One callable per env returning it (as for ``SubprocVecEnv``); each is pickled
            on its own with cloudpickle, so envs never share an object (e.g. one odometer).
        workers: Worker processes (default: the most that divide ``n_envs`` without exceeding
            the usable cores); ``n_envs`` must be divisible by it.
        start_method: ``multiprocessing`` start method (default ``forkserver`` where available,
            else ``spawn``; both are safe with torch in the main process).
        torch_threads: Torch threads in each worker when its envs import torch (an odometer);
            ``None`` leaves torch's default.

    Raises:
        ValueError: No env, a bad worker count, or an env factory that cannot be pickled; all
            raised before any worker starts.
    """

    def __init__(
        self,
        env_fns: Sequence[Callable[[], gym.Env]],
        workers: int | None = None,
        start_method: str | None = None,
        torch_threads: int | None = 1,
    ) -> None:
        env_fns = list(env_fns)
        if not env_fns:
            raise ValueError("BatchedVecEnv needs at least one env factory")
        n_envs = len(env_fns)
        self.workers = check_workers(n_envs, workers)
        self.envs_per_worker = n_envs // self.workers
        payloads = []
        for i, fn in enumerate(env_fns):
            try:
                payloads.append(cloudpickle.dumps(fn))
            except Exception as exc:
                raise ValueError(
                    f"env factory {i} cannot be pickled for a worker process ({type(exc).__name__}: {exc}); "
                    "pass picklable arguments (e.g. an odometer as a checkpoint path or 'pretrained:<name>')"
                ) from exc
        if start_method is None:
            start_method = "forkserver" if "forkserver" in mp.get_all_start_methods() else "spawn"
        ctx = mp.get_context(start_method)
        self.closed = False
        self.waiting = False
        self._pending: set[int] = set()  # workers with a group step in flight
        self._stash: dict[int, tuple[bool, Any]] = {}  # their answers, received early
        self._conns: list[Any] = []
        self._processes: list[Any] = []
        self._shms: list[shared_memory.SharedMemory] = []
        self._buffers: dict[Any, np.ndarray] = {}
        self._finalizer = weakref.finalize(self, _shutdown, self._conns, self._processes, self._shms,
                                           self._buffers)
        k = self.envs_per_worker
        for w in range(self.workers):
            parent, child = ctx.Pipe()
            proc = ctx.Process(target=_worker, args=(child, parent, payloads[w * k : (w + 1) * k], torch_threads),
                               daemon=True, name=f"BatchedVecEnv-worker-{w}")
            proc.start()
            child.close()
            self._conns.append(parent)
            self._processes.append(proc)
        try:
            spaces_ = self._gather(range(self.workers))
            observation_space, action_space = spaces_[0]
            for w, (obs_space, act_space) in enumerate(spaces_):
                if obs_space != observation_space or act_space != action_space:
                    raise ValueError(f"the envs of worker {w} have other spaces than those of worker 0")
            self._allocate(observation_space, n_envs)
        except BaseException:
            self._finalizer()
            self.closed = True
            raise
        super().__init__(n_envs, observation_space, action_space)

    # --- plumbing -------------------------------------------------------------------------------

    def _allocate(self, observation_space: gym.Space, n_envs: int) -> None:
        keys, shapes, dtypes = obs_space_info(observation_space)
        layout = {}
        for key in keys:
            shape, dtype = (n_envs, *shapes[key]), np.dtype(dtypes[key])
            shm = shared_memory.SharedMemory(create=True, size=max(1, int(np.prod(shape)) * dtype.itemsize))
            self._shms.append(shm)
            self._buffers[key] = np.ndarray(shape, dtype=dtype, buffer=shm.buf)
            layout[key] = (shm.name, shape, dtype.str)
        for w, conn in enumerate(self._conns):
            conn.send(("attach", (layout, w * self.envs_per_worker)))
        self._gather(range(self.workers))

    def _recv(self, w: int) -> tuple[bool, Any]:
        try:
            status, payload = self._conns[w].recv()
        except (EOFError, OSError) as exc:
            code = self._processes[w].exitcode
            raise RuntimeError(f"BatchedVecEnv worker {w} died (exit code {code})") from exc
        if status == "ok":
            return True, payload
        data, tb = payload
        err = cloudpickle.loads(data)
        if hasattr(err, "add_note"):
            err.add_note(f"raised in BatchedVecEnv worker {w}:\n{tb}")
        return False, err

    def _gather(self, workers: Sequence[int] | range) -> list[Any]:
        """Receive one answer from each of ``workers``; raise the first error after all arrived."""
        results, error = [], None
        for w in workers:
            ok, payload = self._recv(w)
            if not ok and error is None:
                error = payload
            results.append(payload)
        if error is not None:
            raise error
        return results

    def _obs(self) -> VecEnvObs:
        return dict_to_obs(self.observation_space, {k: v.copy() for k, v in self._buffers.items()})

    def _split(self, indices: VecEnvIndices) -> tuple[list[int], dict[int, list[int]]]:
        """The env indices, and for each worker concerned the local indices it holds, in order."""
        flat = [int(i) for i in self._get_indices(indices)]
        per: dict[int, list[int]] = {}
        for i in flat:
            if not 0 <= i < self.num_envs:
                raise IndexError(f"env index {i} out of range for {self.num_envs} envs")
            per.setdefault(i // self.envs_per_worker, []).append(i % self.envs_per_worker)
        return flat, per

    def _per_env(self, cmd: str, make_data: Callable[[list[int]], Any], indices: VecEnvIndices) -> list[Any]:
        self._drain()
        flat, per = self._split(indices)
        for w, local in per.items():
            self._conns[w].send((cmd, make_data(local)))
        answers = dict(zip(per, self._gather(list(per))))
        cursor = dict.fromkeys(per, 0)
        out = []
        for i in flat:  # put the answers back in the order asked
            w = i // self.envs_per_worker
            out.append(answers[w][cursor[w]])
            cursor[w] += 1
        return out

    # --- the VecEnv interface ---------------------------------------------------------------------

    def reset(self) -> VecEnvObs:
        """Reset every env (with the seeds / options set since the last reset), as SB3's; a group
        step in flight is finished and dropped."""
        self._drain()
        self._stash.clear()
        self._pending.clear()
        k = self.envs_per_worker
        for w, conn in enumerate(self._conns):
            conn.send(("reset", (self._seeds[w * k : (w + 1) * k], self._options[w * k : (w + 1) * k])))
        infos = self._gather(range(self.workers))
        self.reset_infos = [info for chunk in infos for info in chunk]
        self._reset_seeds()
        self._reset_options()
        return self._obs()

    def step_async(self, actions: np.ndarray) -> None:
        """Send each worker its slice of ``actions``."""
        if self._pending or self._stash:
            raise RuntimeError("BatchedVecEnv.step_async while group steps are in flight: wait for them "
                               "(step_group_wait) first")
        k = self.envs_per_worker
        for w, conn in enumerate(self._conns):
            conn.send(("step", actions[w * k : (w + 1) * k]))
        self.waiting = True

    def step_wait(self) -> VecEnvStepReturn:
        """Wait for every worker; observations come from shared memory (copied)."""
        try:
            results = self._gather(range(self.workers))
        finally:
            self.waiting = False
        k = self.envs_per_worker
        rews = np.concatenate([r[0] for r in results])
        dones = np.concatenate([r[1] for r in results])
        infos = [info for r in results for info in r[2]]
        for w, r in enumerate(results):
            for j, reset_info in r[3].items():
                self.reset_infos[w * k + j] = reset_info
        return self._obs(), rews, dones, infos  # type: ignore[return-value]

    # --- group stepping: one worker's envs at a time -----------------------------------------------

    @property
    def step_groups(self) -> list[slice]:
        """The env slices that step together (one per worker), for :meth:`step_group_async`."""
        k = self.envs_per_worker
        return [slice(w * k, (w + 1) * k) for w in range(self.workers)]

    def step_group_async(self, group: int, actions: np.ndarray) -> None:
        """Start a step of group ``group``'s envs with their ``actions`` (the group's rows only),
        while other groups may be stepping or waiting: the caller can act for one group while
        another steps. Any other command (``get_attr``, ``env_method``, ...) first waits for the
        steps in flight and keeps their answers for :meth:`step_group_wait`."""
        if not 0 <= group < self.workers:
            raise IndexError(f"step group {group} out of range for {self.workers} groups")
        if self.waiting:
            raise RuntimeError("BatchedVecEnv.step_group_async while a step of every env is in flight")
        if group in self._pending or group in self._stash:
            raise RuntimeError(f"step group {group} already has a step in flight: wait for it first")
        if len(actions) != self.envs_per_worker:
            raise ValueError(f"step group {group} needs {self.envs_per_worker} actions, got {len(actions)}")
        self._conns[group].send(("step", actions))
        self._pending.add(group)

    def step_group_wait(self, group: int) -> VecEnvStepReturn:
        """Group ``group``'s step: its envs' observations (copied), rewards, dones and infos, with
        SB3's auto-reset semantics as :meth:`step_wait`."""
        if group in self._stash:
            ok, payload = self._stash.pop(group)
        elif group in self._pending:
            ok, payload = self._recv(group)
        else:
            raise RuntimeError(f"step group {group} has no step in flight")
        self._pending.discard(group)
        if not ok:
            raise payload
        rews, dones, infos, reset_infos = payload
        s = self.step_groups[group]
        for j, reset_info in reset_infos.items():
            self.reset_infos[s.start + j] = reset_info
        obs = dict_to_obs(self.observation_space, {k: v[s].copy() for k, v in self._buffers.items()})
        return obs, rews, dones, infos  # type: ignore[return-value]

    def _drain(self) -> None:
        """Receive the answers of the group steps in flight (kept for :meth:`step_group_wait`)."""
        for w in sorted(self._pending - set(self._stash)):
            self._stash[w] = self._recv(w)

    def close(self) -> None:
        """Stop the workers and free the shared memory (idempotent; also run on garbage collection)."""
        if self.closed:
            return
        self.closed = True
        self.waiting = False
        self._finalizer()

    def get_images(self) -> Sequence[np.ndarray | None]:
        """Each env's ``render()`` (``rgb_array`` render mode only)."""
        if self.render_mode != "rgb_array":
            warnings.warn(f"The render mode is {self.render_mode}, but get_images needs 'rgb_array'.",
                          stacklevel=2)
            return [None] * self.num_envs
        self._drain()
        for conn in self._conns:
            conn.send(("render", None))
        return [img for chunk in self._gather(range(self.workers)) for img in chunk]

    def get_attr(self, attr_name: str, indices: VecEnvIndices = None) -> list[Any]:
        """Attribute ``attr_name`` of each env (looked up through its wrappers)."""
        return self._per_env("get_attr", lambda local: (attr_name, local), indices)

    def has_attr(self, attr_name: str) -> bool:
        """Whether every env has ``attr_name`` (through its wrappers); nothing is pickled back."""
        return all(self._per_env("has_attr", lambda local: (attr_name, local), None))

    def set_attr(self, attr_name: str, value: Any, indices: VecEnvIndices = None) -> None:
        """Set ``attr_name`` on each env's outermost wrapper (as SB3's VecEnvs)."""
        self._drain()
        _, per = self._split(indices)
        for w, local in per.items():
            self._conns[w].send(("set_attr", (attr_name, value, local)))
        self._gather(list(per))

    def env_method(self, method_name: str, *method_args: Any, indices: VecEnvIndices = None,
                   **method_kwargs: Any) -> list[Any]:
        """Call ``method_name`` on each env (found through its wrappers); the results in order."""
        return self._per_env("env_method", lambda local: (method_name, method_args, method_kwargs, local), indices)

    def env_is_wrapped(self, wrapper_class: type[gym.Wrapper], indices: VecEnvIndices = None) -> list[bool]:
        """Whether each env is wrapped by ``wrapper_class``."""
        return self._per_env("is_wrapped", lambda local: (wrapper_class, local), indices)

    @property
    def processes(self) -> list[Any]:
        """The worker processes (``multiprocessing.Process``)."""
        return list(self._processes)


def install_zoo_hook(workers: int | None = None) -> None:
    """Make rl-baselines3-zoo build its vector envs as :class:`BatchedVecEnv` in this process.

    Sets ``rl_zoo3.exp_manager.ExperimentManager.default_vec_env_cls``, the zoo's own override of
    its ``--vec-env`` choice (also read by ``rl_zoo3.enjoy``), to a :class:`BatchedVecEnv` with
    ``workers`` (default: :func:`default_workers` of each vector env's size).
    """
    from rl_zoo3.exp_manager import ExperimentManager

    if workers is not None and int(workers) < 1:
        raise ValueError(f"workers must be >= 1, got {workers}")

    class ZooBatchedVecEnv(BatchedVecEnv):
        def __init__(self, env_fns: Sequence[Callable[[], gym.Env]], **kwargs: Any) -> None:
            n = len(list(env_fns))
            w = None if workers is None else default_workers(n, cores=min(int(workers), n))
            super().__init__(env_fns, workers=w, **kwargs)

    ExperimentManager.default_vec_env_cls = ZooBatchedVecEnv


if __name__ == "__main__":
    raise SystemExit("the zoo launcher is the command line's: sb3-egonav zoo-train --workers N <rl_zoo3.train args>")
