"""Run any agent on an episode split and collect per-episode records and aggregate metrics.

Every agent sees the same episodes with the same seeds: episode ``i`` of the split is played after
``env.reset(seed=episode_seed(seed, i), options={"episode_index": i})``. The episodes are played
by the rollout engine (:mod:`sb3_egonav.rollout`): one task per episode, in this process or, with
``n_workers > 1``, in worker processes (``spawn`` context) that each build their own env with
:func:`sb3_egonav.make_env` and take the next episode whenever they are free; records are merged
back in episode order, so the result does not depend on the number of workers. Scripts that use
workers need the usual ``if __name__ == "__main__":`` guard.

Agents accepted by :func:`evaluate` (and :func:`~sb3_egonav.rollout.agents.make_runner`, whose
docstring lists them): ``"expert"``, ``"random"``, ``"classic"``, ``"pretrained:<policy>"``, a
path to an SB3 ``.zip``, an SB3 model or any object with ``predict`` or ``act``, an agent class,
or a factory ``agent_factory(env) -> agent``. The strings are the same ones the
``sb3-egonav evaluate`` command takes (:data:`AGENT_HELP`, resolved by :func:`resolve_agent`).

Records are kept as they are made: with ``records_path``, each finished episode is appended to
the file (and flushed to disk) at once, also when workers play it. An interrupted evaluation
(Ctrl-C) raises :class:`EvaluationInterrupted` saying how many episodes were kept; calling
:func:`evaluate` again with the same arguments and ``records_path`` plays only the missing
episodes and returns exactly the result of an uninterrupted run (every episode's seeds depend
only on the evaluation seed and its index).
"""

from __future__ import annotations

import functools
import os
import pickle
import sys
import tempfile
from collections.abc import Callable, Mapping, Sequence
from dataclasses import KW_ONLY, dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np

from sb3_egonav import metrics as _metrics
from sb3_egonav.actions import check_stop_within
from sb3_egonav.evaluation.records import (
    EpisodeRecord,
    format_table,
    read_records,
    source_label,
    write_records,
)
from sb3_egonav.make import make_env
from sb3_egonav.rollout.agents import (
    AGENT_HELP,
    AGENT_SPEC,
    BUILTIN_AGENTS,
    AgentRunner,
    default_agent_name,
    loads_torch,
    make_runner,
    resolve_agent,
)
from sb3_egonav.rollout.loop import Step, play_episode, step_limit
from sb3_egonav.rollout.models import load_pretrained, load_sb3_model, portable_agent
from sb3_egonav.rollout.pool import InProcessBackend, LocalProcessBackend, Task, sigint_deferred
from sb3_egonav.rollout.seeding import agent_seed, episode_seed

__all__ = [
    "AGENT_HELP",
    "AGENT_SPEC",
    "EvaluationInterrupted",
    "EvaluationResult",
    "AgentRunner",
    "evaluate",
    "resolve_agent",
    "episode_seed",
    "make_runner",
    "load_pretrained",
    "load_sb3_model",
    "run_episode",
]


# --------------------------------------------------------------------------- episodes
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


class _Trace:
    """What a record keeps of an episode, taken from its reset and from every step."""

    def __init__(self, index: int) -> None:
        self.index = int(index)
        self.actions: list[int] = []
        self.collisions = 0

    def start(self, obs: Any, info: dict[str, Any]) -> None:
        self.start_pose = _pose3(info.get("start_pose", info.get("pose")), "start_pose")
        pose = _pose3(info.get("pose", self.start_pose), "pose")
        self.trajectory = [pose]
        self.estimated = [_estimate(info, pose)]
        self.goal = np.asarray(info.get("goal", ()), dtype=np.float64).ravel().tolist()
        self.episode_id = str(info.get("episode_id", self.index))
        self.scene_id = str(info.get("scene_id", ""))

    def step(self, step: Step) -> None:
        info = step.info
        self.actions.append(step.action)
        self.collisions += bool(info.get("collided", False))
        pose = _pose3(info["pose"], "pose")
        self.trajectory.append(pose)
        self.estimated.append(_estimate(info, pose))


