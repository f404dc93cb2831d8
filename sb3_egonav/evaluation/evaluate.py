"""Run any agent on an episode split and collect per-episode records and aggregate metrics.

Every agent sees the same episodes with the same seeds: episode ``i`` of the split is played after
``env.reset(seed=episode_seed(seed, i), options={"episode_index": i})``. With ``n_workers > 1`` the
episode indices are split over worker processes (``spawn`` context), each building its own env with
:func:`sb3_egonav.make_env`; records are merged back in episode order, so the result does not depend
on the number of workers. Scripts that use workers need the usual
``if __name__ == "__main__":`` guard.

Agents accepted by :func:`evaluate` (and :func:`make_runner`); the strings are the same ones
the ``sb3-egonav evaluate`` command takes (:data:`AGENT_HELP`, resolved by
:func:`resolve_agent`):

* ``"expert"`` / ``"random"``, or the classes :class:`sb3_egonav.agents.ShortestPathExpert` /
  :class:`sb3_egonav.agents.RandomAgent` — built per env as ``cls(env)`` and driven by ``.act()``;
* ``"classic"``: mapping + planning on the estimated pose
  (:meth:`sb3_egonav.agents.classic.ClassicAgent.from_env`; the env then exposes the pose);
* ``"pretrained:<name>"``: a bundled policy (e.g. ``"pretrained:gt_policy"``);
* a path to an SB3 ``.zip`` (loaded with :class:`sb3_contrib.RecurrentPPO`, falling back to
  :class:`stable_baselines3.PPO`);
* an SB3 model, or any object with ``predict(obs, state, episode_start, deterministic)``
  (recurrent state and episode starts are handled as in SB3's ``evaluate_policy``);
* a factory ``agent_factory(env) -> agent`` returning either kind above.

Records are kept as they are made: with ``records_path``, each finished episode is appended to
the file (and flushed to disk) at once, also when workers play it. An interrupted evaluation
(Ctrl-C) raises :class:`EvaluationInterrupted` saying how many episodes were kept; calling
:func:`evaluate` again with the same arguments and ``records_path`` plays only the missing
episodes and returns exactly the result of an uninterrupted run (every episode's seeds depend
only on the evaluation seed and its index).
"""

from __future__ import annotations

import contextlib
import importlib
import inspect
import multiprocessing as mp
import os
import queue
import signal
import sys
import tempfile
import threading
import traceback
from collections.abc import Callable, Iterator, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Protocol

import numpy as np

from sb3_egonav import metrics as _metrics
from sb3_egonav.console import silence_pybullet_banner
from sb3_egonav.evaluation.records import (
    EpisodeRecord,
    format_table,
    read_records,
    write_records,
)
from sb3_egonav.make import make_env
from sb3_egonav.pretrained import model_info, pretrained_path, resolve_spec

__all__ = [
    "AGENT_HELP",
    "EvaluationInterrupted",
    "EvaluationResult",
    "AgentRunner",
    "evaluate",
    "resolve_agent",
    "episode_seed",
    "make_runner",
    "load_sb3_model",
    "run_episode",
]

BUILTIN_AGENTS = ("expert", "random")
#: The agent names :func:`evaluate` and the command line take, in one line.
AGENT_SPEC = "expert | random | classic | pretrained:<policy> | path/to/model.zip"
#: What each agent name means (the command line's help text).
AGENT_HELP = (
    "expert: the shortest-path expert (reads the true shortest path); random: uniform random "
    "actions; classic: mapping + planning on the estimated pose; pretrained:<name>: a bundled "
    "policy (e.g. pretrained:gt_policy); or the path of a Stable-Baselines3 .zip "
    "(RecurrentPPO or PPO)"
)

#: Hard bound on the steps of one episode when the env reports no step limit.
_FALLBACK_STEP_LIMIT = 10_000


def episode_seed(seed: int, index: int) -> int:
    """The ``env.reset`` seed of episode ``index`` under evaluation seed ``seed``.

    Derived with :class:`numpy.random.SeedSequence` from ``(seed, index)``, so it is the same for
    every agent, process and worker count.

    Raises:
        ValueError: ``seed`` or ``index`` is negative.
    """
    if int(seed) < 0 or int(index) < 0:
        raise ValueError(f"seed and episode index must be >= 0, got {seed}, {index}")
    return int(np.random.SeedSequence([int(seed), int(index)]).generate_state(1, np.uint32)[0])


def _agent_seed(seed: int, index: int) -> int:
    """Seed of the agent's own randomness in episode ``index`` (a stream apart from the env's)."""
    return int(np.random.SeedSequence([int(seed), int(index), 1]).generate_state(1, np.uint32)[0])


# --------------------------------------------------------------------------- agents
class AgentRunner(Protocol):
    """What the evaluation loop drives: one agent bound to one env."""

    def reset(self, seed: int | None) -> None:
        """Prepare for a new episode (clear recurrent state, reseed)."""

    def act(self, obs: Any) -> int:
        """The action for observation ``obs``."""


def _is_sb3_model(obj: Any) -> bool:
    """Whether ``obj`` is a stable-baselines3 algorithm (without importing SB3 needlessly)."""
    if "stable_baselines3" not in sys.modules:
        return False
    from stable_baselines3.common.base_class import BaseAlgorithm

    return isinstance(obj, BaseAlgorithm)


