"""`PointNavEnv`: the Gymnasium PointNav environment (simulator + task)."""

from __future__ import annotations

import dataclasses
import math
import operator
from collections.abc import Sequence
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from sb3_egonav import geometry
from sb3_egonav.actions import MOVE_FORWARD, NO_ACTION, STOP, TURN_LEFT
from sb3_egonav.envs.config import ODOMETER_FRAME_KEY, EnvConfig, SensorContract, resolve_config
from sb3_egonav.envs.topdown import compose_frame
from sb3_egonav.metrics import EpisodeMetricsTracker
from sb3_egonav.scenes import get_scene, scene_set
from sb3_egonav.sim.actuation_noise import make_actuation_noise
from sb3_egonav.sim.camera import CameraSpec
from sb3_egonav.sim.motion import move
from sb3_egonav.sim.sensor_noise import GaussianRGBNoise, RedwoodDepthNoise
from sb3_egonav.sim.world import BulletWorld
from sb3_egonav.tasks.episodes import GEODESIC_VERSION, Episode
from sb3_egonav.tasks.navcache import scene_and_grid
from sb3_egonav.tasks.reward import pointnav_reward
from sb3_egonav.tasks.scene_episodes import resolve_episodes
from sb3_egonav.tasks.splits import get_navgrid, split_episodes

__all__ = ["PointNavEnv", "SPLIT_CHOICES"]

SPLIT_CHOICES = ("train", "val", "test", "tiny")
_MAX_GOAL_DISTANCE = 100.0


def _action_code(action: Any) -> int:
    """The integer code of an action given as an int, a numpy integer or a 1-element array."""
    try:
        return operator.index(action)
    except TypeError:
        arr = np.asarray(action)
        if arr.size == 1 and np.issubdtype(arr.dtype, np.integer):
            return int(arr.reshape(()).item())
    raise ValueError(f"action must be an integer in [0, 3], got {action!r}")


