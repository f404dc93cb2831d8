"""Collect egomotion datasets by unrolling an agent in the PointNav env (several processes).

Protocol (the paper's "Egomotion Dataset" section): unroll trajectories on each house of the
split (by default the shortest-path expert, taking a uniformly random motion action with
probability ``exploration`` (default 0.1), so the action mix resembles a navigating agent's;
the paper reports 58% forward, 21% left, 21% right, the expert here gives about 50/25/25), sample consecutive state pairs ``(t, t+1)`` uniformly from each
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
shard, so an interrupted collection resumes where it stopped. Command line::

    sb3-egonav collect-egomotion OUT_DIR --preset noisy --pairs-per-scene 1000
"""

from __future__ import annotations

import json
import multiprocessing as mp
import os
import time
from collections.abc import Callable, Sequence
from concurrent.futures import ProcessPoolExecutor, as_completed
from pathlib import Path
from typing import Any

import numpy as np

from sb3_egonav.actions import MOVE_FORWARD, NO_ACTION, STOP, TURN_LEFT, TURN_RIGHT
from sb3_egonav.envs.config import resolve_config
from sb3_egonav.geometry import egomotion
from sb3_egonav.make import make_env
from sb3_egonav.odometry.dataset import (
    DEPTH_ENCODINGS,
    PAIR_KINDS,
    SPLITS,
    _recount,
    add_shard,
    encode_depth,
    new_manifest,
    read_manifest,
    sha256_file,
    write_manifest,
    write_shard,
)
from sb3_egonav.scenes import scene_ids

__all__ = ["collect_egomotion", "collect_splits", "ENV_SPLIT_OF"]

#: Env (house) split each dataset split is collected on.
ENV_SPLIT_OF = {"train": "train", "val-seen": "train", "val-unseen": "val"}
_SPLIT_CODE = {"train": 1, "val-seen": 2, "val-unseen": 3}
_MOTION_ACTIONS = np.array([MOVE_FORWARD, TURN_LEFT, TURN_RIGHT])
#: Distribution of the random exploration actions (forward-heavy: every random turn is later
#: undone by the agent's corrective turn, so uniform exploration would inflate the turn share).
_EXPLORATION_PROBS = np.array([0.7, 0.15, 0.15])
#: Episodes one task may run per requested pair before giving up (bounds the loop).
_MAX_EPISODES_PER_PAIR = 4


def _task_seed(seed: int, split: str, scene_index: int, part: int) -> int:
    ss = np.random.SeedSequence([int(seed), _SPLIT_CODE.get(split, 0), scene_index, part])
    return int(ss.generate_state(1)[0])


def _make_agent(agent: Any, env: Any) -> Callable[[Any], int]:
    """A function ``obs -> action`` for the agent specification."""
    if agent is None or agent == "expert":
        from sb3_egonav.agents import ShortestPathExpert

        expert = ShortestPathExpert(env)
        return lambda obs: int(expert.act())
    if agent == "random":
        rng = np.random.default_rng(0)
        return lambda obs: int(rng.choice(_MOTION_ACTIONS))
    if callable(getattr(agent, "predict", None)):
        return lambda obs: int(np.asarray(agent.predict(obs, deterministic=False)[0]).reshape(()))
    if callable(agent):
        return lambda obs: int(agent(obs))
    raise ValueError(
        f"unknown agent {agent!r}: use None/'expert', 'random', an SB3 model (has .predict) "
        "or a callable obs -> action"
    )


class _RenderSwitch:
    """Turn the env's rendering off while unrolling, and render observations at chosen poses.

    Rendering is nearly all the cost of an env step, and a dataset only needs the two frames of
    each sampled pair (about 1 in 7 steps), so collection renders only those.

    Uses the env's public ``render_observations`` attribute and ``observation_at(pose)`` method
    when it has them; otherwise drives ``PointNavEnv``'s camera directly (its ``_world``
    attribute and ``_observe`` method). Without either, :meth:`for_env` returns ``None`` and
    collection renders every step.
    """

    def __init__(self, base: Any, public: bool) -> None:
        self.base = base
        self.public = public
        self._real_world: Any = None

    @classmethod
    def for_env(cls, base: Any) -> _RenderSwitch | None:
        """A switch for the unwrapped env, or ``None`` if it offers no way to skip rendering."""
        if hasattr(base, "render_observations") and callable(getattr(base, "observation_at", None)):
            return cls(base, public=True)
        if hasattr(base, "_world") and callable(getattr(base, "_observe", None)) and hasattr(base, "pose"):
            return cls(base, public=False)
        return None

    def off(self) -> None:
        """Stop rendering (observations then carry stale images; only poses are used)."""
        if self.public:
            self.base.render_observations = False
            return
        real = self.base.world  # build it if needed
        self._real_world = real
        self.base._world = _BlankWorld(real)

    def on(self) -> None:
        """Render every observation again."""
        if self.public:
            self.base.render_observations = True
            return
        if self._real_world is not None:
            self.base._world = self._real_world
            self._real_world = None

    def observation_at(self, pose: np.ndarray) -> dict[str, Any]:
        """The observation (with sensor noise) the agent would get at ``pose``."""
        if self.public:
            return self.base.observation_at(pose)
        saved = self.base.pose
        self.base.pose = (float(pose[0]), float(pose[1]), float(pose[2]))
        try:
            return self.base._observe()
        finally:
            self.base.pose = saved