def _accepts_positional(fn: Callable[..., Any]) -> bool:
    """Whether ``fn`` (a bound method) takes at least one positional argument."""
    try:
        params = inspect.signature(fn).parameters.values()
    except (TypeError, ValueError):
        return True
    return any(
        p.kind in (p.POSITIONAL_ONLY, p.POSITIONAL_OR_KEYWORD, p.VAR_POSITIONAL) for p in params
    )


def _accepts_kwarg(fn: Callable[..., Any], name: str) -> bool:
    """Whether ``fn`` accepts keyword ``name``."""
    try:
        params = inspect.signature(fn).parameters
    except (TypeError, ValueError):
        return False
    return name in params or any(p.kind == p.VAR_KEYWORD for p in params.values())


class _PredictRunner:
    """Drives an object with ``predict(obs, state, episode_start, deterministic)``."""

    def __init__(self, model: Any, deterministic: bool) -> None:
        self.model = model
        self.deterministic = bool(deterministic)
        self.state: Any = None
        self.episode_start = np.ones((1,), dtype=bool)

    def reset(self, seed: int | None) -> None:
        self.state = None
        self.episode_start = np.ones((1,), dtype=bool)
        if _is_sb3_model(self.model):
            if seed is not None and not self.deterministic:
                import torch

                torch.manual_seed(seed)
        else:
            _reset_agent(self.model, seed)

    def act(self, obs: Any) -> int:
        action, self.state = self.model.predict(
            obs, self.state, self.episode_start, self.deterministic
        )
        self.episode_start = np.zeros((1,), dtype=bool)
        return int(np.asarray(action).reshape(-1)[0])


class _RecurrentRunner(_PredictRunner):
    """:class:`_PredictRunner` for sb3-contrib recurrent policies with discrete actions, without
    ``predict``'s per-step conversions: the LSTM states stay torch tensors between steps and the
    observation goes straight to the network, on the CPU through a frozen TorchScript trace of
    the acting step (:class:`~sb3_egonav.policies.traced.TracedPolicyStep`). The same network
    calls in the same order, so actions (and, when sampling, the draws from torch's generator)
    equal ``predict``'s."""

    def __init__(self, model: Any, deterministic: bool, trace: bool = True) -> None:
        super().__init__(model, deterministic)
        from sb3_egonav.policies.traced import TracedPolicyStep

        self.step = TracedPolicyStep(model.policy, trace=trace)

    @staticmethod
    def applies_to(model: Any) -> bool:
        """Whether ``model`` is an SB3 model with an sb3-contrib recurrent policy, dict
        observations and discrete actions (what this package's policies are)."""
        if not _is_sb3_model(model) or "sb3_contrib" not in sys.modules:
            return False
        from gymnasium import spaces
        from sb3_contrib.common.recurrent.policies import RecurrentActorCriticPolicy

        policy = getattr(model, "policy", None)
        return (
            isinstance(policy, RecurrentActorCriticPolicy)
            and isinstance(policy.observation_space, spaces.Dict)
            and isinstance(policy.action_space, spaces.Discrete)
        )

    def reset(self, seed: int | None) -> None:
        super().reset(seed)
        self.step.reset()

    def act(self, obs: Any) -> int:
        return self.step.act(obs, deterministic=self.deterministic)


class _ActRunner:
    """Drives an object with ``act()`` (privileged agents) or ``act(obs)``."""

    def __init__(self, agent: Any) -> None:
        self.agent = agent
        self._takes_obs = _accepts_positional(agent.act)

    def reset(self, seed: int | None) -> None:
        _reset_agent(self.agent, seed)

    def act(self, obs: Any) -> int:
        action = self.agent.act(obs) if self._takes_obs else self.agent.act()
        return int(np.asarray(action).reshape(-1)[0])


def _reset_agent(agent: Any, seed: int | None) -> None:
    """Start a new episode for a non-SB3 agent and reseed its randomness.

    Calls ``agent.reset(seed=seed)`` when ``reset`` takes a seed, else ``agent.reset()``; then,
    when ``seed`` is given and ``reset`` did not take it, ``agent.seed(seed)`` if the agent has
    such a method, else replaces a :class:`numpy.random.Generator` attribute ``rng``. So agents
    with their own randomness (random agent, exploring expert, classic agent's escape actions)
    act the same whatever the worker count.
    """
    seeded = False
    if callable(getattr(agent, "reset", None)):
        if _accepts_kwarg(agent.reset, "seed"):
            agent.reset(seed=seed)
            seeded = True
        else:
            agent.reset()
    if seed is None or seeded:
        return
    if callable(getattr(agent, "seed", None)):
        agent.seed(seed)
    elif isinstance(getattr(agent, "rng", None), np.random.Generator):
        agent.rng = np.random.default_rng(seed)


def _builtin_agent_class(name: str) -> type:
    """The class of a built-in agent name."""
    from sb3_egonav import agents

    return {"expert": agents.ShortestPathExpert, "random": agents.RandomAgent}[name]


