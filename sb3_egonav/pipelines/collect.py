"""Collect egomotion datasets by unrolling an agent in the PointNav env (several processes).

Protocol (the paper's "Egomotion Dataset" section): unroll trajectories on each house of the
split (by default the shortest-path expert, taking a uniformly random motion action with
probability ``exploration`` (default 0.1), so the action mix resembles a navigating agent's;
the collection prints the mix it got), sample consecutive state pairs ``(t, t+1)`` uniformly from each
trajectory (``pairs_per_episode`` of them, by reservoir sampling), and balance the count across
houses (``pairs_per_scene`` each). STOP is never a sampled pair: when the agent would STOP,
the trajectory ends and a new episode starts.

Multi-step pairs (``gaps``, beyond the paper): a pair may instead span ``k > 1`` steps,
``(t, t+k)``, with the composite egomotion and the action code ``NO_ACTION`` (no single action
explains it); these train an odometer to register a frame against an older keyframe
(:class:`~sb3_egonav.odometry.keyframe.KeyframeOdometer`). Each pair's gap is drawn uniformly
from ``gaps`` (default ``(1,)``: the paper's consecutive pairs only).

Splits: ``train`` (train houses), ``val-seen`` (train houses, disjoint episodes: train uses the
even-indexed episodes of each house, val-seen the odd ones, and independent random streams),
``val-unseen`` (val houses). Each house's pairs go to one shard (or several, of at most
``shard_size`` pairs), written atomically by the worker; the manifest is rewritten after each
shard, so an interrupted collection resumes where it stopped.

Backends: the shards are collected in this process, in ``n_workers`` local processes, or with
``backend="ray"`` in ``n_workers`` Ray actors (on one machine or a cluster: ``ray_address``); the
shards are the same whatever the backend. The workers write the shards and this process writes
the manifest, so on a cluster ``out_dir`` must be on a filesystem every node sees at the same
path. An actor that dies has its shard collected again by a fresh one; no shard is lost or
entered twice.

Each shard is a task of the rollout engine (:mod:`sb3_egonav.rollout`): its random stream is
``derive_seed(seed, (split code, house index, part))``, so the shards do not depend on the number
of workers, and its trajectories are played by the engine's episode loop. Command line::

    sb3-egonav collect-egomotion OUT_DIR --preset noisy --pairs-per-scene 1000 [--ray [ADDRESS]]
"""

from __future__ import annotations

import functools
import json
import os
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field, fields
from pathlib import Path
from typing import Any

import numpy as np

from sb3_egonav.actions import MOVE_FORWARD, NO_ACTION, STOP, TURN_LEFT, TURN_RIGHT
from sb3_egonav.envs.config import ODOMETER_FRAME_KEY, resolve_config
from sb3_egonav.geometry import egomotion
from sb3_egonav.make import make_env
from sb3_egonav.odometry.dataset import (
    DEPTH_ENCODINGS,
    PAIR_KINDS,
    SPLITS,
    ResumableSplit,
    ShardPlan,
    encode_depth,
    write_shard,
)
from sb3_egonav.rollout.agents import is_model_path, make_runner, resolve_agent
from sb3_egonav.rollout.loop import Step, play_episode
from sb3_egonav.rollout.pool import Backend, Task, backend_for
from sb3_egonav.scenes import scene_ids

__all__ = ["collect_egomotion", "CollectionConfig", "collect_splits", "ENV_SPLIT_OF"]

#: The backends of :func:`collect_egomotion`.
BACKENDS = ("local", "ray")
#: Env (house) split each dataset split is collected on.
ENV_SPLIT_OF = {"train": "train", "val-seen": "train", "val-unseen": "val"}
_SPLIT_CODE = {"train": 1, "val-seen": 2, "val-unseen": 3}
_MOTION_ACTIONS = np.array([MOVE_FORWARD, TURN_LEFT, TURN_RIGHT])
#: Distribution of the random exploration actions (forward-heavy: every random turn is later
#: undone by the agent's corrective turn, so uniform exploration would inflate the turn share).
_EXPLORATION_PROBS = np.array([0.7, 0.15, 0.15])
#: Episodes one task may run per requested pair before giving up (bounds the loop).
_MAX_EPISODES_PER_PAIR = 4