class _BlankWorld:
    """Stands in for the pybullet world while rendering is off: ``render`` returns blanks."""

    def __init__(self, world: Any) -> None:
        self._world = world
        cam = world.camera if hasattr(world, "camera") else None
        h = getattr(cam, "height", 1)
        w = getattr(cam, "width", 1)
        self._depth = np.zeros((h, w), dtype=np.float32)
        self._rgb = np.zeros((h, w, 3), dtype=np.uint8) if getattr(world, "rgb", False) else None

    def render(self, x: float, y: float, yaw: float) -> tuple[np.ndarray, np.ndarray | None]:
        """Blank depth (and RGB)."""
        return self._depth, self._rgb

    def __getattr__(self, name: str) -> Any:
        return getattr(self._world, name)


class _Collector:
    """Holds one env (per worker process) and collects shards."""

    def __init__(self, preset: str, env_split: str, agent: Any, overrides: dict[str, Any]) -> None:
        self.env = make_env(preset, env_split, **overrides)
        self.base = self.env.unwrapped
        self.policy = _make_agent(agent, self.env)
        # render only the sampled pairs when the env allows it and the agent is blind
        blind = agent is None or agent in ("expert", "random")
        self.render_switch = _RenderSwitch.for_env(self.base) if blind else None
        self.fast = self.render_switch is not None
        self.contract = self.base.sensor_contract()
        self.by_scene: dict[str, list[Any]] = {}
        for ep in self.base.episodes:
            self.by_scene.setdefault(ep.scene_id, []).append(ep)

    def _act(self, obs: Any, exploration: float, rng: np.random.Generator) -> int:
        if rng.random() < exploration:
            return int(rng.choice(_MOTION_ACTIONS, p=_EXPLORATION_PROBS))
        return self.policy(obs)

    def _trajectory_slow(
        self, obs: Any, want: int, exploration: float, rng: np.random.Generator
    ) -> list[Any]:
        """Unroll one trajectory, rendering every step; reservoir-sample ``want`` pairs."""
        res: list[Any] = []
        t = 0
        while True:
            a = self._act(obs, exploration, rng)
            if a == STOP:
                break
            nobs, _r, term, trunc, ninfo = self.env.step(a)
            slot = None
            if len(res) < want:
                slot = len(res)
                res.append(None)
            else:
                j = int(rng.integers(t + 1))
                if j < want:
                    slot = j
            if slot is not None:
                res[slot] = (
                    np.array(obs["depth"]),
                    np.array(nobs["depth"]),
                    None if obs.get("rgb") is None else np.array(obs["rgb"]),
                    None if nobs.get("rgb") is None else np.array(nobs["rgb"]),
                    a,
                    np.asarray(ninfo["egomotion"], dtype=np.float32),
                    bool(ninfo["collided"]),
                    t,
                )
            obs = nobs
            t += 1
            if term or trunc:
                break
        return [*res, t]

    def _trajectory_fast(
        self,
        obs: Any,
        want: int,
        exploration: float,
        rng: np.random.Generator,
        gaps: Sequence[int] = (1,),
    ) -> list[Any]:
        """Unroll one trajectory without rendering, then render only the sampled pairs.

        Uses :class:`_RenderSwitch` (rendering off while stepping, observations at poses). A pair
        starting at step ``t`` spans a gap drawn from ``gaps`` (cut at the trajectory's end).
        """

        base = self.base
        switch = self.render_switch
        assert switch is not None
        poses = [np.asarray(base.pose, dtype=np.float64)]
        steps: list[tuple[int, np.ndarray, bool]] = []
        switch.off()
        try:
            while True:
                a = self._act(obs, exploration, rng)
                if a == STOP:
                    break
                obs, _r, term, trunc, info = self.env.step(a)
                poses.append(np.asarray(info["pose"], dtype=np.float64))
                steps.append((a, np.asarray(info["egomotion"], dtype=np.float32), bool(info["collided"])))
                if term or trunc:
                    break
        finally:
            switch.on()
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
        return [*res, len(steps)]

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
        n, k = int(task["n_pairs"]), int(task["pairs_per_episode"])
        c = self.contract
        lo, hi = float(c["min_depth"]), float(c["max_depth"])
        enc = task["depth_encoding"]
        h, w = int(c["height"]), int(c["width"])
        use_rgb = bool(task["rgb"])
        d_src = np.empty((n, 1, h, w), dtype=np.float32)
        d_tgt = np.empty_like(d_src)
        r_src = np.empty((n, 3, h, w), dtype=np.uint8) if use_rgb else None
        r_tgt = np.empty_like(r_src) if use_rgb else None
        act = np.empty(n, dtype=np.int8)
        ego = np.empty((n, 4), dtype=np.float32)
        col = np.empty(n, dtype=bool)
        ep_ids: list[str] = []
        steps = np.empty(n, dtype=np.int32)
        filled, n_episodes, n_steps = 0, 0, 0
        order = rng.permutation(len(eps))
        first = True
        max_episodes = _MAX_EPISODES_PER_PAIR * n + 10
        exploration = float(task["exploration"])
        while filled < n:
            if n_episodes >= max_episodes:
                raise RuntimeError(
                    f"scene {scene}: only {filled} of {n} pairs after {n_episodes} episodes "
                    "(trajectories too short? lower pairs_per_episode or raise exploration)"
                )
            ep = eps[order[n_episodes % len(eps)]]
            obs, info = self.env.reset(
                seed=int(rng.integers(2**31)) if first else None, options={"episode": ep}
            )
            first = False
            n_episodes += 1
            want = min(k, n - filled)
            if self.fast:
                res = self._trajectory_fast(obs, want, exploration, rng, task.get("gaps", (1,)))
            elif task.get("gaps", (1,)) != (1,):
                raise ValueError("multi-step pairs (gaps > 1) need a blind agent ('expert' or 'random')")
            else:
                res = self._trajectory_slow(obs, want, exploration, rng)
            n_steps += res.pop()
            for rec in res:
                i = filled
                d_src[i], d_tgt[i] = rec[0], rec[1]
                if use_rgb:
                    r_src[i], r_tgt[i] = rec[2], rec[3]
                act[i], ego[i], col[i], steps[i] = rec[4], rec[5], rec[6], rec[7]
                ep_ids.append(str(ep.episode_id))
                filled += 1
        arrays: dict[str, np.ndarray] = {
            "depth_src": encode_depth(d_src, lo, hi, enc),
            "depth_tgt": encode_depth(d_tgt, lo, hi, enc),
            "action": act,
            "egomotion": ego,
            "collided": col,
            "scene_id": np.array([scene] * n),
            "episode_id": np.array(ep_ids),
            "step": steps,
            "meta": np.array(json.dumps(task["key"], sort_keys=True)),
        }
        if use_rgb:
            arrays["rgb_src"], arrays["rgb_tgt"] = r_src, r_tgt
        rec = write_shard(Path(task["path"]), arrays)
        small = {k2: arrays[k2] for k2 in ("action", "collided", "scene_id")}
        return {
            "record": rec,
            "arrays": small,
            "n_steps": n_steps,
            "n_episodes": n_episodes,
            "contract": self.contract,
        }


