"""A vector env whose envs live in Ray actors, several per actor, on one machine or a cluster.

:class:`RayVecEnv` is :class:`~sb3_egonav.envs.batched.BatchedVecEnv` with Ray actors in place of
local worker processes: ``n_envs // workers`` consecutive envs in each of ``workers`` actors
(env ``i`` in actor ``i // envs_per_worker``), one remote call per actor per vector step (its
slice of the actions in, rewards, dones, infos and its envs' observations out). Everything else
is ``BatchedVecEnv``'s: SB3's auto-reset and ``terminal_observation``, seeds and options for the
next reset, ``env_method`` / ``get_attr`` / ``set_attr`` / ``env_is_wrapped`` on env ``i``
wherever it runs, an env's exception raised again in the driver (the actor lives on). Built with
:func:`sb3_egonav.make_vec_env` (``vec_env_cls="ray"``), env ``i`` is seeded exactly as by the local
vector envs, so the same actions give the same trajectories.

Ray is an optional dependency (``pip install "sb3_egonav[ray]"``). :func:`connect` starts a local
Ray instance on 127.0.0.1 or joins a running cluster (``ray start --head`` on one machine,
``ray start --address HEAD:6379`` on the others, then ``address="HEAD:6379"`` or ``"auto"``).
"""

from __future__ import annotations

import importlib.util
import os
import socket
import sys
from collections.abc import Callable, Sequence
from typing import Any

import cloudpickle
import gymnasium as gym
import numpy as np
from stable_baselines3.common.vec_env.base_vec_env import VecEnv
from stable_baselines3.common.vec_env.util import obs_space_info

from sb3_egonav.envs.batched import BatchedVecEnv, _WorkerEnvs, check_workers

__all__ = ["RayVecEnv", "connect", "ray_available", "RAY_EXTRA"]

#: How to install the optional dependency.
RAY_EXTRA = 'pip install "sb3_egonav[ray]"'


def ray_available() -> bool:
    """Whether the ``ray`` package is installed (without importing it)."""
    return importlib.util.find_spec("ray") is not None


def _import_ray() -> Any:
    try:
        import ray
    except ImportError:
        raise ImportError(f"the Ray backend needs the ray package: {RAY_EXTRA}") from None
    return ray


def _check_reachable(address: str, timeout_s: float = 3.0) -> None:
    """Raise a ConnectionError naming ``address`` when nothing listens there (fails fast, where
    ``ray.init`` would wait)."""
    host, _, port = address.rpartition(":")
    if not host or not port.isdigit():
        raise ValueError(f"Ray address {address!r} is not HOST:PORT (or 'auto')")
    try:
        with socket.create_connection((host, int(port)), timeout=timeout_s):
            pass
    except OSError as exc:
        raise ConnectionError(f"no Ray cluster reachable at {address} ({exc}); start one with "
                              "'ray start --head' or leave the address out for a local one") from None


def connect(address: str | None = None, num_cpus: int | None = None) -> Any:
    """The ``ray`` module, initialised: joined to the cluster at ``address`` (``"HOST:PORT"`` or
    ``"auto"``), or a new local instance with ``num_cpus`` (default: the cores) whose servers
    listen on 127.0.0.1 only (when this is the process's first import of ray). An initialised Ray
    is left as it is.

    Raises:
        ImportError: ray is not installed (the message names the extra to install).
        ConnectionError: nothing answers at ``address`` (within a few seconds).
    """
    local = address in (None, "local")
    if local and "ray" not in sys.modules:
        # a local instance binds its servers to the loopback interface only (Ray's switch for a
        # single-machine instance; read when ray is imported)
        os.environ.setdefault("RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER", "0")
    ray = _import_ray()
    if ray.is_initialized():
        return ray
    if not local and address != "auto":
        _check_reachable(address)
    kwargs: dict[str, Any] = dict(include_dashboard=False, log_to_driver=False, configure_logging=False)
    if local:
        ray.init(num_cpus=num_cpus, **kwargs)
    else:
        ray.init(address=address, **kwargs)
    return ray


class _ActorEnvs(_WorkerEnvs):
    """The body of one actor: its envs, with their observations returned by ``step`` and ``reset``
    (there is no memory shared with the driver)."""

    def __init__(self, payloads: list[bytes], torch_threads: int | None) -> None:
        import sys

        from stable_baselines3.common.vec_env.patch_gym import _patch_env

        envs = [_patch_env(cloudpickle.loads(p)()) for p in payloads]
        if torch_threads is not None and "torch" in sys.modules:  # an odometer's network
            sys.modules["torch"].set_num_threads(int(torch_threads))
        super().__init__(envs)
        keys, shapes, dtypes = obs_space_info(envs[0].observation_space)
        self.views = {k: np.zeros((len(envs), *shapes[k]), dtype=dtypes[k]) for k in keys}

    def spaces(self) -> tuple[gym.Space, gym.Space]:
        return self.envs[0].observation_space, self.envs[0].action_space

    def call(self, cmd: str, data: Any) -> tuple[Any, dict[Any, np.ndarray] | None]:
        """A command's result, and the envs' observations after a step or reset."""
        result = self.run(cmd, data)
        return result, ({k: v.copy() for k, v in self.views.items()} if cmd in ("step", "reset") else None)

    def node(self) -> str:
        return socket.gethostname()