class _CallRunner:
    """An :class:`~sb3_egonav.rollout.agents.AgentRunner` around a memoryless ``obs -> action``."""

    stateful = False

    def __init__(self, fn: Callable[[Any], int]) -> None:
        self.fn = fn

    def reset(self, seed: int | None) -> None:
        """Nothing to reset."""

    def act(self, obs: Any) -> int:
        return int(self.fn(obs))


def _make_agent(agent: Any, env: Any) -> Any:
    """The :class:`~sb3_egonav.rollout.agents.AgentRunner` of the agent specification: the
    expert and the random agent as functions of nothing but the env; models, model files,
    ``"pretrained:<policy>"`` and ``"classic"`` through the rollout engine's
    :func:`~sb3_egonav.rollout.agents.make_runner` (a recurrent policy keeps its memory across
    the episode and samples its actions, as in evaluation)."""
    if agent is None or agent == "expert":
        from sb3_egonav.agents import ShortestPathExpert

        expert = ShortestPathExpert(env)
        return _CallRunner(lambda obs: int(expert.act()))
    if agent == "random":
        rng = np.random.default_rng(0)
        return _CallRunner(lambda obs: int(rng.choice(_MOTION_ACTIONS)))
    if callable(agent) and not isinstance(agent, type) and not hasattr(agent, "predict") \
            and not hasattr(agent, "act"):
        return _CallRunner(agent)
    try:
        runner = make_runner(agent, env, deterministic=False)
    except TypeError:
        raise ValueError(
            f"unknown agent {agent!r}: use None/'expert', 'random', 'classic', 'pretrained:<policy>', "
            "a policy .zip, an SB3 model or a callable obs -> action"
        ) from None
    runner.stateful = True
    return runner


class _ExploringAgent:
    """The agent of a collected trajectory (an :class:`~sb3_egonav.rollout.agents.AgentRunner`):
    with probability ``exploration`` a random motion action, else the policy's; with
    ``walk_share`` > 0, each trajectory is instead the blind collision walk with that
    probability. The shard's random stream ``rng`` runs on across episodes."""

    def __init__(self, policy: Any, exploration: float, rng: np.random.Generator,
                 walk_share: float = 0.0) -> None:
        from sb3_egonav.agents import CollisionWalker

        self.policy, self.exploration, self.rng = policy, float(exploration), rng
        self.walk_share, self.walking = float(walk_share), False
        self.walker = CollisionWalker()
        self.walker.rng = rng

    def reset(self, seed: int | None) -> None:
        """Draw whether this trajectory is a walk (only with ``walk_share`` > 0); reset the agent."""
        if self.walk_share > 0.0:
            self.walking = bool(self.rng.random() < self.walk_share)
            self.walker.reset()
        self.policy.reset(seed)

    def act(self, obs: Any) -> int:
        if self.walking:
            return self.walker.act()
        if self.rng.random() < self.exploration:
            if self.policy.stateful:  # a policy with memory still sees every step
                self.policy.act(obs)
            return int(self.rng.choice(_MOTION_ACTIONS, p=_EXPLORATION_PROBS))
        return self.policy.act(obs)


class _RenderSwitch:
    """Turn the env's rendering off while unrolling, and render observations at chosen poses.

    Rendering is nearly all the cost of an env step, and a dataset only needs the two frames of
    each sampled pair (about 1 in 7 steps), so collection renders only those, through the env's
    ``render_observations`` attribute and ``observation_at(pose)`` method (``PointNavEnv``'s).
    For an env without them :meth:`for_env` returns ``None`` and collection renders every step.
    """

    def __init__(self, base: Any) -> None:
        self.base = base

    @classmethod
    def for_env(cls, base: Any) -> _RenderSwitch | None:
        """A switch for the unwrapped env, or ``None`` if it offers no way to skip rendering."""
        if hasattr(base, "render_observations") and callable(getattr(base, "observation_at", None)):
            return cls(base)
        return None

    def off(self) -> None:
        """Stop rendering (observations then carry stale images; only poses are used)."""
        self.base.render_observations = False

    def on(self) -> None:
        """Render every observation again."""
        self.base.render_observations = True

    def observation_at(self, pose: np.ndarray) -> dict[str, Any]:
        """The observation (with sensor noise) the agent would get at ``pose``."""
        return self.base.observation_at(pose)