_WORKER: _Collector | None = None


def _init_worker(preset: str, env_split: str, agent: Any, overrides: dict[str, Any]) -> None:
    global _WORKER
    import sys

    if "torch" in sys.modules:  # an SB3 agent: one thread per worker process
        sys.modules["torch"].set_num_threads(1)
    _WORKER = _Collector(preset, env_split, agent, overrides)


def _run_task(task: dict[str, Any]) -> dict[str, Any]:
    assert _WORKER is not None
    return _WORKER.collect(task)


def _shard_ok(path: Path, rec: dict[str, Any] | None, key: dict[str, Any]) -> dict[str, Any] | None:
    """The manifest record of an existing valid shard for ``key``, else ``None``."""
    if not path.is_file():
        return None
    if rec is not None and path.stat().st_size == rec["bytes"] and sha256_file(path) == rec["sha256"]:
        return rec
    try:  # written by a worker, but the manifest was not updated before the interruption
        with np.load(path, allow_pickle=False) as z:
            meta = json.loads(str(z["meta"]))
            arrays = {k: z[k] for k in ("action", "collided", "scene_id")}
        if meta != json.loads(json.dumps(key, sort_keys=True)):
            return None
    except Exception:
        return None
    return {
        "file": path.name,
        "n": int(len(arrays["action"])),
        "bytes": path.stat().st_size,
        "sha256": sha256_file(path),
        "_arrays": arrays,
    }