class _ActingOnlyOptimizer:
    """Stands in for the optimizer of a model loaded only to act. Building a torch optimizer
    imports ``torch._dynamo`` (1.9 s a process on a 2-core machine, more when busy), and acting
    never uses it; a saved optimizer state is kept as it is."""

    def __init__(self, *args: Any, **kwargs: Any) -> None:
        self.state: Any = {}
        self.param_groups: list[dict[str, Any]] = []

    def load_state_dict(self, state: Any, *args: Any, **kwargs: Any) -> None:
        self.state = state

    def state_dict(self) -> Any:
        return self.state

    def zero_grad(self, *args: Any, **kwargs: Any) -> None:
        raise RuntimeError(
            "this model was loaded to act only (load_sb3_model(..., acting_only=True)): "
            "load it without acting_only to train it"
        )

    step = zero_grad


def _acting_only_objects(path: Path) -> dict[str, Any] | None:
    """``custom_objects`` loading ``path`` without building its optimizer (``None`` where the
    saved policy arguments cannot be read: the model is then loaded as usual)."""
    import json
    import zipfile

    from stable_baselines3.common.save_util import json_to_data

    try:
        with zipfile.ZipFile(path) as archive:
            saved = json.loads(archive.read("data").decode())
        data = json_to_data(json.dumps({"policy_kwargs": saved["policy_kwargs"]}))
    except Exception:  # noqa: BLE001 - any failure: load the usual way
        return None
    kwargs = data.get("policy_kwargs")
    if not isinstance(kwargs, dict):
        return None
    return {"policy_kwargs": {**kwargs, "optimizer_class": _ActingOnlyOptimizer}}


def load_sb3_model(
    path: str | os.PathLike[str], device: str = "auto", *, acting_only: bool = False
) -> Any:
    """Load an SB3 ``.zip``: :class:`sb3_contrib.RecurrentPPO`, else :class:`stable_baselines3.PPO`.

    Args:
        path: the ``.zip``.
        device: torch device.
        acting_only: skip building the optimizer (the model can act, not train; same weights and
            actions). Evaluation loads models this way: it saves ``torch._dynamo``'s import.

    Raises:
        FileNotFoundError: no such file.
        ValueError: neither class can load it (both errors are named).
    """
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"SB3 model file not found: {path}")
    from sb3_contrib import RecurrentPPO
    from stable_baselines3 import PPO

    custom = _acting_only_objects(path) if acting_only else None
    try:
        return RecurrentPPO.load(path, device=device, custom_objects=custom)
    except Exception as rec_err:  # noqa: BLE001 - any failure means "try the other class"
        try:
            return PPO.load(path, device=device, custom_objects=custom)
        except Exception as ppo_err:  # noqa: BLE001
            raise ValueError(
                f"{path} is neither a RecurrentPPO ({type(rec_err).__name__}: {rec_err}) nor a "
                f"PPO ({type(ppo_err).__name__}: {ppo_err}) model; load it yourself and pass "
                "the model object"
            ) from ppo_err


def load_pretrained(name: str, device: str = "cpu") -> Any:
    """Load a bundled model (see :mod:`sb3_egonav.pretrained`): an
    :class:`~sb3_egonav.odometry.Odometer` or an SB3 model, depending on its kind.

    Raises:
        ValueError: no bundled model of that name, or one of an unknown kind.
        FileNotFoundError: its file is missing from the installation.
    """
    from sb3_egonav.odometry.odometer import Odometer

    info = model_info(name)
    path = pretrained_path(name)
    kind = info.get("kind")
    if kind == "odometer":
        return Odometer.load(path, device=device)
    if kind == "policy":
        return load_sb3_model(path, device=device)
    raise ValueError(f"pretrained model {name!r} has unknown kind {kind!r}; expected odometer or policy")


@dataclass(frozen=True)
class _SavedModel:
    """An SB3 model saved for worker processes: its ``.zip`` and ``"module:Class"``."""

    path: str
    cls: str

    def load(self, device: str) -> Any:
        """Load the model with its own class."""
        module, _, qualname = self.cls.partition(":")
        obj: Any = importlib.import_module(module)
        for part in qualname.split("."):
            obj = getattr(obj, part)
        return obj.load(self.path, device=device)


def _is_model_path(agent: Any) -> bool:
    """Whether ``agent`` names a model file (a path, or a string that is not a built-in name)."""
    if isinstance(agent, os.PathLike):
        return True
    return isinstance(agent, str) and agent not in BUILTIN_AGENTS


def resolve_agent(agent: Any) -> Any:
    """What an agent name stands for (other agents are returned unchanged).

    ``"expert"`` and ``"random"`` stay names, ``"classic"`` becomes
    :meth:`ClassicAgent.from_env <sb3_egonav.agents.classic.ClassicAgent.from_env>`,
    ``"pretrained:<name>"`` the path of the bundled policy and a path an existing ``.zip`` (the
    suffix may be left out).

    Raises:
        ValueError: an unknown name, a bundled model that is not a policy, or no such file (the
            message lists what is accepted).
    """
    if isinstance(agent, os.PathLike):
        agent = os.fspath(agent)
    if not isinstance(agent, str):
        return agent
    if agent in BUILTIN_AGENTS:
        return agent
    if agent == "classic":
        from sb3_egonav.agents.classic import ClassicAgent  # scipy and skfmm

        return ClassicAgent.from_env
    if agent.startswith("pretrained:"):
        try:
            return str(resolve_spec(agent, kind="policy"))
        except FileNotFoundError as exc:
            raise ValueError(str(exc)) from None
    p = Path(agent)
    if p.is_file():
        return agent
    if p.suffix != ".zip" and p.with_suffix(".zip").is_file():
        return str(p.with_suffix(".zip"))
    raise ValueError(
        f"unknown agent {agent!r}: neither expert, random, classic, pretrained:<policy> nor an "
        "existing .zip file"
    )


