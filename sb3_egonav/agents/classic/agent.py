"""The classic baseline agent: depth mapping, fast-marching planning and waypoint control.

The agent is localization-agnostic: it reads the pose estimate that the env's localization
wrapper exposes (``obs["pose_estimate"]`` = ``(x, y, yaw)`` in the episode's start frame,
with ``expose_pose=True``) and the wrapper's point-goal estimate, so the same agent runs with
ground truth, dead reckoning, a learned odometer or :class:`GeometricOdometer` as localizer.

It quacks like an SB3 model: ``predict(obs, state, episode_start, deterministic)`` takes one
observation dict or a VecEnv batch (leading dimension), keeps one map per env index and resets
a map at ``episode_start`` (or when ``prev_action`` is ``NO_ACTION``).
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from sb3_egonav.actions import MOVE_FORWARD, NO_ACTION, STOP, TURN_RIGHT
from sb3_egonav.agents.classic.controller import WaypointController
from sb3_egonav.agents.classic.mapper import ObstacleMapper
from sb3_egonav.agents.classic.planner import FMMPlanner, NoPathError
from sb3_egonav.envs.config import SensorContract
from sb3_egonav.geometry import agent_to_world, polar_to_cartesian

__all__ = ["ClassicAgent", "ON_BLOCKED_CHOICES"]

#: What the agent does when a MOVE_FORWARD did not move its pose estimate.
ON_BLOCKED_CHOICES = ("mark", "turn_right", "ignore")
#: Directions (radians, relative to the heading) marked as obstacles after a blocked move.
_BLOCKED_ARC = tuple(math.radians(a) for a in range(-60, 61, 15))


@dataclass
class _EnvState:
    """Per-env memory of the agent."""

    mapper: ObstacleMapper
    planner: FMMPlanner
    prev_pose: np.ndarray | None = None
    prev_action: int = NO_ACTION
    steps: int = 0
    status: str = "start"
    waypoint: np.ndarray | None = None
    goal: np.ndarray | None = None
    plan_distance: float = float("nan")
    counters: dict[str, int] = field(default_factory=dict)


class ClassicAgent:
    """Mapper + planner + waypoint controller (the paper's classic baseline).

    Args:
        sensor_contract: ``env.unwrapped.sensor_contract()`` (needs width, height,
            camera_height, camera_tilt, min_depth, max_depth).
        intrinsics: ``(fx, fy, cx, cy)`` of the depth camera in pixels.
        success_distance: The task's success distance (metres); the agent stops when its goal
            estimate is closer than ``stop_distance`` (default: this).
        agent_radius: Radius obstacles are inflated by when planning (metres).
        turn_angle: The env's turn angle in degrees; the heading tolerance is widened to half
            of it when that is larger, so a turn can always bring the waypoint into the cone.
        forward_step: The env's forward step in metres (detects blocked forward moves).
        cell_size: Map cell side in metres (paper: 0.1).
        map_size: Initial map side in cells (paper: 400), centred on the start; grows as needed.
        depth_range: Depths used for mapping in metres (paper: 0.1 to 4).
        height_band: Obstacle heights as fractions of the camera height (paper: 0.3 to 1.0);
            obstacles lower than the band are invisible to the mapper, as in the paper.
        obstacle_threshold: Points per cell per frame that make an obstacle; ``None`` scales
            the paper's 128 to this camera (see :mod:`~sb3_egonav.agents.classic.mapper`).
        waypoint_distance: Minimum distance of the waypoint along the path (paper: 0.5 m).
        heading_tolerance: Forward when the waypoint is within this many degrees (paper: 15).
        random_action_prob: Probability of a random escape action (paper: 0.1).
        stop_distance: STOP when the estimated goal distance is below this (default: the
            success distance less 5 cm, at least half of it: success is judged on the
            geodesic distance, which exceeds the straight-line estimate near obstacles).
        on_blocked: When a MOVE_FORWARD leaves the pose estimate (nearly) unchanged: ``"mark"``
            puts obstacles on an arc just ahead of the agent (and turns right when they were
            all mapped already), ``"turn_right"`` turns right as the reference implementation
            does, ``"ignore"`` does nothing.
        window_margin: Planning window margin around start and goal in metres.
        pose_key: Observation key of the pose estimate.
        seed: Seed of the escape actions.
    """

    def __init__(
        self,
        sensor_contract: Mapping[str, Any],
        intrinsics: Sequence[float],
        success_distance: float,
        agent_radius: float,
        turn_angle: float,
        forward_step: float = 0.25,
        *,
        cell_size: float = 0.1,
        map_size: int = 400,
        depth_range: tuple[float, float] = (0.1, 4.0),
        height_band: tuple[float, float] = (0.3, 1.0),
        obstacle_threshold: int | None = None,
        waypoint_distance: float = 0.5,
        heading_tolerance: float = 15.0,
        random_action_prob: float = 0.1,
        stop_distance: float | None = None,
        on_blocked: str = "mark",
        window_margin: float = 3.0,
        pose_key: str = "pose_estimate",
        seed: int | None = None,
    ) -> None:
        if not isinstance(sensor_contract, Mapping):
            raise TypeError(f"sensor_contract must be a mapping, got {type(sensor_contract).__name__}")
        SensorContract.camera_of(sensor_contract, "ClassicAgent")
        for name, value in (("success_distance", success_distance), ("turn_angle", turn_angle),
                            ("forward_step", forward_step)):  # fmt: skip
            if not (isinstance(value, (int, float)) and math.isfinite(value) and value > 0):
                raise ValueError(f"{name} must be a positive number, got {value!r}")
        if not (isinstance(agent_radius, (int, float)) and 0.0 <= agent_radius < 5.0):
            raise ValueError(f"agent_radius must be in [0, 5) metres, got {agent_radius!r}")
        if stop_distance is not None and not stop_distance > 0:
            raise ValueError(f"stop_distance must be positive, got {stop_distance!r}")
        if on_blocked not in ON_BLOCKED_CHOICES:
            raise ValueError(f"on_blocked must be one of {ON_BLOCKED_CHOICES}, got {on_blocked!r}")
        self.sensor_contract = dict(sensor_contract)
        self.intrinsics = tuple(float(v) for v in intrinsics)
        self.success_distance = float(success_distance)
        if stop_distance is None:
            # the goal estimate is a straight-line distance, success is judged on the geodesic
            # one: keep a margin of 5 cm (at most half the success distance)
            stop_distance = max(self.success_distance - 0.05, 0.5 * self.success_distance)
        self.stop_distance = float(stop_distance)
        self.agent_radius = float(agent_radius)
        self.turn_angle = float(turn_angle)
        self.forward_step = float(forward_step)
        self.on_blocked = on_blocked
        self.pose_key = str(pose_key)
        self._mapper_kwargs = dict(
            width=int(sensor_contract["width"]),
            height=int(sensor_contract["height"]),
            intrinsics=self.intrinsics,
            camera_height=float(sensor_contract["camera_height"]),
            camera_tilt=float(sensor_contract["camera_tilt"]),
            min_depth=float(sensor_contract["min_depth"]),
            max_depth=float(sensor_contract["max_depth"]),
            depth_range=depth_range,
            height_band=height_band,
            cell_size=cell_size,
            map_size=map_size,
            obstacle_threshold=obstacle_threshold,
        )
        self._planner_kwargs = dict(
            cell_size=cell_size,
            agent_radius=self.agent_radius,
            waypoint_distance=waypoint_distance,
            window_margin=window_margin,
        )
        # validate both now (a bad value fails at construction, not at the first step)
        self.obstacle_threshold = ObstacleMapper(**self._mapper_kwargs).obstacle_threshold
        FMMPlanner(**self._planner_kwargs)
        tolerance = max(float(heading_tolerance), 0.5 * self.turn_angle + 1e-6)
        self.controller = WaypointController(tolerance, random_action_prob, seed)
        self._envs: dict[int, _EnvState] = {}

    # ------------------------------------------------------------------ construction
    @classmethod
    def from_env(cls, env: Any, **kwargs: Any) -> ClassicAgent:
        """Build the agent for an env (a gymnasium env, wrapped or not, or an SB3 VecEnv).

        Reads the sensor contract, intrinsics, success distance, agent radius, turn angle and
        forward step from the env; keyword arguments override them and set the other options.
        """
        base = _unwrap(env)
        contract = base.sensor_contract() if callable(getattr(base, "sensor_contract", None)) else None
        if contract is None:
            raise TypeError("from_env needs an sb3_egonav env exposing sensor_contract()")
        params: dict[str, Any] = {"sensor_contract": contract}
        camera = getattr(base, "camera", None)
        if camera is not None and callable(getattr(camera, "intrinsics", None)):
            params["intrinsics"] = camera.intrinsics()
        for name in ("success_distance", "agent_radius", "turn_angle", "forward_step"):
            value = _find_param(base, contract, name)
            if value is not None:
                params[name] = float(value)
        params.update(kwargs)
        missing = [n for n in ("intrinsics", "success_distance", "agent_radius", "turn_angle")
                   if n not in params]  # fmt: skip
        if missing:
            raise ValueError(f"could not read {missing} from the env; pass them as keyword arguments")
        return cls(**params)

    @property
    def mapper_config(self) -> dict[str, Any]:
        """Keyword arguments of the :class:`ObstacleMapper` each env's map is built with."""
        return dict(self._mapper_kwargs)

    def __repr__(self) -> str:
        """Short description."""
        c = self._mapper_kwargs
        return (
            f"ClassicAgent({c['width']}x{c['height']}, threshold={self.obstacle_threshold} pts, "
            f"radius={self.agent_radius} m, stop<{self.stop_distance:.2f} m, "
            f"p_random={self.controller.random_action_prob})"
        )

    # ------------------------------------------------------------------ state
    def reset(self, env_index: int | None = None) -> None:
        """Forget the map of one env (or of all when ``env_index`` is None)."""
        if env_index is None:
            self._envs.clear()
        else:
            self._envs.pop(int(env_index), None)

    def seed(self, seed: int | None) -> None:
        """Reseed the escape actions."""
        self.controller.seed(seed)

    def env_state(self, env_index: int = 0) -> _EnvState:
        """The agent's memory for one env (map, planner, last status); created on demand."""
        st = self._envs.get(int(env_index))
        if st is None:
            st = _EnvState(ObstacleMapper(**self._mapper_kwargs), FMMPlanner(**self._planner_kwargs))
            self._envs[int(env_index)] = st
        return st

    # ------------------------------------------------------------------ acting
    def predict(
        self,
        observation: Mapping[str, Any],
        state: Any = None,
        episode_start: np.ndarray | Sequence[bool] | bool | None = None,
        deterministic: bool = True,
    ) -> tuple[np.ndarray, Any]:
        """Actions for one observation or a batch, like an SB3 model's ``predict``.

        Args:
            observation: The env's observation dict (``depth`` ``(1, H, W)``, ``pointgoal``,
                ``pose_estimate``), or a VecEnv batch with a leading env dimension.
            state: Ignored and returned unchanged (the agent keeps its maps itself).
            episode_start: Per env, whether this observation starts an episode (resets that
                env's map). An observation whose ``prev_action`` is ``NO_ACTION`` also does.
            deterministic: Accepted for interface compatibility; the paper's random escape
                actions are part of this agent and come from its seeded generator (set
                ``random_action_prob=0`` for a fully deterministic agent).

        Returns:
            ``(actions, state)``: an int64 array of shape ``()`` for a single observation or
            ``(n_envs,)`` for a batch.
        """
        if not isinstance(observation, Mapping):
            raise TypeError(f"observation must be a dict of arrays, got {type(observation).__name__}")
        for key in ("depth", "pointgoal", self.pose_key):
            if key not in observation:
                hint = (
                    " (make the env with expose_pose=True so the localization wrapper exposes it)"
                    if key == self.pose_key
                    else ""
                )
                raise KeyError(f"ClassicAgent needs observation[{key!r}]{hint}")
        depth = np.asarray(observation["depth"])
        if depth.ndim == 3:
            batched, n = False, 1
        elif depth.ndim == 4:
            batched, n = True, depth.shape[0]
        else:
            raise ValueError(f"depth observation must be (1, H, W) or (n, 1, H, W), got {depth.shape}")
        depth = depth.reshape(n, -1)
        goals = np.asarray(observation["pointgoal"], dtype=np.float64).reshape(n, 2)
        poses = np.asarray(observation[self.pose_key], dtype=np.float64).reshape(n, -1)
        if poses.shape[1] != 3:
            raise ValueError(f"observation[{self.pose_key!r}] must hold (x, y, yaw), got {poses.shape}")
        prev = observation.get("prev_action")
        prev_a = None if prev is None else np.asarray(prev).reshape(n)
        starts = np.zeros(n, dtype=bool)
        if episode_start is not None:
            starts = np.broadcast_to(np.asarray(episode_start, dtype=bool).reshape(-1), (n,))
        actions = np.empty(n, dtype=np.int64)
        for i in range(n):
            if starts[i] or (prev_a is not None and int(prev_a[i]) == NO_ACTION):
                self.reset(i)
            actions[i] = self.act(depth[i], goals[i], poses[i], env_index=i)
        return (actions if batched else actions.reshape(())), state

    def act(
        self,
        depth: np.ndarray,
        pointgoal: Sequence[float],
        pose: Sequence[float],
        env_index: int = 0,
    ) -> int:
        """One decision from one env's normalized depth, point-goal and pose estimates.

        Args:
            depth: The env's normalized depth observation (``H * W`` values).
            pointgoal: Estimated ``(distance, angle)`` of the goal in the agent frame.
            pose: Estimated ``(x, y, yaw)`` in the episode's start frame.
            env_index: Which env's map to use.

        Returns:
            The action code.
        """
        st = self.env_state(env_index)
        pose = np.asarray(pose, dtype=np.float64).reshape(3)
        if not np.all(np.isfinite(pose)) or not np.all(np.isfinite(np.asarray(pointgoal, float))):
            raise ValueError(f"pose {pose} and pointgoal {pointgoal} estimates must be finite")
        goal_dist = float(pointgoal[0])
        goal = np.asarray(agent_to_world(pose, polar_to_cartesian(goal_dist, float(pointgoal[1]))))
        st.goal, st.steps = goal, st.steps + 1
        mapper = st.mapper
        mapper.update(depth, pose)
        blocked = (
            st.prev_action == MOVE_FORWARD
            and st.prev_pose is not None
            and math.hypot(*(pose[:2] - st.prev_pose[:2])) < 0.2 * self.forward_step
        )
        force_turn = blocked and self.on_blocked == "turn_right"
        if blocked and self.on_blocked == "mark":
            # the body touched something ahead: mark where (a band in front of the agent)
            marked = [
                mapper.mark_obstacle((pose[0] + r * math.cos(pose[2] + da),
                                      pose[1] + r * math.sin(pose[2] + da)))
                for r in (self.agent_radius + 0.5 * mapper.cell_size,
                          self.agent_radius + 1.5 * mapper.cell_size)
                for da in _BLOCKED_ARC
            ]  # fmt: skip
            # nothing new to mark: the obstacle was already mapped, turn away (reference)
            force_turn = not any(marked)
            st.counters["blocked"] = st.counters.get("blocked", 0) + 1
        st.prev_pose = pose
        if goal_dist < self.stop_distance:
            st.status, st.waypoint = "stop", goal
            st.prev_action = STOP
            return STOP
        st.waypoint = self._waypoint(st, pose, goal)
        if force_turn:
            action = TURN_RIGHT
        else:
            action = self.controller.act(pose, st.waypoint, goal_dist, self.stop_distance)
        st.prev_action = int(action)
        return int(action)

    def _waypoint(self, st: _EnvState, pose: np.ndarray, goal: np.ndarray) -> np.ndarray:
        """Plan and pick the waypoint; falls back gracefully when there is no path."""
        mapper = st.mapper
        try:
            mapper.ensure_contains(np.minimum(pose[:2], goal) - 1.0, np.maximum(pose[:2], goal) + 1.0)
        except ValueError:
            st.status = "goal_off_map"
            return goal
        for attempt in range(2):
            try:
                plan = st.planner.plan(mapper.obstacles, mapper.origin, pose[:2], goal, mapper.version)
            except NoPathError:
                if attempt == 0:
                    # the map encloses the goal (mapping or localization error): start afresh
                    st.counters["map_resets"] = st.counters.get("map_resets", 0) + 1
                    mapper.reset()
                    mapper.ensure_contains(np.minimum(pose[:2], goal) - 1.0, np.maximum(pose[:2], goal) + 1.0)
                    st.planner.reset()
                    continue
                st.status = "no_path"
                return goal
            st.status = "replanned" if plan.replanned else "cached"
            st.plan_distance = plan.distance
            return plan.waypoint
        return goal  # pragma: no cover - the loop always returns


def _unwrap(env: Any) -> Any:
    """The base env of a gymnasium env or of the first env of an SB3 VecEnv."""
    if hasattr(env, "env_method") and hasattr(env, "num_envs"):
        envs = getattr(env, "envs", None)
        if envs:
            return envs[0].unwrapped
        raise TypeError("from_env reads the env's settings in-process: pass a DummyVecEnv or one env")
    return getattr(env, "unwrapped", env)


def _find_param(base: Any, contract: Mapping[str, Any], name: str) -> Any:
    """Look a task / motion parameter up on the env (attribute, config or contract)."""
    if name in contract:
        return contract[name]
    for holder in (base, getattr(base, "config", None), getattr(base, "task", None),
                   getattr(base, "motion", None), getattr(base, "sim", None)):  # fmt: skip
        if holder is None:
            continue
        if isinstance(holder, Mapping) and name in holder:
            return holder[name]
        value = getattr(holder, name, None)
        if isinstance(value, (int, float)):
            return value
    return None