class _Pairs:
    """The pairs of one shard, filled trajectory by trajectory."""

    def __init__(self, n: int, h: int, w: int, use_rgb: bool) -> None:
        self.d_src = np.empty((n, 1, h, w), dtype=np.float32)
        self.d_tgt = np.empty_like(self.d_src)
        self.r_src = np.empty((n, 3, h, w), dtype=np.uint8) if use_rgb else None
        self.r_tgt = np.empty_like(self.r_src) if use_rgb else None
        self.act = np.empty(n, dtype=np.int8)
        self.ego = np.empty((n, 4), dtype=np.float32)
        self.col = np.empty(n, dtype=bool)
        self.steps = np.empty(n, dtype=np.int32)
        self.ep_ids: list[str] = []
        self.filled = 0

    def add(self, rec: tuple[Any, ...], episode_id: str) -> None:
        """Add one pair ``(depth_src, depth_tgt, rgb_src, rgb_tgt, action, egomotion,
        collided, step)`` of episode ``episode_id``."""
        i = self.filled
        self.d_src[i], self.d_tgt[i] = rec[0], rec[1]
        if self.r_src is not None:
            self.r_src[i], self.r_tgt[i] = rec[2], rec[3]
        self.act[i], self.ego[i], self.col[i], self.steps[i] = rec[4], rec[5], rec[6], rec[7]
        self.ep_ids.append(episode_id)
        self.filled += 1

    def arrays(self, scene: str, key: Any, lo: float, hi: float, enc: str) -> dict[str, np.ndarray]:
        """The shard's arrays (depth encoded)."""
        arrays: dict[str, np.ndarray] = {
            "depth_src": encode_depth(self.d_src, lo, hi, enc),
            "depth_tgt": encode_depth(self.d_tgt, lo, hi, enc),
            "action": self.act,
            "egomotion": self.ego,
            "collided": self.col,
            "scene_id": np.array([scene] * len(self.act)),
            "episode_id": np.array(self.ep_ids),
            "step": self.steps,
            "meta": np.array(json.dumps(key, sort_keys=True)),
        }
        if self.r_src is not None:
            arrays["rgb_src"], arrays["rgb_tgt"] = self.r_src, self.r_tgt
        return arrays


def _is_blind(agent: Any) -> bool:
    """Whether ``agent`` reads no camera (the expert, the random walk): its trajectories need
    only poses, and its pairs can be rendered afterwards."""
    return agent is None or (isinstance(agent, str) and agent in ("expert", "random"))