def make_runner(
    agent: Any, env: Any, deterministic: bool = True, device: str = "auto"
) -> AgentRunner:
    """Bind ``agent`` (any kind :func:`evaluate` accepts) to ``env``.

    Args:
        agent: model, predict-object, an agent name (see :func:`resolve_agent`), agent class,
            factory or ``.zip`` path.
        env: the env the agent acts in (privileged agents and factories receive it).
        deterministic: passed to ``predict``.
        device: torch device for a model loaded from a path.

    Returns:
        An :class:`AgentRunner`.

    Raises:
        ValueError: unknown agent name or unloadable file.
        TypeError: an object that has neither ``predict`` nor ``act``.
    """
    agent = resolve_agent(agent)
    if isinstance(agent, str) and agent in BUILTIN_AGENTS:
        cls = _builtin_agent_class(agent)
        agent = cls(env.action_space) if agent == "random" else cls(env)
    elif isinstance(agent, _SavedModel):
        agent = agent.load(device)
    elif _is_model_path(agent):
        p = Path(agent)
        agent = load_sb3_model(p, device=device, acting_only=True)
    elif isinstance(agent, type) and issubclass(agent, _builtin_agent_class("random")):
        agent = agent(env.action_space)
    elif isinstance(agent, type) or (
        callable(agent) and not hasattr(agent, "predict") and not hasattr(agent, "act")
    ):
        agent = agent(env)
    if _RecurrentRunner.applies_to(agent):
        return _RecurrentRunner(agent, deterministic)
    if hasattr(agent, "predict"):
        return _PredictRunner(agent, deterministic)
    if hasattr(agent, "act"):
        return _ActRunner(agent)
    raise TypeError(
        f"agent of type {type(agent).__name__} has neither predict(obs, state, episode_start, "
        "deterministic) nor act(); pass an SB3 model, 'expert', 'random', an agent class, a "
        "factory agent_factory(env) -> agent, or a path to an SB3 .zip"
    )


def _default_agent_name(agent: Any) -> str:
    """A readable row name for ``agent``."""
    if isinstance(agent, str) and (agent in BUILTIN_AGENTS or agent == "classic"):
        return agent
    if isinstance(agent, str) and agent.startswith("pretrained:"):
        return agent.partition(":")[2]
    if _is_model_path(agent):
        return Path(agent).stem
    if isinstance(agent, type):
        return agent.__name__
    name = getattr(agent, "__name__", None)
    return str(name) if name else type(agent).__name__


# --------------------------------------------------------------------------- episodes
def _step_limit(env: Any) -> int:
    """Max steps of one episode: the largest step limit the env declares, else a hard bound."""
    limits = [
        getattr(getattr(env, "spec", None), "max_episode_steps", None),
        getattr(getattr(env.unwrapped, "config", None), "max_episode_steps", None),
    ]
    known = [int(v) for v in limits if v]
    return max(known) if known else _FALLBACK_STEP_LIMIT


def _pose3(value: Any, what: str) -> list[float]:
    """``[x, y, yaw]`` of an info entry."""
    arr = np.asarray(value, dtype=np.float64).ravel()
    if arr.shape != (3,):
        raise ValueError(f"info[{what!r}] must be (x, y, yaw), got shape {arr.shape}")
    return arr.tolist()


def _complete_metrics(metrics: Mapping[str, Any], steps: int, collisions: int) -> dict[str, float]:
    """The env's end-of-episode metrics, with any of :data:`METRIC_KEYS` it lacks filled in."""
    out = {str(k): float(v) for k, v in metrics.items()}
    out.setdefault("steps", float(steps))
    out.setdefault("collisions", float(collisions))
    if "softspl_unclipped" not in out and {"distance_to_goal", "geodesic_start", "path_length"} <= (
        out.keys()
    ):
        out["softspl_unclipped"] = _metrics.softspl(
            out["distance_to_goal"], out["geodesic_start"], out["path_length"], allow_negative=True
        )
    return out


def _shortest_path(env: Any, start: Sequence[float], goal: Sequence[float]) -> list | None:
    """The geodesic shortest path from start to goal (the env's, else from its navigation grid)."""
    base = env.unwrapped
    if callable(getattr(base, "shortest_path", None)):
        path = base.shortest_path()
    else:
        grid = getattr(base, "navgrid", None)
        if grid is None or not len(goal):
            return None
        path = grid.geodesic_field(goal).path(start[:2])
    return np.asarray(path, dtype=np.float64).reshape(-1, 2).tolist()