def collect_egomotion(
    out_dir: str | os.PathLike[str],
    preset: str = "habitat2019",
    split: str = "train",
    pairs_per_scene: int = 1000,
    n_workers: int = 2,
    exploration: float = 0.1,
    agent: Any = None,
    seed: int = 0,
    pairs_per_episode: int = 8,
    scenes: Sequence[str] | int | None = None,
    env_split: str | None = None,
    depth_encoding: str = "uint16_mm",
    shard_size: int = 2000,
    progress: bool = True,
    gaps: Sequence[int] = (1,),
    **env_overrides: Any,
) -> Path:
    """Collect (or resume collecting) one split of an egomotion dataset.

    Args:
        out_dir: Dataset root; the split goes to ``out_dir/<split>/``.
        preset: Env preset (noiseless ``habitat2019``, ``noisy``, challenge presets).
        split: ``"train"``, ``"val-seen"`` or ``"val-unseen"``.
        pairs_per_scene: Pairs per house.
        n_workers: Worker processes (``0`` or ``1``: collect in this process).
        exploration: Probability of a uniformly random motion action instead of the agent's.
        agent: ``None`` / ``"expert"`` (shortest-path expert), ``"random"``, an SB3 model (its
            ``predict`` is called on the env observation) or a callable ``obs -> action``;
            with several workers it must be picklable.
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
        **env_overrides: Env configuration overrides (``width``, ``height``, ``rgb``, ...).

    Returns:
        The split directory.

    Raises:
        ValueError: Bad arguments, or an existing split collected with other settings.
    """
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
    if max(gap_list) > 1 and not (agent is None or agent in ("expert", "random")):
        raise ValueError("multi-step pairs (gaps > 1) need a blind agent: None, 'expert' or 'random'")
    for bad in ("localization", "odometer", "seed", "split"):
        if bad in env_overrides:
            raise ValueError(f"{bad!r} is not an env override for collection")
    env_split = env_split or ENV_SPLIT_OF[split]

    cfg = resolve_config(preset, **env_overrides)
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
    settings = json.loads(json.dumps(settings))
    parity = None if split == "val-unseen" else (0 if split == "train" else 1)
    tasks: list[dict[str, Any]] = []
    for si, scene in enumerate(scene_list):
        for part, start in enumerate(range(0, pairs_per_scene, shard_size)):
            key = {"scene_id": scene, "part": part, "settings": settings}
            tasks.append(
                {
                    "scene_id": scene,
                    "n_pairs": min(shard_size, pairs_per_scene - start),
                    "pairs_per_episode": pairs_per_episode,
                    "exploration": exploration,
                    "seed": _task_seed(seed, split, si, part),
                    "episode_parity": parity,
                    "depth_encoding": depth_encoding,
                    "rgb": bool(cfg.rgb),
                    "path": str(split_dir / f"shard-{si:04d}-{part:02d}.npz"),
                    "key": key,
                    "gaps": tuple(gap_list),
                }
            )

    manifest: dict[str, Any] | None = None
    if (split_dir / "manifest.json").is_file():
        manifest = read_manifest(split_dir)
        if manifest.get("collection") != settings:
            raise ValueError(
                f"{split_dir} was collected with other settings; use another out_dir or delete it "
                f"(existing: {manifest.get('collection')}, requested: {settings})"
            )
    known = {s["file"]: s for s in (manifest or {}).get("shards", [])}
    done_recs: list[tuple[dict[str, Any], dict[str, np.ndarray]]] = []
    todo: list[dict[str, Any]] = []
    for task in tasks:
        path = Path(task["path"])
        rec = _shard_ok(path, known.get(path.name), task["key"])
        if rec is None:
            todo.append(task)
        else:
            arrays = rec.pop("_arrays", None)
            done_recs.append((rec, arrays))

    def fresh_manifest(contract: dict[str, Any]) -> dict[str, Any]:
        man = new_manifest(
            split,
            preset,
            contract,
            {"forward_step": cfg.forward_step, "turn_angle": cfg.turn_angle},
            depth_encoding=depth_encoding,
            rgb=bool(cfg.rgb),
            collection=settings,
        )
        for rec, arrays in done_recs:
            if arrays is None:  # already in the old manifest with its counts
                man["shards"].append(known[rec["file"]])
            else:
                add_shard(man, rec, arrays)

        man["shards"].sort(key=lambda s: s["file"])
        _recount(man)
        return man

    from tqdm.auto import tqdm

    total = sum(t["n_pairs"] for t in tasks)
    done_pairs = total - sum(t["n_pairs"] for t in todo)
    bar = tqdm(total=total, initial=done_pairs, disable=not progress, unit="pair", desc=f"egomotion {split}")
    t0 = time.perf_counter()
    n_steps = 0
    if manifest is not None:
        manifest = fresh_manifest(manifest["sensor_contract"])
        write_manifest(split_dir, manifest)

    def handle(result: dict[str, Any]) -> None:
        nonlocal manifest, n_steps
        if manifest is None:
            manifest = fresh_manifest(result["contract"])
        add_shard(manifest, result["record"], result["arrays"])
        write_manifest(split_dir, manifest)
        n_steps += result["n_steps"]
        bar.update(result["record"]["n"])

    overrides = dict(env_overrides)
    if todo:
        if n_workers <= 1:
            _init_worker(preset, env_split, agent, overrides)
            for task in todo:
                handle(_run_task(task))
        else:
            # spawn (not fork): pybullet clients and torch threads do not survive a fork
            with ProcessPoolExecutor(
                max_workers=min(n_workers, len(todo)),
                mp_context=mp.get_context("spawn"),
                initializer=_init_worker,
                initargs=(preset, env_split, agent, overrides),
            ) as pool:
                futures = [pool.submit(_run_task, task) for task in todo]
                try:
                    for fut in as_completed(futures):
                        handle(fut.result())
                except BaseException:
                    for fut in futures:
                        fut.cancel()
                    raise
    bar.close()
    if manifest is None:  # nothing to do and no manifest: cannot happen with >= 1 task
        raise RuntimeError(f"no shards collected in {split_dir}")
    manifest["complete"] = len(manifest["shards"]) == len(tasks)
    elapsed = time.perf_counter() - t0
    if todo:
        manifest.setdefault("timing", {})
        manifest["timing"] = {
            "seconds_last_run": elapsed,
            "env_steps_last_run": n_steps,
            "pairs_last_run": sum(t["n_pairs"] for t in todo),
        }
    write_manifest(split_dir, manifest)
    if progress:
        counts = manifest["action_counts"]
        n = max(1, manifest["n_pairs"])
        dist = ", ".join(
            f"{a} {100.0 * counts.get(a, 0) / n:.1f}%"
            for a in PAIR_KINDS
            if a != "STOP" and (a in ("MOVE_FORWARD", "TURN_LEFT", "TURN_RIGHT") or counts.get(a, 0))
        )
        print(
            f"{split}: {manifest['n_pairs']} pairs from {len(scene_list)} houses in "
            f"{elapsed:.1f} s; actions: {dist}; collisions {100.0 * manifest['n_collisions'] / n:.1f}%"
        )
    return split_dir


def collect_splits(
    out_dir: str | os.PathLike[str],
    preset: str = "habitat2019",
    pairs_per_scene: int = 1000,
    val_pairs_per_scene: int | None = None,
    splits: Sequence[str] = SPLITS,
    train_gaps: Sequence[int] = (1,),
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
        **kwargs: Further :func:`collect_egomotion` arguments (shared by all splits; pass
            ``scenes`` / ``env_split`` only when collecting a single split).

    Returns:
        ``out_dir`` as a :class:`~pathlib.Path`.
    """
    val_n = val_pairs_per_scene or max(1, pairs_per_scene // 5)
    for split in splits:
        n = pairs_per_scene if split == "train" else val_n
        gaps = train_gaps if split == "train" else (1,)
        collect_egomotion(out_dir, preset=preset, split=split, pairs_per_scene=n, gaps=gaps, **kwargs)
    return Path(out_dir)