class _Collector:
    """Holds one env (per worker process) and collects shards."""

    def __init__(self, preset: str, env_split: str, agent: Any, overrides: dict[str, Any]) -> None:
        self.env = make_env(preset, env_split, **overrides)
        self.base = self.env.unwrapped
        self.policy = _make_agent(agent, self.env)
        # render only the sampled pairs when the env allows it and the agent is blind
        blind = _is_blind(agent)
        self.render_switch = _RenderSwitch.for_env(self.base) if blind else None
        self.fast = self.render_switch is not None
        # with an odometer camera the pairs are that camera's frames (the agent reads its own)
        self.record_odometer = getattr(self.base, "odometer_camera", None) is not None
        contract = self.base.odometer_contract() if self.record_odometer else self.base.sensor_contract()
        self.contract = dict(contract)  # stored in the manifest (JSON)
        self.by_scene: dict[str, list[Any]] = {}
        for ep in self.base.episodes:
            self.by_scene.setdefault(ep.scene_id, []).append(ep)

    def _trajectory_slow(
        self, agent: _ExploringAgent, reset: dict[str, Any], want: int, rng: np.random.Generator
    ) -> list[Any]:
        """Unroll one trajectory, rendering every step; reservoir-sample ``want`` pairs."""
        res: list[Any] = []
        last: list[dict[str, Any]] = []  # the odometer camera's frame before the step

        def start(obs: Any, info: dict[str, Any]) -> None:
            if self.record_odometer:
                last.append(info[ODOMETER_FRAME_KEY])

        def keep(step: Step) -> None:
            src_frame = tgt_frame = None
            if self.record_odometer:
                src_frame, tgt_frame = last[-1], step.info[ODOMETER_FRAME_KEY]
                last[-1] = tgt_frame
            slot = None
            if len(res) < want:
                slot = len(res)
                res.append(None)
            else:
                j = int(rng.integers(step.t + 1))
                if j < want:
                    slot = j
            if slot is not None:
                obs, nobs, info = step.obs, step.next_obs, step.info
                if src_frame is not None:
                    obs, nobs = src_frame, tgt_frame
                res[slot] = (
                    np.array(obs["depth"]),
                    np.array(nobs["depth"]),
                    None if obs.get("rgb") is None else np.array(obs["rgb"]),
                    None if nobs.get("rgb") is None else np.array(nobs["rgb"]),
                    step.action,
                    np.asarray(info["egomotion"], dtype=np.float32),
                    bool(info["collided"]),
                    step.t,
                )

        end = play_episode(self.env, agent, **reset, on_reset=start, on_step=keep, stop_action=STOP)
        return [*res, end.steps]

    def _trajectory_fast(
        self,
        agent: _ExploringAgent,
        reset: dict[str, Any],
        want: int,
        rng: np.random.Generator,
        gaps: Sequence[int] = (1,),
    ) -> list[Any]:
        """Unroll one trajectory without rendering, then render only the sampled pairs.

        Uses :class:`_RenderSwitch` (rendering off while stepping, observations at poses). A pair
        starting at step ``t`` spans a gap drawn from ``gaps`` (cut at the trajectory's end).
        """
        switch = self.render_switch
        assert switch is not None
        poses: list[np.ndarray] = []
        steps: list[tuple[int, np.ndarray, bool]] = []

        def start(obs: Any, info: dict[str, Any]) -> None:  # the reset's frame is rendered
            poses.append(np.asarray(self.base.pose, dtype=np.float64))
            switch.off()

        def keep(step: Step) -> None:
            info = step.info
            poses.append(np.asarray(info["pose"], dtype=np.float64))
            steps.append((step.action, np.asarray(info["egomotion"], dtype=np.float32), bool(info["collided"])))

        try:
            play_episode(self.env, agent, **reset, on_reset=start, on_step=keep, stop_action=STOP)
        finally:
            switch.on()
        return [*self._render_pairs(poses, steps, want, rng, gaps), len(steps)]

    def _render_pairs(
        self,
        poses: list[np.ndarray],
        steps: list[tuple[int, np.ndarray, bool]],
        want: int,
        rng: np.random.Generator,
        gaps: Sequence[int],
    ) -> list[Any]:
        """Sample ``want`` pairs of an unrolled trajectory and render their two frames."""
        switch = self.render_switch
        assert switch is not None
        chosen = np.sort(rng.choice(len(steps), size=min(want, len(steps)), replace=False))
        res: list[Any] = []
        for t in chosen.tolist():
            k = 1 if len(gaps) == 1 and gaps[0] == 1 else int(gaps[int(rng.integers(len(gaps)))])
            k = min(k, len(steps) - t)
            src = switch.observation_at(poses[t])
            tgt = switch.observation_at(poses[t + k])
            if k == 1:
                a, ego, col = steps[t]
            else:
                a = NO_ACTION
                ego = np.asarray(egomotion(poses[t][:3], poses[t + k][:3]), dtype=np.float32)
                col = any(c for _a, _e, c in steps[t : t + k])
            res.append((src["depth"], tgt["depth"], src.get("rgb"), tgt.get("rgb"), a, ego, col, t))
        return res

    def __call__(self, task: Task) -> dict[str, Any]:
        """A rollout task: one shard (payload: the shard's settings, seed: its stream)."""
        return self.collect({**task.payload, "seed": task.seed})

    def collect(self, task: dict[str, Any]) -> dict[str, Any]:
        """Collect one shard (one house's pairs, or part of them) and write it."""
        rng = np.random.default_rng(task["seed"])
        scene = task["scene_id"]
        eps = self.by_scene.get(scene)
        if not eps:
            raise ValueError(f"scene {scene!r} has no episodes in this env split")
        parity = task["episode_parity"]
        if parity is not None and len(eps) > 1:
            eps = eps[parity::2]
        gaps = task.get("gaps", (1,))
        if not self.fast and gaps != (1,):
            raise ValueError("multi-step pairs (gaps > 1) need a blind agent ('expert' or 'random')")
        n, k = int(task["n_pairs"]), int(task["pairs_per_episode"])
        c = self.contract
        pairs = _Pairs(n, int(c["height"]), int(c["width"]), bool(task["rgb"]))
        n_episodes, n_steps = 0, 0
        order = rng.permutation(len(eps))
        max_episodes = _MAX_EPISODES_PER_PAIR * n + 10
        agent = _ExploringAgent(self.policy, float(task["exploration"]), rng, float(task.get("walk_share", 0.0)))
        while pairs.filled < n:
            if n_episodes >= max_episodes:
                raise RuntimeError(
                    f"scene {scene}: only {pairs.filled} of {n} pairs after {n_episodes} episodes "
                    "(trajectories too short? lower pairs_per_episode or raise exploration)"
                )
            ep = eps[order[n_episodes % len(eps)]]
            reset = {"seed": int(rng.integers(2**31)) if n_episodes == 0 else None, "options": {"episode": ep}}
            if self.policy.stateful:  # a sampling policy: its draws from the shard's stream
                reset["agent_seed"] = int(rng.integers(2**31))
            n_episodes += 1
            want = min(k, n - pairs.filled)
            if self.fast:
                res = self._trajectory_fast(agent, reset, want, rng, gaps)
            else:
                res = self._trajectory_slow(agent, reset, want, rng)
            n_steps += res.pop()
            for rec in res:
                pairs.add(rec, str(ep.episode_id))
        arrays = pairs.arrays(scene, task["key"], float(c["min_depth"]), float(c["max_depth"]),
                              task["depth_encoding"])
        rec = write_shard(Path(task["path"]), arrays)
        small = {k2: arrays[k2] for k2 in ("action", "collided", "scene_id")}
        return {
            "record": rec,
            "arrays": small,
            "n_steps": n_steps,
            "n_episodes": n_episodes,
            "contract": self.contract,
        }