def run_episode(
    env: Any,
    runner: AgentRunner,
    index: int,
    seed: int,
    *,
    agent_name: str = "agent",
    preset: str = "",
    split: str = "",
    localization: str = "",
    record_shortest_path: bool = True,
) -> EpisodeRecord:
    """Play episode ``index`` of the env's split with evaluation seed ``seed``.

    Args:
        env: an env made by :func:`sb3_egonav.make_env` (any wrapper stack).
        runner: the agent (see :func:`make_runner`).
        index: episode index in the split.
        seed: evaluation seed (the reset seed is :func:`episode_seed` of ``(seed, index)``).
        agent_name, preset, split, localization: labels stored in the record.
        record_shortest_path: store the geodesic shortest path (one extra distance-field solve).

    Returns:
        The episode's record.

    Raises:
        RuntimeError: the episode did not end within the step limit, or the env reported no
            ``info["metrics"]`` at the end.
    """
    ep_seed = episode_seed(seed, index)
    obs, info = env.reset(seed=ep_seed, options={"episode_index": int(index)})
    runner.reset(_agent_seed(seed, index))
    start = _pose3(info.get("start_pose", info.get("pose")), "start_pose")
    pose = _pose3(info.get("pose", start), "pose")
    trajectory = [pose]
    estimated = [
        _pose3(info["pose_estimate"], "pose_estimate") if "pose_estimate" in info else pose
    ]
    goal = np.asarray(info.get("goal", ()), dtype=np.float64).ravel().tolist()
    episode_id = str(info.get("episode_id", index))
    scene_id = str(info.get("scene_id", ""))
    actions: list[int] = []
    collisions = 0
    limit = _step_limit(env)
    done = False
    for _ in range(limit + 1):
        action = runner.act(obs)
        obs, _reward, terminated, truncated, info = env.step(action)
        actions.append(action)
        collisions += bool(info.get("collided", False))
        pose = _pose3(info["pose"], "pose")
        trajectory.append(pose)
        estimated.append(
            _pose3(info["pose_estimate"], "pose_estimate") if "pose_estimate" in info else pose
        )
        if terminated or truncated:
            done = True
            break
    if not done:
        raise RuntimeError(
            f"episode {index} did not end within {limit + 1} steps: wrap the env in a TimeLimit"
        )
    if "metrics" not in info:
        raise RuntimeError(f"episode {index}: the env reported no info['metrics'] at episode end")
    return EpisodeRecord(
        episode_index=int(index),
        episode_id=episode_id,
        scene_id=scene_id,
        agent=agent_name,
        localization=localization,
        preset=preset,
        split=split,
        seed=ep_seed,
        metrics=_complete_metrics(info["metrics"], len(actions), collisions),
        trajectory=trajectory,
        estimated_trajectory=estimated,
        goal=goal,
        start_pose=start,
        actions=actions,
        shortest_path=_shortest_path(env, start, goal) if record_shortest_path else None,
    )


def _split_size(env: Any) -> int:
    """Number of episodes in the env's split."""
    base = env.unwrapped
    for attr in ("num_episodes", "n_episodes"):
        value = getattr(base, attr, None)
        if value is not None:
            return int(value() if callable(value) else value)
    for owner in (base, getattr(base, "task", None)):
        episodes = getattr(owner, "episodes", None)
        if episodes is not None:
            return len(episodes)
    raise RuntimeError(
        f"cannot tell how many episodes the split of {type(base).__name__} has "
        "(no num_episodes / episodes attribute): pass n_episodes"
    )


# --------------------------------------------------------------------------- workers
@dataclass
class _Job:
    """Everything a worker process needs (picklable); the episodes come from a task queue."""

    agent: Any  # "expert", "random", a model path, a class, a factory or a predict-object
    env_args: dict[str, Any]
    seed: int
    deterministic: bool
    labels: dict[str, str]
    record_shortest_path: bool
    device: str


def _make_env(env_args: Mapping[str, Any]) -> Any:
    """Build the evaluation env."""

    return make_env(**env_args)


def _counting_args(env_args: Mapping[str, Any]) -> dict[str, Any]:
    """Arguments of an env with the same episodes and nothing else to load (GT localization)."""
    args = {**env_args, "localization": "gt", "odometer": None}
    args.pop("privileged", None)
    return args


def _worker_main(job: _Job, tasks: Any, out: Any, stop: Any) -> None:
    """Worker process: play the episode indices taken from ``tasks`` (until a ``None``) and send
    each record to the ``out`` queue as soon as it is made. Pulling one episode at a time keeps
    the workers equally busy however the episode lengths vary (an episode's record does not
    depend on the worker). Ctrl-C is left to the parent: it sets ``stop``, after which a worker
    starts and sends nothing more, keeps the records already sent and ends the workers. A worker
    whose parent has gone stops at its next episode."""
    try:
        signal.signal(signal.SIGINT, signal.SIG_IGN)

        silence_pybullet_banner()
        if (
            "torch" in sys.modules
            or _is_model_path(job.agent)
            or isinstance(job.agent, _SavedModel)
        ):
            import torch

            torch.set_num_threads(1)
        parent = mp.parent_process()
        env = _make_env(job.env_args)
        try:
            runner = make_runner(job.agent, env, job.deterministic, device=job.device)
            while (i := tasks.get()) is not None:
                if stop.is_set() or (parent is not None and not parent.is_alive()):
                    return
                rec = run_episode(
                    env,
                    runner,
                    i,
                    job.seed,
                    record_shortest_path=job.record_shortest_path,
                    **job.labels,
                )
                if stop.is_set():
                    return
                out.put(("record", rec.to_dict()))
        finally:
            env.close()
        out.put(("done", None))
    except BaseException:  # noqa: BLE001 - forwarded to the parent, which raises
        out.put(("error", traceback.format_exc()))