class PointNavEnv(gym.Env):
    """Point-goal navigation in an indoor scene, rendered by pybullet.

    The agent starts at a pose in a house and must reach a goal given relative to itself, then
    call STOP within ``success_distance`` (geodesic) of it.

    **Action space** ``Discrete(4)``: 0 STOP, 1 MOVE_FORWARD (``forward_step`` m), 2 TURN_LEFT,
    3 TURN_RIGHT (``turn_angle`` degrees), optionally with LoCoBot actuation noise.

    **Observation space** ``Dict``:

    * ``depth``: ``float32 (1, H, W)`` in [0, 1]: z-depth in metres clipped to
      ``[min_depth, max_depth]`` then scaled, ``(d - min) / (max - min)``.
    * ``rgb`` (when ``rgb=True``): ``uint8 (3, H, W)``.
    * ``pointgoal``: ``float32 (2,)``: ``(distance, angle)`` of the goal in the current agent frame
      (the GPS+Compass reading), angle counter-clockwise from forward in ``(-pi, pi]``.
    * ``prev_action``: ``Discrete(5)``, the previous action; 4 (NO_ACTION) at the episode start.

    **Reward** ``r_t = success_reward * 1[success] + (d_{t-1} - d_t) + slack_reward
    + collision_reward * 1[collided]`` with ``d`` the geodesic distance to the goal (paper: 1.0,
    -0.01 and 0); with ``reward_success_distance`` set,
    the success reward needs STOP within that smaller radius (the metrics keep
    ``success_distance``).

    **Episode end**: terminated when the agent calls STOP (success when the geodesic distance is
    below ``success_distance``); truncated at ``max_episode_steps``.

    **Info** (every step): ``pose`` (true x, y, yaw), ``egomotion`` (true dx, dy, dz, dyaw of the
    step in the previous agent frame), ``collided``, ``distance_to_goal``, ``scene_id``,
    ``episode_id``, ``goal``, ``start_pose``, and ``metrics`` / ``is_success`` of the episode as if
    it ended at this step (final at the episode end; so they are right even when an outer
    ``TimeLimit`` truncates the episode). With an odometer camera (``odometer_width`` /
    ``odometer_height``, or ``odometer_rgb``), ``odometer_frame``: that camera's ``depth`` (and
    ``rgb`` with ``rgb`` or ``odometer_rgb``) at this pose,
    shaped as the observation's, its noise drawn from a stream of its own so that the policy's
    frames and the motion are those of the same env without it.

    Args:
        preset: one of ``sb3_egonav.presets`` (``habitat2019``, ``noisy``, ``challenge2020``,
            ``challenge2021``).
        split: episode split, one of ``train``, ``val``, ``test``, ``tiny``.
        episodes: replaces the split's episodes: an episode file (this package's format, or
            Habitat's PointNav format), a list of :class:`Episode`, or an
            :class:`~sb3_egonav.tasks.EpisodeSampling` for ``scenes``.
        scenes: user scenes (a mesh file, a folder of them, a
            :class:`~sb3_egonav.scenes.SceneSpec`, a :class:`~sb3_egonav.scenes.MeshScenes`, or a
            list): without ``episodes`` their episodes are sampled on first use (deterministic,
            cached); with an episode file its scene ids resolve among them and under their
            folders (Habitat's ``SCENES_DIR``). Without ``scenes``, the scene ids of an episode
            file resolve as built-in ids or beside the file.
        render_mode: ``None`` or ``"rgb_array"`` (egocentric view beside a top-down map).
        episodes_per_scene: random resets stay in one scene for this many episodes (scene
            switches rebuild the world and cost far more than a reset).
        **overrides: any field of :class:`~sb3_egonav.envs.config.EnvConfig`.

    Reset options: ``episode_index`` (int) picks an episode of the split in order,
    ``episode_id`` (str) picks one by id, ``episode`` (an :class:`Episode`) runs a given one.

    Version history: v0 — first release.
    """

    metadata = {"render_modes": ["rgb_array"], "render_fps": 10}

    def __init__(
        self,
        preset: str = "habitat2019",
        split: str = "train",
        *,
        episodes: str | Sequence[Episode] | None = None,
        render_mode: str | None = None,
        episodes_per_scene: int = 8,
        scenes: Any = None,
        **overrides: Any,
    ) -> None:
        super().__init__()
        self.config: EnvConfig = resolve_config(preset, **overrides)
        cfg = self.config
        if split not in SPLIT_CHOICES:
            raise ValueError(f"unknown split {split!r}; choose one of {SPLIT_CHOICES}")
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ValueError(
                f"unknown render_mode {render_mode!r}; choose None or one of {self.metadata['render_modes']}"
            )
        self.split = split
        self.render_mode = render_mode
        self.camera = CameraSpec(
            width=cfg.width,
            height=cfg.height,
            hfov=cfg.hfov,
            camera_height=cfg.camera_height,
            tilt=cfg.camera_tilt,
            near=0.01,
            far=max(cfg.max_depth * 1.05, 1.0),
        )
        size = cfg.odometer_resolution
        #: the odometer's own camera (None: the odometer reads the policy's frames)
        self.odometer_camera = None if size is None else dataclasses.replace(self.camera, width=size[0], height=size[1])
        self._odometer_world = None
        self._odometer_rng: np.random.Generator | None = None
        self._turn = math.radians(cfg.turn_angle)
        self._depth_lo = float(cfg.min_depth)
        self._depth_scale = 1.0 / float(cfg.max_depth - cfg.min_depth)
        self._episodes_arg = episodes
        #: the user scenes (``None``: built-in ids only)
        self.scenes = None if scenes is None else scene_set(scenes)
        self._episodes: tuple[Episode, ...] | None = None
        self._episode_index: dict[str, int] = {}

        self._actuation = make_actuation_noise(cfg.actuation_noise, cfg.noise_multiplier)
        if self._actuation is not None and cfg.noise_multiplier == 0.0:
            self._actuation = None
        self._depth_noise = None
        self._rgb_noise = None
        if cfg.depth_noise > 0:
            self._depth_noise = RedwoodDepthNoise(cfg.depth_noise, max_range=cfg.max_depth)
        if cfg.rgb and cfg.rgb_noise > 0:
            self._rgb_noise = GaussianRGBNoise(cfg.rgb_noise)

        self.observation_space = _observation_space(cfg)
        self.action_space = spaces.Discrete(4)

        #: Random resets (no ``options``) stay in the current scene for this many episodes.
        self.episodes_per_scene = int(episodes_per_scene)
        if self.episodes_per_scene < 1:
            raise ValueError(f"episodes_per_scene must be >= 1, got {episodes_per_scene}")
        self._scene_resets = 0
        self._scene_episodes: dict[str, list[int]] = {}
        #: When False, step() and reset() skip rendering (depth/rgb are zeros); see observation_at().
        self.render_observations = True
        self._blank: dict[str, np.ndarray] | None = None
        self._world = None  # built lazily (pybullet)
        self.navgrid = None
        self.scene = None
        self.episode: Episode | None = None
        self.field = None
        self.pose = (0.0, 0.0, 0.0)
        self._trajectory: list[tuple[float, float, float]] = []
        self._tracker = EpisodeMetricsTracker()
        self._done = True
        self._steps = 0
        self._distance = 0.0
        self._prev_action = NO_ACTION
        self._shortest_path: np.ndarray | None = None
        self._last_depth_m: np.ndarray | None = None
        self._last_rgb: np.ndarray | None = None

    # ------------------------------------------------------------------ properties
    @property
    def episodes(self) -> tuple[Episode, ...]:
        """The episodes this env draws from."""
        if self._episodes is None:
            arg, cfg = self._episodes_arg, self.config
            if arg is None and self.scenes is None:
                eps = split_episodes(self.split, round(cfg.agent_radius, 2), round(cfg.agent_height, 2))
            else:
                eps, self.scenes = resolve_episodes(arg, self.scenes, cfg.agent_radius, cfg.agent_height,
                                                    cfg.nav_resolution)
            self._episodes = eps
            self._episode_index = {e.episode_id: i for i, e in enumerate(eps)}
        return self._episodes

    @property
    def world(self):
        """The pybullet world (created on first use)."""
        if self._world is None:
            self._world = BulletWorld(self.camera, renderer=self.config.renderer, rgb=self.config.rgb,
                                      textures=self.config.textures)
        return self._world

    @property
    def goal(self) -> tuple[float, float]:
        """Goal position (world x, y) of the current episode."""
        if self.episode is None:
            raise RuntimeError("call reset() first")
        return self.episode.goal

    @property
    def distance_to_goal(self) -> float:
        """Geodesic distance from the agent to the goal."""
        return self._distance

    def sensor_contract(self) -> SensorContract:
        """What the policy's sensors deliver; datasets are recorded under this."""
        return SensorContract.from_config(self.config)

    def odometer_contract(self) -> SensorContract:
        """What the frames an odometer reads deliver (the odometer camera's, if there is one);
        odometer checkpoints are checked against this."""
        return SensorContract.odometer_of(self.config)

    # ------------------------------------------------------------------ scene / episode
    def _load_scene(self, scene_id: str) -> None:
        if self.scene is not None and self.scene.scene_id == scene_id:
            return

        cfg = self.config
        if self.scenes is None:
            spec = get_scene(scene_id)
            self.navgrid = get_navgrid(scene_id, cfg.agent_radius, cfg.agent_height, cfg.nav_resolution)
        else:
            spec, self.navgrid = scene_and_grid(scene_id, self.scenes, cfg.agent_radius, cfg.agent_height,
                                                cfg.nav_resolution)
        self.world.load_scene(spec)
        if self.odometer_camera is not None:
            if self._odometer_world is None:
                self._odometer_world = BulletWorld(self.odometer_camera, renderer=self.config.renderer,
                                                   rgb=self.config.odometer_sees_rgb,
                                                   textures=self.config.textures)
            self._odometer_world.load_scene(spec)
        self.scene = spec

    def _pick_episode(self, options: dict | None) -> Episode:
        options = options or {}
        unknown = set(options) - {"episode_index", "episode_id", "episode"}
        if unknown:
            raise ValueError(
                f"unknown reset option(s) {sorted(unknown)}; valid: episode_index, episode_id, episode"
            )
        if "episode" in options:
            ep = options["episode"]
            if not isinstance(ep, Episode):
                raise TypeError("reset option 'episode' must be an Episode")
            return ep
        eps = self.episodes
        if "episode_id" in options:
            eid = options["episode_id"]
            if eid not in self._episode_index:
                raise ValueError(f"unknown episode_id {eid!r} in split {self.split!r}")
            return eps[self._episode_index[eid]]
        if "episode_index" in options:
            i = int(options["episode_index"])
            if not 0 <= i < len(eps):
                raise ValueError(f"episode_index {i} out of range [0, {len(eps)})")
            return eps[i]
        # random episodes: stay in a scene for `episodes_per_scene` resets (as Habitat groups
        # episodes by scene), since switching scenes costs far more than a reset
        k = self.episodes_per_scene
        if self.scene is not None and k > 1 and self._scene_resets < k:
            same = self._scene_episodes.get(self.scene.scene_id)
            if same is None:
                same = [i for i, e in enumerate(eps) if e.scene_id == self.scene.scene_id]
                self._scene_episodes[self.scene.scene_id] = same
            if same:
                self._scene_resets += 1
                return eps[same[int(self.np_random.integers(len(same)))]]
        self._scene_resets = 1
        return eps[int(self.np_random.integers(len(eps)))]

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        """Start an episode (see the class docstring for ``options``)."""
        super().reset(seed=seed)
        if seed is not None:  # a seeded reset does not depend on the previous episodes
            self._scene_resets = self.episodes_per_scene
        if self.odometer_camera is not None and (seed is not None or self._odometer_rng is None):
            # a stream far from the env's own, which the odometer frames' noise never touches
            self._odometer_rng = np.random.Generator(self.np_random.bit_generator.jumped())
        ep = self._pick_episode(options)
        self._load_scene(ep.scene_id)
        self.episode = ep
        sx, sy, syaw = ep.start
        for what, (px, py) in (("start", (sx, sy)), ("goal", ep.goal)):
            if not self.navgrid.is_navigable(px, py):
                raise ValueError(
                    f"episode {ep.episode_id}: {what} {(float(px), float(py))} is not navigable for "
                    f"an agent of radius {self.config.agent_radius} m in scene {ep.scene_id!r}"
                )
        self.field = self.navgrid.geodesic_field(ep.goal)
        self.pose = (float(sx), float(sy), geometry.wrap_angle(float(syaw)))
        self._distance = self.field.distance(sx, sy)
        if not math.isfinite(self._distance):
            raise ValueError(f"episode {ep.episode_id}: goal unreachable from start")
        _check_geodesic(ep, self._distance)
        self._tracker.reset((sx, sy), max(self._distance, 1e-6))
        self._trajectory = [self.pose]
        self._shortest_path = None
        self._steps = 0
        self._done = False
        self._prev_action = NO_ACTION
        obs = self._observe()
        info = self._info(np.zeros(4), False)
        self._add_odometer_frame(info)
        return obs, info

    # ------------------------------------------------------------------ step
    def step(self, action):
        """Apply one action; see the class docstring."""
        if self._done:
            raise RuntimeError("episode is over: call reset() before step()")
        a = _action_code(action)
        if not 0 <= a <= 3:
            raise ValueError(f"action must be in [0, 3] (STOP, FORWARD, LEFT, RIGHT), got {a}")
        cfg = self.config
        old = self.pose
        collided = False
        if a == STOP:
            ego = (0.0, 0.0, 0.0, 0.0)
        else:
            if self._actuation is not None:
                delta = self._actuation.sample(a, cfg.forward_step, self._turn, self.np_random)
            elif a == MOVE_FORWARD:
                delta = (cfg.forward_step, 0.0, 0.0)
            elif a == TURN_LEFT:
                delta = (0.0, 0.0, self._turn)
            else:
                delta = (0.0, 0.0, -self._turn)
            self.pose, collided = move(self.navgrid, old, delta, cfg.sliding)
            if not all(map(math.isfinite, self.pose)):
                raise RuntimeError(self._where(f"the move {tuple(map(float, delta))} from pose {old} "
                                               f"gave the non-finite pose {self.pose}"))
            ego = geometry.egomotion(old, self.pose)
        self._steps += 1
        prev_d = self._distance
        self._distance = self.field.distance_via_nearest(self.pose[0], self.pose[1])
        self._tracker.step(self.pose, collided)
        self._trajectory.append(self.pose)
        self._prev_action = a
        terminated = a == STOP
        truncated = (not terminated) and self._steps >= cfg.max_episode_steps
        rewarded = terminated and self._distance < cfg.stop_reward_radius
        reward = pointnav_reward(prev_d, self._distance, rewarded, cfg.success_reward, cfg.slack_reward,
                                 collided, cfg.collision_reward)
        obs = self._observe()
        info = self._info(np.asarray(ego, dtype=np.float64), collided)
        self._add_odometer_frame(info)
        if terminated or truncated:
            self._done = True
        # metrics of the episode as if it ended now: final at the episode end, and also right
        # when an outer TimeLimit (e.g. gymnasium.make(..., max_episode_steps=N)) truncates
        metrics = self._tracker.finish(terminated, self._distance, cfg.success_distance)
        info["metrics"] = metrics
        info["is_success"] = float(metrics["success"])
        return obs, float(reward), terminated, truncated, info

    # ------------------------------------------------------------------ observation
    def pointgoal(self, pose: Sequence[float] | None = None) -> np.ndarray:
        """GT point goal ``(distance, angle)`` from ``pose`` (default: the agent's pose)."""
        pose = self.pose if pose is None else pose
        gx, gy = geometry.world_to_agent(pose, self.goal)
        d, ang = geometry.cartesian_to_polar(gx, gy)
        return np.array([min(d, _MAX_GOAL_DISTANCE), ang], dtype=np.float32)

    def observation_at(self, pose: Sequence[float]) -> dict[str, Any]:
        """The observation the agent would get at ``pose`` (rendered, with sensor noise).

        Used e.g. with ``render_observations = False`` to render only chosen frames.
        """
        return self._observe(pose, force=True)

    def _observe(self, pose: Sequence[float] | None = None, force: bool = False) -> dict[str, Any]:
        pose = self.pose if pose is None else pose
        if not (self.render_observations or force):
            if self._blank is None:
                self._blank = {k: np.zeros(sp.shape, sp.dtype) for k, sp in self.observation_space.spaces.items()
                               if k in ("depth", "rgb")}
            obs = {k: v.copy() for k, v in self._blank.items()}
            obs["pointgoal"] = self.pointgoal(pose)
            obs["prev_action"] = self._prev_action
            return obs
        frame, depth_m, rgb = self._frame(self.world, pose, self.np_random)
        self._last_depth_m = depth_m
        self._last_rgb = rgb
        return {**frame, "pointgoal": self.pointgoal(pose), "prev_action": self._prev_action}

    def _frame(self, world: Any, pose: Sequence[float], rng: np.random.Generator) -> tuple[dict[str, np.ndarray], np.ndarray, np.ndarray | None]:
        """``({"depth", "rgb"?} as observed, noisy metric depth, noisy RGB)`` of ``world``'s camera
        at ``pose``, the sensor noise drawn from ``rng``."""
        x, y, yaw = pose
        depth_m, rgb = world.render(x, y, yaw)
        if self._depth_noise is not None:
            depth_m = self._depth_noise.apply(depth_m, rng)
        if not np.isfinite(depth_m).all():  # NaN survives np.clip and would reach the policy
            bad = int(np.size(depth_m) - np.isfinite(depth_m).sum())
            raise RuntimeError(self._where(f"{bad} depth pixels are not finite at pose {tuple(pose)}"
                                           f"{' after depth noise' if self._depth_noise is not None else ''}"))
        depth = (np.clip(depth_m, self._depth_lo, self.config.max_depth) - self._depth_lo) * self._depth_scale
        frame = {"depth": depth.astype(np.float32, copy=False).reshape(1, *depth.shape)}
        if rgb is not None:
            if self._rgb_noise is not None:
                rgb = self._rgb_noise.apply(rgb, rng)
            frame["rgb"] = np.ascontiguousarray(rgb.transpose(2, 0, 1))
        return frame, depth_m, rgb

    def _add_odometer_frame(self, info: dict[str, Any]) -> None:
        """Put the odometer camera's frame at the current pose into ``info`` (when there is one)."""
        if self.odometer_camera is None:
            return
        if self.render_observations:
            frame = self._frame(self._odometer_world, self.pose, self._odometer_rng)[0]
        else:
            cam = self.odometer_camera
            frame = {"depth": np.zeros((1, cam.height, cam.width), np.float32)}
            if self.config.odometer_sees_rgb:
                frame["rgb"] = np.zeros((3, cam.height, cam.width), np.uint8)
        info[ODOMETER_FRAME_KEY] = frame

    def _where(self, what: str) -> str:
        ep = self.episode
        if ep is None:
            return what
        return (f"{what} (scene {ep.scene_id!r}, episode {ep.episode_id}, step {self._steps}); "
                "please report it with these numbers")

    def _info(self, ego: np.ndarray, collided: bool) -> dict[str, Any]:
        ep = self.episode
        return {
            "pose": np.array(self.pose, dtype=np.float64),
            "egomotion": ego,
            "collided": bool(collided),
            "distance_to_goal": float(self._distance),
            "scene_id": ep.scene_id,
            "episode_id": ep.episode_id,
            "goal": np.array(ep.goal, dtype=np.float64),
            "start_pose": np.array(ep.start, dtype=np.float64),
        }

    # ------------------------------------------------------------------ render
    @property
    def trajectory(self) -> list[tuple[float, float, float]]:
        """True poses visited in the current episode."""
        return list(self._trajectory)

    def shortest_path(self) -> np.ndarray:
        """Shortest path from the episode start to the goal, ``(N, 2)`` world points."""
        if self._shortest_path is None:
            self._shortest_path = self.field.path(self.episode.start[:2])
        return self._shortest_path

    def render(self):
        """``rgb_array``: the egocentric view (RGB or colour-mapped depth) beside a top-down map."""
        if self.render_mode is None:
            gym.logger.warn("render() called without render_mode='rgb_array'")
            return None

        return compose_frame(self)

    def close(self) -> None:
        """Release the pybullet client."""
        for world in (self._world, self._odometer_world):
            if world is not None:
                world.close()
        self._world = self._odometer_world = None
        self.scene = None