def _start_collector(preset: str, env_split: str, agent: Any, overrides: dict[str, Any]) -> _Collector:
    """The rollout worker of a collection (in this process or a worker process)."""
    import sys

    if "torch" in sys.modules:  # an SB3 agent: one thread per worker process
        sys.modules["torch"].set_num_threads(1)
    return _Collector(preset, env_split, agent, overrides)


@dataclass
class CollectionConfig:
    """The settings of :func:`collect_egomotion`.

    Attributes:
        out_dir: Dataset root; the split goes to ``out_dir/<split>/``.
        preset: Env preset (noiseless ``habitat2019``, ``noisy``, challenge presets).
        split: ``"train"``, ``"val-seen"`` or ``"val-unseen"``.
        pairs_per_scene: Pairs per house.
        n_workers: Worker processes (``0`` or ``1``: collect in this process), or Ray actors.
        exploration: Probability of a uniformly random motion action instead of the agent's.
        agent: ``None`` / ``"expert"`` (shortest-path expert), ``"random"``, ``"classic"``,
            ``"pretrained:<policy>"``, a policy ``.zip`` (it acts on the env's GT point goal
            with its memory and sampled actions, as in evaluation), an SB3 model or a callable
            ``obs -> action``; with several workers it must be picklable (names and paths are).
        seed: Base seed (each shard's stream is derived from it, the split and the house).
        pairs_per_episode: Pairs sampled from each trajectory (the paper: ~8).
        scenes: House ids to use, or an int ``n`` for the first ``n`` houses of the env split
            (default: all).
        env_split: Env split to take houses and episodes from (default: ``train`` for
            ``train`` / ``val-seen``, ``val`` for ``val-unseen``).
        depth_encoding: ``"uint16_mm"`` or ``"float16"``.
        shard_size: Maximum pairs per shard.
        progress: Show a tqdm progress bar and print the action distribution.
        gaps: Step gaps of the pairs, each pair's drawn uniformly from this list (repeat a value
            to weight it): ``1`` a consecutive pair, ``k > 1`` a pair ``(t, t+k)`` stored with
            action ``NO_ACTION`` and the composite egomotion (for keyframe odometers; needs a
            blind agent, ``None`` / ``"expert"`` / ``"random"``).
        walk_share: Share of the trajectories that are a blind walk colliding often
            (:class:`~sb3_egonav.agents.CollisionWalker`: forward runs with turns, never STOP)
            instead of the agent's: pairs where moves are blocked or slide along walls, as in
            early learned policies' paths (default 0: the agent's trajectories only).
        env_overrides: Env configuration overrides (``width``, ``height``, ``rgb``, ...);
            ``odometer_width`` / ``odometer_height`` record the pairs through a camera of that
            size while a policy agent reads the camera it was trained on (pairs along a 64x36
            policy's own paths for a 128x72 odometer).
        backend: ``"local"`` (this process, or ``n_workers`` local processes) or ``"ray"``
            (``n_workers`` Ray actors, at least one; the same shards). On a cluster ``out_dir``
            must be on a filesystem every node sees at the same path, and ``agent`` a name or
            an object every node can rebuild.
        ray_address: for ``"ray"``: the cluster to join (``"HOST:PORT"`` or ``"auto"``; default:
            the Ray instance of this process, else a new local one).

    Raises:
        ValueError: Bad settings (an unknown backend, ``ray_address`` without ``"ray"``; the
            others are checked by :func:`collect_egomotion` before anything is written).
    """

    out_dir: str | os.PathLike[str]
    preset: str = "habitat2019"
    split: str = "train"
    pairs_per_scene: int = 1000
    n_workers: int = 2
    exploration: float = 0.1
    agent: Any = None
    seed: int = 0
    pairs_per_episode: int = 8
    scenes: Sequence[str] | int | None = None
    env_split: str | None = None
    depth_encoding: str = "uint16_mm"
    shard_size: int = 2000
    progress: bool = True
    gaps: Sequence[int] = (1,)
    walk_share: float = 0.0
    env_overrides: dict[str, Any] = field(default_factory=dict)
    backend: str = "local"
    ray_address: str | None = None

    def __post_init__(self) -> None:
        if self.backend not in BACKENDS:
            raise ValueError(f"unknown backend {self.backend!r}; choose one of {BACKENDS}")
        if self.ray_address is not None and self.backend != "ray":
            raise ValueError(f"ray_address is only used with backend='ray', not {self.backend!r}")
        if not (isinstance(self.walk_share, (int, float)) and 0.0 <= self.walk_share <= 1.0):
            raise ValueError(f"walk_share must be in [0, 1], got {self.walk_share!r}")