class _ActorConn:
    """A pipe-like end for one actor: ``send`` starts a remote call, ``recv`` waits for it and
    writes the returned observations into the driver's buffers."""

    def __init__(self, ray: Any, actor: Any, buffers: dict[Any, np.ndarray], first: int, count: int) -> None:
        self.ray, self.actor, self.buffers = ray, actor, buffers
        self.rows = slice(first, first + count)
        self._pending: list[Any] = []

    def send(self, message: tuple[str, Any]) -> None:
        cmd, data = message
        if cmd == "close":
            return
        self._pending.append(self.actor.call.remote(cmd, data))

    def recv(self) -> tuple[str, Any]:
        ref = self._pending.pop(0)
        try:
            result, obs = self.ray.get(ref)
        except self.ray.exceptions.RayTaskError as exc:
            return "raised", exc.as_instanceof_cause()
        except self.ray.exceptions.RayActorError as exc:
            raise RuntimeError(f"RayVecEnv actor died: {exc}") from exc
        if obs is not None:
            for key, values in obs.items():
                self.buffers[key][self.rows] = values
        return "ok", result


class RayVecEnv(BatchedVecEnv):
    """An SB3 ``VecEnv`` of ``len(env_fns)`` envs in ``workers`` Ray actors.

    Args:
        env_fns: One callable per env returning it (as for ``SubprocVecEnv``), each pickled on
            its own with cloudpickle.
        workers: Actors (default: the most that divide ``n_envs`` without exceeding this
            machine's usable cores); ``n_envs`` must be divisible by it.
        address: The Ray cluster to join (``"HOST:PORT"`` or ``"auto"``); ``None``: the Ray
            instance already initialised in this process, else a new local one (:func:`connect`).
        num_cpus_per_worker: CPUs Ray reserves for each actor.
        torch_threads: Torch threads in each actor when its envs import torch (an odometer).

    Raises:
        ValueError: No env, a bad worker count, or an env factory that cannot be pickled.
        ImportError: ray is not installed. ConnectionError: ``address`` unreachable.
    """

    def __init__(
        self,
        env_fns: Sequence[Callable[[], gym.Env]],
        workers: int | None = None,
        address: str | None = None,
        num_cpus_per_worker: float = 1.0,
        torch_threads: int | None = 1,
    ) -> None:
        env_fns = list(env_fns)
        if not env_fns:
            raise ValueError("RayVecEnv needs at least one env factory")
        n_envs = len(env_fns)
        self.workers = check_workers(n_envs, workers)
        self.envs_per_worker = k = n_envs // self.workers
        payloads = [self._pickled(i, fn) for i, fn in enumerate(env_fns)]
        ray = connect(address)
        self.closed, self.waiting = False, False
        self._pending, self._stash = set(), {}  # group steps in flight, as BatchedVecEnv's
        self._processes: list[Any] = []
        self._shms: list[Any] = []
        actor_cls = ray.remote(num_cpus=num_cpus_per_worker)(_ActorEnvs)
        self._actors = [actor_cls.remote(payloads[w * k : (w + 1) * k], torch_threads) for w in range(self.workers)]
        try:
            spaces_ = ray.get([a.spaces.remote() for a in self._actors])
        except ray.exceptions.RayError as exc:
            self._kill()
            raise RuntimeError(f"RayVecEnv could not build its envs in the actors: {exc}") from exc
        observation_space, action_space = spaces_[0]
        for w, (obs_space, act_space) in enumerate(spaces_):
            if obs_space != observation_space or act_space != action_space:
                self._kill()
                raise ValueError(f"the envs of actor {w} have other spaces than those of actor 0")
        keys, shapes, dtypes = obs_space_info(observation_space)
        self._buffers = {key: np.zeros((n_envs, *shapes[key]), dtype=dtypes[key]) for key in keys}
        self._conns = [_ActorConn(ray, a, self._buffers, w * k, k) for w, a in enumerate(self._actors)]
        VecEnv.__init__(self, n_envs, observation_space, action_space)

    @staticmethod
    def _pickled(i: int, fn: Callable[[], gym.Env]) -> bytes:
        try:
            return cloudpickle.dumps(fn)
        except Exception as exc:
            raise ValueError(
                f"env factory {i} cannot be pickled for a Ray actor ({type(exc).__name__}: {exc}); "
                "pass picklable arguments (e.g. an odometer as a checkpoint path or 'pretrained:<name>')"
            ) from exc

    def _recv(self, w: int) -> tuple[bool, Any]:
        status, payload = self._conns[w].recv()
        if status == "ok":
            return True, payload
        if hasattr(payload, "add_note"):
            payload.add_note(f"raised in RayVecEnv actor {w}")
        return False, payload

    def _kill(self) -> None:
        ray = _import_ray()
        for actor in getattr(self, "_actors", []):
            try:
                ray.kill(actor)
            except Exception:  # noqa: BLE001 - already gone
                pass
        self._actors = []

    def close(self) -> None:
        """End the actors (idempotent); the Ray instance is left running."""
        if self.closed:
            return
        self.closed = True
        self.waiting = False
        self._kill()

    @property
    def processes(self) -> list[Any]:
        """The actor handles."""
        return list(self._actors)

    def nodes(self) -> list[str]:
        """The host name of each actor's node."""
        return _import_ray().get([a.node.remote() for a in self._actors])