def _estimate(info: Mapping[str, Any], pose: list[float]) -> list[float]:
    """The estimated pose of a step (the true ``pose`` when the env reports none)."""
    return _pose3(info["pose_estimate"], "pose_estimate") if "pose_estimate" in info else pose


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
    trace = _Trace(index)
    limit = step_limit(env)
    end = play_episode(
        env, runner, seed=ep_seed, options={"episode_index": int(index)},
        agent_seed=agent_seed(seed, index), max_steps=limit + 1, on_reset=trace.start,
        on_step=trace.step,
    )
    if end.cut:
        raise RuntimeError(
            f"episode {index} did not end within {limit + 1} steps: wrap the env in a TimeLimit"
        )
    if "metrics" not in end.info:
        raise RuntimeError(f"episode {index}: the env reported no info['metrics'] at episode end")
    return EpisodeRecord(
        episode_index=int(index),
        episode_id=trace.episode_id,
        scene_id=trace.scene_id,
        agent=agent_name,
        localization=localization,
        preset=preset,
        split=split,
        seed=ep_seed,
        metrics=_complete_metrics(end.info["metrics"], len(trace.actions), trace.collisions),
        trajectory=trace.trajectory,
        estimated_trajectory=trace.estimated,
        goal=trace.goal,
        start_pose=trace.start_pose,
        actions=trace.actions,
        shortest_path=(
            _shortest_path(env, trace.start_pose, trace.goal) if record_shortest_path else None
        ),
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
    """Everything a worker needs (picklable); the episodes come as tasks."""

    agent: Any  # "expert", "random", a model path, a class, a factory or a predict-object
    env_args: dict[str, Any]
    seed: int
    deterministic: bool
    labels: dict[str, str]
    record_shortest_path: bool
    device: str
    backend: str = "local"
    ray_address: str | None = None
    stop_within: float | None = None


def _make_env(env_args: Mapping[str, Any]) -> Any:
    """Build the evaluation env."""

    return make_env(**env_args)


def _counting_args(env_args: Mapping[str, Any]) -> dict[str, Any]:
    """Arguments of an env with the same episodes and nothing else to load (GT localization)."""
    args = {**env_args, "localization": "gt", "odometer": None}
    args.pop("privileged", None)
    return args


class _EpisodePlayer:
    """A worker of the evaluation: one env and the agent bound to it; a task is one episode
    (key ``(index,)``), its result the record as a plain dict."""

    def __init__(self, job: _Job, env: Any, owns_env: bool) -> None:
        self.job, self.env, self.owns_env = job, env, owns_env
        try:
            self.runner = make_runner(job.agent, env, job.deterministic, device=job.device,
                                      stop_within=job.stop_within)
        except BaseException:
            self.close()
            raise

    def __call__(self, task: Task) -> dict[str, Any]:
        (index,) = task.key
        job = self.job
        rec = run_episode(self.env, self.runner, index, job.seed,
                          record_shortest_path=job.record_shortest_path, **job.labels)
        return rec.to_dict()

    def close(self) -> None:
        if self.owns_env:
            self.env.close()


def _start_player(job: _Job) -> _EpisodePlayer:
    """The worker of a worker process: its own env (torch on one thread for a model file)."""
    if loads_torch(job.agent):
        import torch

        torch.set_num_threads(1)
    return _EpisodePlayer(job, _make_env(job.env_args), owns_env=True)


def _play_episodes(
    job: _Job, indices: list[int], workers: int, env: Any, keep: Callable[[Task, Any], None]
) -> None:
    """Play ``indices`` in this process (with ``env``) or in ``workers`` processes."""
    tasks = [Task.derived(job.seed, (i,)) for i in indices]
    if workers == 1 and job.backend == "local":
        InProcessBackend().run(tasks, lambda: _EpisodePlayer(job, env, owns_env=False), keep)
        return
    with tempfile.TemporaryDirectory(prefix="sb3_egonav_eval_") as tmp:
        job = replace(job, agent=portable_agent(job.agent, tmp))
        try:
            pickle.dumps(job)
        except Exception as exc:  # noqa: BLE001 - any pickling failure has the same remedy
            raise TypeError(
                f"the agent or env arguments cannot be sent to worker processes ({exc}); "
                "use n_workers=1, or pass a module-level factory function or class"
            ) from exc
        if job.backend == "ray":
            from sb3_egonav.rollout.ray_backend import RayBackend  # ray: an optional extra

            backend: Any = RayBackend(workers, address=job.ray_address)
        else:
            backend = LocalProcessBackend(workers)
        backend.run(tasks, functools.partial(_start_player, job), keep)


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
    each one is kept. Opening it (:meth:`open`) resumes from the records already there, after
    checking that they come from the same evaluation."""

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
        self.resume = bool(resume)
        self.kept: dict[int, EpisodeRecord] = {}

    def open(self) -> None:
        """Take the records of this evaluation already in the file, and rewrite it."""
        if self.path is None:
            return
        if self.resume and self.path.exists():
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
        """Add a finished episode (written to the file at once). Ctrl-C waits until it is both
        in the file and counted, so the interrupted run's message counts what the file holds."""
        rec.extra = {**rec.extra, "evaluation": self.settings}
        with sigint_deferred():
            if self.path is not None:
                write_records(self.path, [rec], append=True)
            self.kept[rec.episode_index] = rec

    def sorted(self) -> list[EpisodeRecord]:
        """Every kept record, in episode order."""
        return [self.kept[i] for i in sorted(self.kept)]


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


#: The backends of :func:`evaluate`.
BACKENDS = ("local", "ray")


@dataclass
class EvaluationConfig:
    """The settings of :func:`evaluate` (everything but the agent).

    Attributes:
        preset: env preset (``habitat2019``, ``noisy``, ``challenge2020``, ``challenge2021``).
        split: episode split (``train``, ``val``, ``test``, ``tiny``).
        localization: ``gt``, ``none``, ``dead_reckoning`` or ``ego``.
        odometer: odometer for ``localization="ego"`` (checkpoint path, ``"pretrained:<name>"``
            or object).
        n_episodes: how many episodes, from the start of the split; ``None``: all of them.
        seed: evaluation seed (env construction, and per-episode reset seeds).
        n_workers: worker processes or actors (1: in this process). With workers, an in-memory
            model is saved to a temporary ``.zip`` and reloaded in each worker; other objects
            must be picklable.
        records_path: if given, each finished episode is appended to this JSON-lines file at
            once (flushed to disk), so an interrupted evaluation keeps it; at the end the file is
            rewritten (atomically) in episode order. Records of the same evaluation already in it
            are reused (see ``resume``).
        progress: show a tqdm progress bar.
        deterministic: argmax actions for predict-style agents (SB3 models). The default samples
            from the policy, as habitat-baselines evaluates its agents: a recurrent policy acting
            greedily can lock into turning left and right forever (the docs' evaluation page has
            the measured difference). Sampling is seeded per episode, so results are
            reproducible.
        agent_name: row label (default: derived from the agent).
        env_kwargs: extra :func:`sb3_egonav.make_env` overrides (e.g. ``width``, ``height``).
        record_shortest_path: store the geodesic shortest path in each record.
        n_boot: bootstrap resamples for the confidence intervals.
        device: torch device for models loaded from a path.
        resume: reuse the episodes already in ``records_path`` (only those missing are played;
            the result is that of an uninterrupted run). ``False`` replaces the file.
        backend: ``"local"`` (this process, or ``n_workers`` local processes) or ``"ray"``
            (``n_workers`` Ray actors; the same records as the local backend). With ``"ray"`` on
            a cluster, give the agent as a name or a path that every node can read.
        ray_address: for ``"ray"``: the cluster to join (``"HOST:PORT"`` or ``"auto"``; default:
            the Ray instance of this process, else a new local one).
        stop_within: the stopping rule (:func:`~sb3_egonav.actions.check_stop_within`): a
            recurrent policy may STOP only while the goal distance it observes (the estimate,
            without GPS+Compass) is at most this many metres; kept in the records' settings.
            ``None``: the policy stops when it chooses.

    Raises:
        ValueError: bad ``n_episodes``/``n_workers``/``seed``/``stop_within`` or an unknown backend.
    """

    preset: str = "habitat2019"
    split: str = "val"
    localization: str = "gt"
    odometer: Any = None
    n_episodes: int | None = None
    seed: int = 0
    n_workers: int = 1
    records_path: str | os.PathLike[str] | None = None
    progress: bool = True
    deterministic: bool = False
    agent_name: str | None = None
    env_kwargs: Mapping[str, Any] | None = None
    _: KW_ONLY
    record_shortest_path: bool = True
    n_boot: int = 1000
    device: str = "auto"
    resume: bool = True
    backend: str = "local"
    ray_address: str | None = None
    stop_within: float | None = None

    def __post_init__(self) -> None:
        if int(self.n_workers) < 1:
            raise ValueError(f"n_workers must be >= 1, got {self.n_workers}")
        if int(self.seed) < 0:
            raise ValueError(f"seed must be >= 0, got {self.seed}")
        if self.n_episodes is not None and int(self.n_episodes) < 1:
            raise ValueError(f"n_episodes must be >= 1 or None, got {self.n_episodes}")
        if self.backend not in BACKENDS:
            raise ValueError(f"unknown backend {self.backend!r}; choose one of {BACKENDS}")
        if self.ray_address is not None and self.backend != "ray":
            raise ValueError(f"ray_address is only used with backend='ray', not {self.backend!r}")
        self.stop_within = check_stop_within(self.stop_within)
        if self.stop_within is not None and self.localization == "none":
            raise ValueError("stop_within needs a goal reading: with localization='none' the "
                             "observed goal is the one at the start, held fixed")


def evaluate(agent: Any, *args: Any, **kwargs: Any) -> EvaluationResult:
    """Evaluate an agent on the first ``n_episodes`` episodes of a split.

    Args:
        agent: ``"expert"``, ``"random"``, ``"classic"``, ``"pretrained:<policy>"``, a path to
            an SB3 ``.zip``, an SB3 model or predict-object, an agent class, or a factory
            ``agent_factory(env) -> agent`` (see the module docstring).
        *args: the fields of :class:`EvaluationConfig` in order, or one :class:`EvaluationConfig`.
        **kwargs: fields of :class:`EvaluationConfig` (``preset``, ``split``,
            ``localization``, ``odometer``, ``n_episodes``, ``seed``, ``n_workers``,
            ``records_path``, ``backend``, ...).

    Returns:
        An :class:`EvaluationResult` (``extra["resumed"]``: episodes taken from the file).

    Raises:
        ValueError: bad ``n_episodes``/``n_workers``/``seed``, an unknown agent name, more
            episodes than the split has, or a records file holding another evaluation's episodes.
        RuntimeError: a worker failed (its traceback is in the message).
        EvaluationInterrupted: Ctrl-C (a ``KeyboardInterrupt``); the finished episodes are in
            ``records_path``.
    """
    if len(args) == 1 and not kwargs and isinstance(args[0], EvaluationConfig):
        cfg = args[0]
    else:
        cfg = EvaluationConfig(*args, **kwargs)
    preset, split, localization, odometer, seed = cfg.preset, cfg.split, cfg.localization, cfg.odometer, cfg.seed
    agent_name, deterministic, device = cfg.agent_name, cfg.deterministic, cfg.device
    if str(device).startswith("cuda"):  # a GPU that is not there: an error before any worker starts
        from sb3_egonav.networks import resolve_device  # torch

        resolve_device(device)
    if agent_name is None:
        agent_name = default_agent_name(agent)
    if cfg.stop_within is not None and isinstance(agent, str) and agent in (*BUILTIN_AGENTS, "classic"):
        raise ValueError(f"stop_within applies to recurrent SB3 policies (it masks their STOP "
                         f"probability), not to the {agent} agent")
    env_args: dict[str, Any] = dict(cfg.env_kwargs or {})
    if isinstance(agent, str) and agent == "classic":
        env_args.setdefault("expose_pose", True)  # the classic agent plans on the estimated pose
    agent = resolve_agent(agent)
    settings = {
        "odometer": _describe(odometer),
        "deterministic": bool(deterministic),
        "env": _describe(env_args),
    }
    if cfg.stop_within is not None:  # records of runs without the rule keep their settings
        settings["stop_within"] = cfg.stop_within
    env_args.update(
        preset=preset, split=split, seed=int(seed), localization=localization, odometer=odometer
    )
    source = source_label(cfg.env_kwargs, split)  # your own scenes: the episode file or the scenes
    labels = {"agent_name": agent_name, "preset": preset, "split": source, "localization": localization}
    job = _Job(agent=agent, env_args=env_args, seed=int(seed), deterministic=deterministic,
               labels=labels, record_shortest_path=cfg.record_shortest_path, device=device,
               backend=cfg.backend, ray_address=cfg.ray_address, stop_within=cfg.stop_within)
    store, n, resumed = _evaluate_episodes(
        job, cfg.n_episodes, int(cfg.n_workers),
        _RecordsFile(cfg.records_path, labels, int(seed), settings, cfg.resume), cfg.progress,
    )
    records = [store.kept[i] for i in range(n)]
    return EvaluationResult(
        records=records,
        aggregate=_metrics.aggregate(records, n_boot=cfg.n_boot, seed=seed),
        agent_name=agent_name,
        preset=preset,
        split=source,
        localization=localization,
        seed=int(seed),
        extra={"resumed": resumed},
    )


def _evaluate_episodes(
    job: _Job, n_episodes: int | None, n_workers: int, store: _RecordsFile, progress: bool
) -> tuple[_RecordsFile, int, int]:
    """Play the episodes ``store`` lacks; return it, the episode count and how many it had."""
    from tqdm.auto import tqdm

    # with workers, this process only counts the split's episodes: no odometer, no torch here
    parallel = n_workers > 1
    env = _make_env(_counting_args(job.env_args) if parallel else job.env_args)
    try:
        size = _split_size(env)
        n = size if n_episodes is None else int(n_episodes)
        if n > size:
            raise ValueError(f"n_episodes={n} but split {job.labels['split']!r} has only {size} episodes")
        store.open()
        todo = [i for i in range(n) if i not in store.kept]
        resumed = n - len(todo)
        if resumed and progress:
            print(f"resuming from {store.path}: {resumed} of {n} episodes already there",
                  file=sys.stderr, flush=True)
        workers = min(n_workers, max(len(todo), 1))
        if parallel and todo:  # workers build their own envs; one episode left is played here
            env.close()
            env = None
            env = _make_env(job.env_args) if workers == 1 else None
        with tqdm(total=n, initial=resumed, desc=f"eval {job.labels['agent_name']}",
                  disable=not progress) as bar:
            def keep(task: Task, result: Any) -> None:
                store.keep(EpisodeRecord.from_dict(result))
                bar.update(1)

            try:
                _play_episodes(job, todo, workers, env, keep)
            except KeyboardInterrupt:
                kept = sum(1 for i in range(n) if i in store.kept)
                raise EvaluationInterrupted(kept, n, store.path) from None
    finally:
        if env is not None:
            env.close()
    if store.path is not None:
        write_records(store.path, store.sorted())
    return store, n, resumed