def _backend(c: CollectionConfig) -> Backend:
    """The rollout backend of a collection."""
    if c.backend == "ray":
        from sb3_egonav.rollout.ray_backend import RayBackend  # ray: an optional extra

        return RayBackend(max(1, int(c.n_workers)), address=c.ray_address)
    # spawn (not fork) processes: pybullet clients and torch threads do not survive a fork
    return backend_for(c.n_workers)


def collect_egomotion(*args: Any, **kwargs: Any) -> Path:
    """Collect (or resume collecting) one split of an egomotion dataset.

    Args:
        *args: the fields of :class:`CollectionConfig` in order, or one :class:`CollectionConfig`.
        **kwargs: fields of :class:`CollectionConfig` (``out_dir``, ``preset``,
            ``split``, ``pairs_per_scene``, ``n_workers``, ``seed``, ``backend``, ...; any other keyword is an
            env configuration override such as ``width``).

    Returns:
        The split directory.

    Raises:
        ValueError: Bad arguments, or an existing split collected with other settings.
    """
    if len(args) == 1 and not kwargs and isinstance(args[0], CollectionConfig):
        c = args[0]
    else:
        names = {f.name for f in fields(CollectionConfig)}
        overrides = {**kwargs.pop("env_overrides", {}), **{k: kwargs.pop(k) for k in list(kwargs) if k not in names}}
        c = CollectionConfig(*args, **kwargs, env_overrides=overrides)
    out_dir, preset, split, pairs_per_scene = c.out_dir, c.preset, c.split, c.pairs_per_scene
    exploration, agent, seed, pairs_per_episode, scenes = c.exploration, c.agent, c.seed, c.pairs_per_episode, c.scenes
    env_split, depth_encoding, shard_size, progress, gaps = c.env_split, c.depth_encoding, c.shard_size, c.progress, c.gaps
    env_overrides = dict(c.env_overrides)
    gap_list = _check_arguments(split, depth_encoding, pairs_per_scene, pairs_per_episode, shard_size,
                                exploration, gaps, agent, env_overrides)
    env_split = env_split or ENV_SPLIT_OF[split]
    cfg = resolve_config(preset, **env_overrides)
    _check_agent_fits(agent, preset, env_split, env_overrides)
    if scenes is None or isinstance(scenes, int):
        scene_list = list(scene_ids(env_split, scenes))
    else:
        scene_list = [str(s) for s in scenes]
    if not scene_list:
        raise ValueError(f"no scenes to collect in env split {env_split!r}")
    split_dir = Path(out_dir) / split
    split_dir.mkdir(parents=True, exist_ok=True)
    settings = {
        "preset": preset,
        "env_split": env_split,
        "env_overrides": {k: env_overrides[k] for k in sorted(env_overrides)},
        "pairs_per_scene": int(pairs_per_scene),
        "pairs_per_episode": int(pairs_per_episode),
        "exploration": float(exploration),
        "agent": agent if (agent is None or isinstance(agent, str)) else repr(type(agent).__name__),
        "seed": int(seed),
        "scenes": scene_list,
        "depth_encoding": depth_encoding,
        "shard_size": int(shard_size),
        "rgb": bool(cfg.rgb),
    }
    if gap_list != [1]:  # absent for consecutive pairs, so older datasets still resume
        settings["gaps"] = gap_list
    if c.walk_share:  # likewise absent without walks
        settings["walk_share"] = float(c.walk_share)
    settings = json.loads(json.dumps(settings))
    # absolute shard paths: a Ray actor's working directory may be another one
    tasks = _shard_tasks(split, split_dir.absolute(), scene_list, settings, gap_list)
    man = ResumableSplit(split_dir, split, preset, {"forward_step": cfg.forward_step, "turn_angle": cfg.turn_angle},
                         settings, [ShardPlan(Path(t.payload["path"]), t.payload["key"], t.payload["n_pairs"])
                                    for t in tasks], bool(cfg.rgb))
    todo = [tasks[i] for i in man.missing]
    from tqdm.auto import tqdm

    total = sum(t.payload["n_pairs"] for t in tasks)
    done_pairs = total - sum(t.payload["n_pairs"] for t in todo)
    with tqdm(total=total, initial=done_pairs, disable=not progress, unit="pair",
              desc=f"egomotion {split}") as bar:
        t0 = time.perf_counter()

        def handle(task: Task, result: dict[str, Any]) -> None:
            man.add(result["record"], result["arrays"], result["contract"], result["n_steps"])
            bar.update(result["record"]["n"])

        factory = functools.partial(_start_collector, preset, env_split, agent, dict(env_overrides))
        _backend(c).run(todo, factory, handle)
    elapsed = time.perf_counter() - t0
    manifest = man.finish(elapsed)
    if progress:
        _print_summary(split, manifest, len(scene_list), elapsed)
    return split_dir