def _observation_space(cfg: EnvConfig) -> spaces.Dict:
    """The observation space of a configuration (see :class:`PointNavEnv`)."""
    obs = {
        "depth": spaces.Box(0.0, 1.0, (1, cfg.height, cfg.width), np.float32),
        "pointgoal": spaces.Box(
            np.array([0.0, -math.pi], np.float32),
            np.array([_MAX_GOAL_DISTANCE, math.pi], np.float32),
            dtype=np.float32,
        ),
        "prev_action": spaces.Discrete(5),
    }
    if cfg.rgb:
        obs["rgb"] = spaces.Box(0, 255, (3, cfg.height, cfg.width), np.uint8)
    return spaces.Dict(obs)


#: An episode's stored geodesic may differ from the scene's by this much (m, and relative).
GEODESIC_TOLERANCE = (0.01, 0.005)


def _check_geodesic(ep: Episode, distance: float) -> None:
    """Refuse an episode (of the current geometry version) whose stored geodesic distance is not
    the scene's: its metrics would be silently wrong. Version-1 episodes were made on the older
    grid geometry; their stored value is known to be long and is not used."""
    if ep.geodesic_version != GEODESIC_VERSION:
        return
    abs_tol, rel_tol = GEODESIC_TOLERANCE
    if abs(ep.geodesic_distance - distance) > max(abs_tol, rel_tol * distance):
        raise ValueError(
            f"episode {ep.episode_id}: its stored geodesic distance {ep.geodesic_distance:.3f} m "
            f"disagrees with the scene's {distance:.3f} m (tolerance {abs_tol} m or "
            f"{100 * rel_tol:.1f} %): the episode file does not belong to this scene or agent size"
        )