@contextlib.contextmanager
def _children_ignore_sigint() -> Iterator[None]:
    """Processes started inside the block inherit an ignored SIGINT (Ctrl-C reaches the whole
    process group; the parent alone handles it). The parent's own handler is restored after."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    previous = signal.getsignal(signal.SIGINT)
    if previous is None:  # installed outside Python: leave it alone
        yield
        return
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    try:
        yield
    finally:
        signal.signal(signal.SIGINT, previous)


def _run_parallel(
    jobs: list[_Job], indices: Sequence[int], keep: Callable[[EpisodeRecord], None]
) -> None:
    """Run one spawned process per job; they share the episode ``indices`` through a task queue.
    Each record is handed to ``keep`` as it arrives; on Ctrl-C the workers are told to stop, the
    records already sent are kept too, then the workers are ended."""
    ctx = mp.get_context("spawn")
    out = ctx.Queue()
    tasks = ctx.Queue()
    stop = ctx.Event()
    for i in indices:
        tasks.put(int(i))
    for _ in jobs:
        tasks.put(None)
    total = len(indices)
    procs = [ctx.Process(target=_worker_main, args=(job, tasks, out, stop), daemon=True) for job in jobs]
    with _children_ignore_sigint():
        for p in procs:
            p.start()
    received = 0
    finished = 0
    completed = False
    try:
        while finished < len(procs):
            try:
                kind, payload = out.get(timeout=5.0)
            except queue.Empty:
                dead = [p for p in procs if not p.is_alive() and p.exitcode not in (0, None)]
                if dead:
                    raise RuntimeError(
                        f"evaluation worker died with exit code {dead[0].exitcode}"
                    ) from None
                continue
            if kind == "record":
                keep(EpisodeRecord.from_dict(payload))
                received += 1
            elif kind == "done":
                finished += 1
            else:
                raise RuntimeError(f"evaluation worker failed:\n{payload}")
        completed = True
    except KeyboardInterrupt:
        stop.set()  # nothing new is started or sent: the drain below ends
        while True:  # the episodes that finished before the interrupt
            try:
                kind, payload = out.get(timeout=0.05)
            except (queue.Empty, OSError, EOFError, ValueError):
                break
            if kind == "record":
                keep(EpisodeRecord.from_dict(payload))
        raise
    finally:
        for p in procs:
            if completed:
                p.join(timeout=10.0)
            if p.is_alive():
                p.terminate()
                p.join()
    if received != total:
        raise RuntimeError(f"workers returned {received} of {total} episodes")


# --------------------------------------------------------------------------- records file
class EvaluationInterrupted(KeyboardInterrupt):
    """Raised by :func:`evaluate` on Ctrl-C (a :class:`KeyboardInterrupt`), after the finished
    episodes were kept.

    Attributes:
        kept: episodes of this evaluation in the records file (finished before the interrupt,
            and any resumed from the file).
        total: episodes the evaluation was asked for.
        records_path: the records file, or ``None`` when none was given (nothing was kept).
    """

    def __init__(self, kept: int, total: int, records_path: Path | None) -> None:
        self.kept = int(kept)
        self.total = int(total)
        self.records_path = records_path
        super().__init__(self.summary)

    @property
    def summary(self) -> str:
        """One line: what was kept and how to resume."""
        if self.records_path is None:
            return (
                f"interrupted: {self.kept} of {self.total} episodes had finished but none were "
                "kept (give a records file to keep them and resume)"
            )
        return (
            f"interrupted: {self.kept} of {self.total} episodes kept in {self.records_path}; "
            "evaluate again with the same records file to resume"
        )


def _describe(value: Any) -> Any:
    """A JSON value standing for an evaluation setting (objects by their type's name)."""
    if value is None or isinstance(value, (bool, int, float, str)):
        return value
    if isinstance(value, np.generic):
        return value.item()
    if isinstance(value, os.PathLike):
        return os.fspath(value)
    if isinstance(value, Mapping):
        return {str(k): _describe(v) for k, v in sorted(value.items(), key=lambda kv: str(kv[0]))}
    if isinstance(value, (list, tuple)):
        return [_describe(v) for v in value]
    name = getattr(value, "__qualname__", None) or type(value).__qualname__
    return f"<{name}>"


class _RecordsFile:
    """The finished episodes of one evaluation, appended (and flushed) to the records file as
    each one is kept. Opening it resumes from the records already there, after checking that
    they come from the same evaluation."""

    def __init__(
        self,
        path: str | os.PathLike[str] | None,
        labels: Mapping[str, str],
        seed: int,
        settings: dict[str, Any],
        resume: bool,
    ) -> None:
        self.path = None if path is None else Path(path)
        self.labels = dict(labels)
        self.seed = int(seed)
        self.settings = settings
        self.kept: dict[int, EpisodeRecord] = {}
        if self.path is None:
            return
        if resume and self.path.exists():
            for rec in read_records(self.path, skip_partial_last=True):
                self._check(rec)
                self.kept.setdefault(rec.episode_index, rec)
        # rewritten at once (atomically): drops a line cut short, so appends start on a clean line
        write_records(self.path, self.sorted())

    def _check(self, rec: EpisodeRecord) -> None:
        """Raise ``ValueError`` unless ``rec`` was made by this evaluation."""
        want = {
            "agent": self.labels["agent_name"],
            "preset": self.labels["preset"],
            "split": self.labels["split"],
            "localization": self.labels["localization"],
            "seed": episode_seed(self.seed, rec.episode_index),
            "settings": self.settings,
        }
        have = {
            "agent": rec.agent,
            "preset": rec.preset,
            "split": rec.split,
            "localization": rec.localization,
            "seed": rec.seed,
            "settings": rec.extra.get("evaluation"),
        }
        for key, value in want.items():
            if have[key] != value:
                what = "evaluation seed" if key == "seed" else key
                detail = f"{have[key]!r} there, {value!r} now" if key != "seed" else "another"
                raise ValueError(
                    f"{self.path} holds episode {rec.episode_index} of another evaluation "
                    f"({what}: {detail}); give another records file, or start over "
                    "(resume=False, on the command line --no-resume) to replace it"
                )

    def keep(self, rec: EpisodeRecord) -> None:
        """Add a finished episode (written to the file at once)."""
        rec.extra = {**rec.extra, "evaluation": self.settings}
        self.kept[rec.episode_index] = rec
        if self.path is not None:
            write_records(self.path, [rec], append=True)

    def sorted(self) -> list[EpisodeRecord]:
        """Every kept record, in episode order."""
        return [self.kept[i] for i in sorted(self.kept)]


# --------------------------------------------------------------------------- API
# --------------------------------------------------------------------------- API
@dataclass
class EvaluationResult:
    """Outcome of :func:`evaluate`.

    Attributes:
        records: one :class:`EpisodeRecord` per episode, in episode order.
        aggregate: ``{metric: {mean, low, high, n}}`` (see :func:`sb3_egonav.metrics.aggregate`).
        agent_name: row label of the agent.
        preset, split, localization: the evaluation setting.
        seed: evaluation seed.
    """

    records: list[EpisodeRecord]
    aggregate: dict[str, dict[str, float]]
    agent_name: str
    preset: str = ""
    split: str = ""
    localization: str = ""
    seed: int = 0
    extra: dict[str, Any] = field(default_factory=dict)

    def table(
        self,
        metrics: Sequence[str] = ("softspl", "spl", "success", "distance_to_goal"),
        fmt: str = "markdown",
        ci: str = "pm",
    ) -> str:
        """A one-row table of this agent's metrics (see :func:`format_table`)."""
        return format_table({self.agent_name: self.aggregate}, metrics=metrics, fmt=fmt, ci=ci)

    def mean(self, metric: str) -> float:
        """Mean of one metric over the episodes."""
        if metric not in self.aggregate:
            raise KeyError(f"no metric {metric!r}; have {sorted(self.aggregate)}")
        return self.aggregate[metric]["mean"]


def evaluate(
    agent: Any,
    preset: str = "habitat2019",
    split: str = "val",
    localization: str = "gt",
    odometer: Any = None,
    n_episodes: int | None = None,
    seed: int = 0,
    n_workers: int = 1,
    records_path: str | os.PathLike[str] | None = None,
    progress: bool = True,
    deterministic: bool = False,
    agent_name: str | None = None,
    env_kwargs: Mapping[str, Any] | None = None,
    *,
    record_shortest_path: bool = True,
    n_boot: int = 1000,
    device: str = "auto",
    resume: bool = True,
) -> EvaluationResult:
    """Evaluate an agent on the first ``n_episodes`` episodes of a split.

    Args:
        agent: ``"expert"``, ``"random"``, ``"classic"``, ``"pretrained:<policy>"``, a path to
            an SB3 ``.zip``, an SB3 model or predict-object, an agent class, or a factory
            ``agent_factory(env) -> agent`` (see the module docstring).
        preset: env preset (``habitat2019``, ``noisy``, ``challenge2020``, ``challenge2021``).
        split: episode split (``train``, ``val``, ``test``, ``tiny``).
        localization: ``gt``, ``none``, ``dead_reckoning`` or ``ego``.
        odometer: odometer for ``localization="ego"`` (checkpoint path, ``"pretrained:<name>"``
            or object).
        n_episodes: how many episodes, from the start of the split; ``None``: all of them.
        seed: evaluation seed (env construction, and per-episode reset seeds).
        n_workers: worker processes (1: in this process). With workers, an in-memory model is
            saved to a temporary ``.zip`` and reloaded in each worker; other objects must be
            picklable.
        records_path: if given, each finished episode is appended to this JSON-lines file at
            once (flushed to disk), so an interrupted evaluation keeps it; at the end the file is
            rewritten (atomically) in episode order. Records of the same evaluation already in it
            are reused (see ``resume``).
        progress: show a tqdm progress bar.
        deterministic: argmax actions for predict-style agents (SB3 models). The default samples
            from the policy, as habitat-baselines evaluates its agents: a cloned or trained
            recurrent policy acting greedily can lock into turning left and right forever
            (measured: 0.27 vs 0.45 success on the first 100 ``val`` episodes for the bundled GT
            policy). Sampling is seeded per episode, so results are reproducible.
        agent_name: row label (default: derived from the agent).
        env_kwargs: extra :func:`sb3_egonav.make_env` overrides (e.g. ``width``, ``height``).
        record_shortest_path: store the geodesic shortest path in each record.
        n_boot: bootstrap resamples for the confidence intervals.
        device: torch device for models loaded from a path.
        resume: reuse the episodes already in ``records_path`` (only those missing are played;
            the result is that of an uninterrupted run). ``False`` replaces the file.

    Returns:
        An :class:`EvaluationResult` (``extra["resumed"]``: episodes taken from the file).

    Raises:
        ValueError: bad ``n_episodes``/``n_workers``/``seed``, an unknown agent name, more
            episodes than the split has, or a records file holding another evaluation's episodes.
        RuntimeError: a worker failed (its traceback is in the message).
        EvaluationInterrupted: Ctrl-C (a ``KeyboardInterrupt``); the finished episodes are in
            ``records_path``.
    """
    if int(n_workers) < 1:
        raise ValueError(f"n_workers must be >= 1, got {n_workers}")
    if int(seed) < 0:
        raise ValueError(f"seed must be >= 0, got {seed}")
    if n_episodes is not None and int(n_episodes) < 1:
        raise ValueError(f"n_episodes must be >= 1 or None, got {n_episodes}")
    if agent_name is None:
        agent_name = _default_agent_name(agent)
    env_args: dict[str, Any] = dict(env_kwargs or {})
    if isinstance(agent, str) and agent == "classic":
        env_args.setdefault("expose_pose", True)  # the classic agent plans on the estimated pose
    agent = resolve_agent(agent)
    settings = {
        "odometer": _describe(odometer),
        "deterministic": bool(deterministic),
        "env": _describe(env_args),
    }
    env_args.update(
        preset=preset, split=split, seed=int(seed), localization=localization, odometer=odometer
    )
    labels = {
        "agent_name": agent_name,
        "preset": preset,
        "split": split,
        "localization": localization,
    }
    from tqdm.auto import tqdm

    # with workers, this process only counts the split's episodes: no odometer, no torch here
    parallel = int(n_workers) > 1
    env = _make_env(_counting_args(env_args) if parallel else env_args)
    try:
        size = _split_size(env)
        n = size if n_episodes is None else int(n_episodes)
        if n > size:
            raise ValueError(f"n_episodes={n} but split {split!r} has only {size} episodes")
        store = _RecordsFile(records_path, labels, int(seed), settings, resume)
        todo = [i for i in range(n) if i not in store.kept]
        resumed = n - len(todo)
        if resumed and progress:
            print(f"resuming from {store.path}: {resumed} of {n} episodes already there",
                  file=sys.stderr, flush=True)
        workers = min(int(n_workers), max(len(todo), 1))
        with tqdm(total=n, initial=resumed, desc=f"eval {agent_name}", disable=not progress) as bar:
            def keep(rec: EpisodeRecord) -> None:
                store.keep(rec)
                bar.update(1)

            try:
                if todo and workers == 1:
                    if parallel:  # one episode left: play it here
                        env.close()
                        env = None
                        env = _make_env(env_args)
                    runner = make_runner(agent, env, deterministic, device=device)
                    for i in todo:
                        rec = run_episode(
                            env,
                            runner,
                            i,
                            seed,
                            record_shortest_path=record_shortest_path,
                            **labels,
                        )
                        keep(rec)
                elif todo:
                    env.close()
                    env = None
                    _evaluate_parallel(
                        agent,
                        env_args,
                        todo,
                        workers,
                        seed,
                        deterministic,
                        labels,
                        record_shortest_path,
                        device,
                        keep,
                    )
            except KeyboardInterrupt:
                kept = sum(1 for i in range(n) if i in store.kept)
                raise EvaluationInterrupted(kept, n, store.path) from None
    finally:
        if env is not None:
            env.close()
    if store.path is not None:
        write_records(store.path, store.sorted())
    records = [store.kept[i] for i in range(n)]
    return EvaluationResult(
        records=records,
        aggregate=_metrics.aggregate(records, n_boot=n_boot, seed=seed),
        agent_name=agent_name,
        preset=preset,
        split=split,
        localization=localization,
        seed=int(seed),
        extra={"resumed": resumed},
    )


def _evaluate_parallel(
    agent: Any,
    env_args: dict[str, Any],
    indices: list[int],
    workers: int,
    seed: int,
    deterministic: bool,
    labels: dict[str, str],
    record_shortest_path: bool,
    device: str,
    keep: Callable[[EpisodeRecord], None],
) -> None:
    """Play ``indices`` in ``workers`` processes (each takes the next episode when it is free)."""
    with tempfile.TemporaryDirectory(prefix="sb3_egonav_eval_") as tmp:
        spec = agent
        if _is_sb3_model(agent):
            path = os.path.join(tmp, "model.zip")
            agent.save(path)
            cls = type(agent)
            spec = _SavedModel(path=path, cls=f"{cls.__module__}:{cls.__qualname__}")
        elif isinstance(agent, os.PathLike):
            spec = os.fspath(agent)
        jobs = [
            _Job(
                agent=spec,
                env_args=env_args,
                seed=int(seed),
                deterministic=deterministic,
                labels=labels,
                record_shortest_path=record_shortest_path,
                device=device,
            )
            for _ in range(workers)
        ]
        import pickle

        try:
            pickle.dumps(jobs[0])
        except Exception as exc:  # noqa: BLE001 - any pickling failure has the same remedy
            raise TypeError(
                f"the agent or env arguments cannot be sent to worker processes ({exc}); "
                "use n_workers=1, or pass a module-level factory function or class"
            ) from exc
        _run_parallel(jobs, indices, keep)