def _check_agent_fits(agent: Any, preset: str, env_split: str, env_overrides: dict[str, Any]) -> None:
    """Refuse an agent named by a string that is unknown, a missing file or a policy for another
    camera (:func:`~sb3_egonav.rollout.agents.check_observation_space`, on one env bound here)
    before any worker starts or anything is written."""
    if not isinstance(agent, (str, os.PathLike)) or agent in ("expert", "random"):
        return
    if not is_model_path(resolve_agent(agent)):  # "classic": its libraries are there
        return
    env = make_env(preset, env_split, **env_overrides)
    try:
        make_runner(agent, env, deterministic=False, device="cpu")
    finally:
        env.close()


def _check_arguments(
    split: str, depth_encoding: str, pairs_per_scene: int, pairs_per_episode: int, shard_size: int,
    exploration: float, gaps: Sequence[int], agent: Any, env_overrides: dict[str, Any],
) -> list[int]:
    """Raise ``ValueError`` on bad :func:`collect_egomotion` arguments; return the gaps."""
    if split not in SPLITS:
        raise ValueError(f"unknown split {split!r}; choose one of {SPLITS}")
    if depth_encoding not in DEPTH_ENCODINGS:
        raise ValueError(f"unknown depth encoding {depth_encoding!r}; choose one of {DEPTH_ENCODINGS}")
    if pairs_per_scene < 1 or pairs_per_episode < 1 or shard_size < 1:
        raise ValueError("pairs_per_scene, pairs_per_episode and shard_size must be >= 1")
    if not 0.0 <= exploration <= 1.0:
        raise ValueError(f"exploration must be in [0, 1], got {exploration}")
    gap_list = [int(g) for g in gaps]
    if not gap_list or any(g < 1 or g != float(h) for g, h in zip(gap_list, gaps)):
        raise ValueError(f"gaps must be a non-empty list of integers >= 1, got {list(gaps)!r}")
    if max(gap_list) > 1 and not _is_blind(agent):
        raise ValueError("multi-step pairs (gaps > 1) need a blind agent: None, 'expert' or 'random'")
    for bad in ("localization", "odometer", "seed", "split"):
        if bad in env_overrides:
            raise ValueError(f"{bad!r} is not an env override for collection")
    if {"odometer_width", "odometer_height"} & set(env_overrides) and _is_blind(agent):
        raise ValueError("odometer_width / odometer_height record the pairs through a camera of their own "
                         "beside the one a policy agent reads; a blind agent ('expert', 'random') reads no "
                         "camera: set the recorded camera's width / height instead")
    return gap_list


def _shard_tasks(
    split: str, split_dir: Path, scene_list: list[str], settings: dict[str, Any], gap_list: list[int]
) -> list[Task]:
    """One rollout task per shard: house ``si``'s part ``part``, its stream
    ``derive_seed(seed, (split code, si, part))`` (the engine's one rule)."""
    pairs_per_scene, shard_size = settings["pairs_per_scene"], settings["shard_size"]
    parity = None if split == "val-unseen" else (0 if split == "train" else 1)
    tasks: list[Task] = []
    for si, scene in enumerate(scene_list):
        for part, start in enumerate(range(0, pairs_per_scene, shard_size)):
            payload = {
                "scene_id": scene,
                "n_pairs": min(shard_size, pairs_per_scene - start),
                "pairs_per_episode": settings["pairs_per_episode"],
                "exploration": settings["exploration"],
                "episode_parity": parity,
                "depth_encoding": settings["depth_encoding"],
                "rgb": settings["rgb"],
                "path": str(split_dir / f"shard-{si:04d}-{part:02d}.npz"),
                "key": {"scene_id": scene, "part": part, "settings": settings},
                "gaps": tuple(gap_list),
                "walk_share": settings.get("walk_share", 0.0),
            }
            tasks.append(Task.derived(settings["seed"], (_SPLIT_CODE[split], si, part), payload))
    return tasks


def _print_summary(split: str, manifest: dict[str, Any], n_scenes: int, elapsed: float) -> None:
    counts = manifest["action_counts"]
    n = max(1, manifest["n_pairs"])
    dist = ", ".join(
        f"{a} {100.0 * counts.get(a, 0) / n:.1f}%"
        for a in PAIR_KINDS
        if a != "STOP" and (a in ("MOVE_FORWARD", "TURN_LEFT", "TURN_RIGHT") or counts.get(a, 0))
    )
    print(
        f"{split}: {manifest['n_pairs']} pairs from {n_scenes} houses in "
        f"{elapsed:.1f} s; actions: {dist}; collisions {100.0 * manifest['n_collisions'] / n:.1f}%"
    )


def collect_splits(
    out_dir: str | os.PathLike[str],
    preset: str = "habitat2019",
    pairs_per_scene: int = 1000,
    val_pairs_per_scene: int | None = None,
    splits: Sequence[str] = SPLITS,
    train_gaps: Sequence[int] = (1,),
    train_walk_share: float = 0.0,
    **kwargs: Any,
) -> Path:
    """Collect ``train``, ``val-seen`` and ``val-unseen`` (see :func:`collect_egomotion`).

    Args:
        out_dir: Dataset root.
        preset: Env preset.
        pairs_per_scene: Pairs per house of the train split.
        val_pairs_per_scene: Pairs per house of the val splits (default: a fifth of train's).
        splits: Which splits to collect.
        train_gaps: ``gaps`` of the train split (the val splits keep consecutive pairs, so
            their per-step errors compare with any other odometer's).
        train_walk_share: ``walk_share`` of the train split (the val splits keep the agent's
            trajectories, for the same reason).
        **kwargs: Further :func:`collect_egomotion` arguments (shared by all splits, e.g.
            ``n_workers``, ``backend="ray"``, ``ray_address``; pass ``scenes`` / ``env_split``
            only when collecting a single split).

    Returns:
        ``out_dir`` as a :class:`~pathlib.Path`.
    """
    val_n = val_pairs_per_scene or max(1, pairs_per_scene // 5)
    for split in splits:
        n = pairs_per_scene if split == "train" else val_n
        train = split == "train"
        collect_egomotion(out_dir, preset=preset, split=split, pairs_per_scene=n, gaps=train_gaps if train else (1,),
                          walk_share=train_walk_share if train else 0.0, **kwargs)
    return Path(out_dir)
