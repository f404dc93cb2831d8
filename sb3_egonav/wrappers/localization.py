"""Localization wrappers: where the agent thinks it is, and so where it thinks the goal is.

Every wrapper replaces the env's ``pointgoal`` observation (the GPS+Compass reading) with its
own estimate, in the same form — float32 ``(distance, angle)`` of the goal in the current agent
frame — so one policy runs with any of them:

* :class:`GTLocalization` — the GPS+Compass: the true goal (pass-through).
* :class:`NoLocalization` — the goal is given once at the start, in the start frame, and held
  fixed (the paper's no-localization baseline).
* :class:`DeadReckoning` — integrates the nominal motion of each action (forward step along the
  heading, the preset's turn angle). On a collision or under actuation noise the true motion
  differs, and dead reckoning never finds out.
* :class:`EgoLocalization` — integrates an odometer's egomotion estimate each step, as the
  paper: ``g_t = inv(T_t->t-1) @ g_t-1``. The odometer sees the previous and the current
  observation and the action, and can be replaced at any time (:meth:`~EgoLocalization.set_odometer`,
  :func:`sb3_egonav.wrappers.swap_odometer`).

Each wrapper keeps, in ``info`` of every reset and step:

* ``"pose_estimate"``: float64 ``(x, y, yaw)``, the estimated pose in the world frame (the
  known start pose composed with the integrated egomotion);
* ``"pointgoal_estimate"``: float64 ``(distance, angle)``, the estimated goal (as observed).

With ``expose_pose=True`` the observation also gets ``"pose_estimate"``: float32 ``(3,)``, the
estimated pose relative to the episode's start frame (for map-building agents).

With ``goal_margin=m`` the observed goal distance is the estimate plus ``m`` metres (the angle and
``info["pointgoal_estimate"]`` unchanged). A policy that learned to stop once its goal reading is
within the success radius then stops ``m`` closer to where it believes the goal is: a margin for
the localization error accumulated by the time it stops, which otherwise puts many stops just
outside the radius (see the docs' localization page for the measured trade of success and SPL).
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any, SupportsFloat

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from sb3_egonav.geometry import (
    apply_egomotion_to_goal,
    cartesian_to_polar,
    compose,
    egomotion,
    polar_to_cartesian,
)
from sb3_egonav.odometry.base import odometer_contract, odometer_view
from sb3_egonav.odometry.spec import nominal_motion, resolve_odometer

__all__ = [
    "LOCALIZATION_KINDS",
    "LocalizationWrapper",
    "LocalizationEstimate",
    "localization_space",
    "check_goal_margin",
    "GTLocalization",
    "NoLocalization",
    "DeadReckoning",
    "EgoLocalization",
    "make_localization",
    "resolve_odometer",
    "nominal_motion",
]

#: Valid ``kind`` values of :func:`make_localization`.
LOCALIZATION_KINDS = ("gt", "none", "dead_reckoning", "ego")
POSE_KEY = "pose_estimate"


class LocalizationEstimate:
    """One episode's integrated estimate: the start pose, the pose since the start and the goal.

    The per-env wrappers and :class:`~sb3_egonav.wrappers.vec_localization.VecLocalization` keep
    one each, so both integrate egomotion the same way.

    Args:
        passthrough_goal: Take the goal and pose from the env (ground-truth localization).
        expose_pose: Add the observation key ``"pose_estimate"`` (pose relative to the start).
        goal_margin: Metres added to the observed goal distance (see the module docstring).

    Raises:
        ValueError: ``goal_margin`` is not a finite number in [0, 2].
    """

    def __init__(self, passthrough_goal: bool = False, expose_pose: bool = False, goal_margin: float = 0.0) -> None:
        self.passthrough_goal = bool(passthrough_goal)
        self.expose_pose = bool(expose_pose)
        self.goal_margin = check_goal_margin(goal_margin)
        self.start_pose = np.zeros(3)
        self.rel_pose: tuple[float, float, float] = (0.0, 0.0, 0.0)
        self.goal: tuple[float, float] = (0.0, 0.0)

    def reset(self, obs: Mapping[str, Any], info: Mapping[str, Any]) -> None:
        """Start at the (known) start pose and true goal of a new episode."""
        start = info.get("start_pose", info.get("pose"))
        if start is None:
            raise KeyError("localization wrappers need info['start_pose'] or info['pose'] at reset")
        self.start_pose = np.asarray(start, dtype=np.float64).reshape(3).copy()
        self.rel_pose = (0.0, 0.0, 0.0)
        pg = np.asarray(obs["pointgoal"], dtype=np.float64)
        self.goal = polar_to_cartesian(float(pg[0]), float(pg[1]))

    def follow_env(self, obs: Mapping[str, Any], info: Mapping[str, Any]) -> None:
        """Take this step's goal and pose from the env (ground truth)."""
        pg = np.asarray(obs["pointgoal"], dtype=np.float64)
        self.goal = polar_to_cartesian(float(pg[0]), float(pg[1]))
        d = egomotion(self.start_pose, info["pose"])
        self.rel_pose = (d[0], d[1], d[3])

    def integrate(self, delta: Any) -> None:
        """Apply one step's egomotion estimate ``(dx, dy, dz, dyaw)`` to the goal and pose."""
        delta = np.asarray(delta, dtype=np.float64)
        if delta.shape != (4,) or not np.all(np.isfinite(delta)):
            raise ValueError(f"egomotion estimate must be 4 finite numbers (dx, dy, dz, dyaw), got {delta}")
        self.goal = apply_egomotion_to_goal(self.goal, delta)
        self.rel_pose = compose(self.rel_pose, delta)

    @property
    def pose_estimate(self) -> np.ndarray:
        """Estimated world pose ``(x, y, yaw)``."""
        return np.asarray(compose(self.start_pose, self.rel_pose), dtype=np.float64)

    @property
    def relative_pose_estimate(self) -> np.ndarray:
        """Estimated pose ``(x, y, yaw)`` in the episode's start frame."""
        return np.asarray(self.rel_pose, dtype=np.float64)

    @property
    def goal_estimate(self) -> np.ndarray:
        """Estimated goal ``(distance, angle)`` in the current agent frame."""
        return np.asarray(cartesian_to_polar(*self.goal), dtype=np.float64)

    def observe(self, obs: Mapping[str, Any], info: dict[str, Any]) -> dict[str, Any]:
        """``obs`` with the estimated goal (and pose); the estimates written into ``info``."""
        out = dict(obs)
        goal = np.asarray(obs["pointgoal"], dtype=np.float64) if self.passthrough_goal else self.goal_estimate
        if not self.passthrough_goal or self.goal_margin:
            out["pointgoal"] = np.array([goal[0] + self.goal_margin, goal[1]], dtype=np.float32)
        if self.expose_pose:
            out[POSE_KEY] = self.relative_pose_estimate.astype(np.float32)
        info["pose_estimate"] = self.pose_estimate
        info["pointgoal_estimate"] = goal
        return out


def check_goal_margin(goal_margin: Any) -> float:
    """``goal_margin`` as a float, checked to be a finite number of metres in [0, 2].

    Raises:
        ValueError: Not such a number.
    """
    try:
        m = float(goal_margin)
    except (TypeError, ValueError):
        raise ValueError(f"goal_margin must be a number of metres, got {goal_margin!r}") from None
    if not np.isfinite(m) or not 0.0 <= m <= 2.0:
        raise ValueError(f"goal_margin must be a distance in [0, 2] metres, got {goal_margin!r}")
    return m


def localization_space(space: gym.Space, expose_pose: bool, owner: str) -> spaces.Dict:
    """The observation space a localization layer gives for an env's ``space``.

    Raises:
        TypeError: ``space`` is not a ``Dict`` with a ``"pointgoal"`` key.
        ValueError: ``expose_pose`` on a space that already has ``"pose_estimate"``.
    """
    if not isinstance(space, spaces.Dict) or "pointgoal" not in space.spaces:
        raise TypeError(f"{owner} needs a Dict observation space with a 'pointgoal' key, got {space}")
    if expose_pose and POSE_KEY in space.spaces:
        raise ValueError(f"observation already has a {POSE_KEY!r} key (two localization layers?)")
    if not expose_pose:
        return space
    return spaces.Dict({**space.spaces, POSE_KEY: spaces.Box(-np.inf, np.inf, shape=(3,), dtype=np.float32)})


class LocalizationWrapper(gym.Wrapper):
    """Base class: integrates a per-step egomotion estimate into a goal and pose estimate.

    Subclasses implement :meth:`estimate_egomotion`.

    Args:
        env: A PointNav env (or wrapper stack) with a ``Dict`` observation holding
            ``"pointgoal"``, and ``info["pose"]`` (plus ``info["start_pose"]`` at reset).
        expose_pose: Add the observation key ``"pose_estimate"`` (pose relative to the start).
        goal_margin: Metres added to the observed goal distance (see the module docstring).
    """

    #: Pass the env's pointgoal through unchanged (ground-truth localization).
    passthrough_goal = False

    def __init__(self, env: gym.Env, expose_pose: bool = False, goal_margin: float = 0.0) -> None:
        super().__init__(env)
        space = localization_space(env.observation_space, expose_pose, type(self).__name__)
        self.expose_pose = bool(expose_pose)
        if self.expose_pose:
            self.observation_space = space
        self._estimate = LocalizationEstimate(self.passthrough_goal, self.expose_pose, goal_margin)
        self.goal_margin = self._estimate.goal_margin
        self._prev_obs: Any = None

    # -- to implement -------------------------------------------------------------
    def estimate_egomotion(
        self, src_obs: Any, tgt_obs: Any, action: int, info: Mapping[str, Any]
    ) -> np.ndarray:
        """Estimated egomotion ``(dx, dy, dz, dyaw)`` of the step just taken; the observations
        are what an odometer reads (:func:`~sb3_egonav.odometry.base.odometer_view`)."""
        raise NotImplementedError

    def on_reset(self, obs: Any, info: Mapping[str, Any]) -> None:  # noqa: B027
        """Hook called after every reset."""

    # -- gymnasium API ------------------------------------------------------------
    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[Any, dict[str, Any]]:
        """Reset the env; the estimate starts at the (known) start pose and true goal."""
        obs, info = self.env.reset(seed=seed, options=options)
        self._estimate.reset(obs, info)
        self._prev_obs = odometer_view(obs, info)
        self.on_reset(obs, info)
        return self._estimate.observe(obs, info), info

    def step(self, action: Any) -> tuple[Any, SupportsFloat, bool, bool, dict[str, Any]]:
        """Step the env and integrate this step's egomotion estimate."""
        if self._prev_obs is None:
            raise RuntimeError("call reset() before step()")
        obs, reward, terminated, truncated, info = self.env.step(action)
        a = int(np.asarray(action).reshape(()))
        seen = odometer_view(obs, info)
        if self.passthrough_goal:
            self._estimate.follow_env(obs, info)
        else:
            self._estimate.integrate(self.estimate_egomotion(self._prev_obs, seen, a, info))
        self._prev_obs = seen
        return self._estimate.observe(obs, info), reward, terminated, truncated, info

    # -- helpers --------------------------------------------------------------------
    @property
    def pose_estimate(self) -> np.ndarray:
        """Estimated world pose ``(x, y, yaw)``."""
        return self._estimate.pose_estimate

    @property
    def relative_pose_estimate(self) -> np.ndarray:
        """Estimated pose ``(x, y, yaw)`` in the episode's start frame."""
        return self._estimate.relative_pose_estimate

    @property
    def goal_estimate(self) -> np.ndarray:
        """Estimated goal ``(distance, angle)`` in the current agent frame."""
        return self._estimate.goal_estimate


class GTLocalization(LocalizationWrapper):
    """Ground-truth localization (the GPS+Compass): the env's pointgoal, unchanged.

    Adds ``info["pose_estimate"]`` (the true pose) and ``info["pointgoal_estimate"]``.
    """

    passthrough_goal = True

    def estimate_egomotion(
        self, src_obs: Any, tgt_obs: Any, action: int, info: Mapping[str, Any]
    ) -> np.ndarray:
        """The true egomotion (unused by the goal, which is passed through)."""
        return np.asarray(info["egomotion"], dtype=np.float64)


class NoLocalization(LocalizationWrapper):
    """No localization: the goal given at the start (in the start frame) is held fixed."""

    def estimate_egomotion(
        self, src_obs: Any, tgt_obs: Any, action: int, info: Mapping[str, Any]
    ) -> np.ndarray:
        """Zero: the agent never updates its belief."""
        return np.zeros(4)


class DeadReckoning(LocalizationWrapper):
    """Dead reckoning: integrate the nominal motion of each action
    (a :class:`~sb3_egonav.odometry.DeadReckoningOdometer`).

    Args:
        env: The env.
        forward_step: MOVE_FORWARD displacement in metres (default: the env's configuration).
        turn_angle: Turn angle in degrees (default: the env's configuration).
        expose_pose: Add the observation key ``"pose_estimate"``.
        goal_margin: Metres added to the observed goal distance.
    """

    def __init__(
        self,
        env: gym.Env,
        forward_step: float | None = None,
        turn_angle: float | None = None,
        expose_pose: bool = False,
        goal_margin: float = 0.0,
    ) -> None:
        super().__init__(env, expose_pose=expose_pose, goal_margin=goal_margin)
        from sb3_egonav.odometry.odometer import (
            DeadReckoningOdometer,  # torch (moves to a light module)
        )

        fwd, turn = nominal_motion(env)
        self.odometer = DeadReckoningOdometer(
            fwd if forward_step is None else forward_step, turn if turn_angle is None else turn_angle
        )
        self.forward_step = self.odometer.forward_step
        self.turn_angle = self.odometer.turn_angle

    def estimate_egomotion(
        self, src_obs: Any, tgt_obs: Any, action: int, info: Mapping[str, Any]
    ) -> np.ndarray:
        """The nominal motion of ``action``."""
        return self.odometer.predict(src_obs, tgt_obs, action)


class EgoLocalization(LocalizationWrapper):
    """Ego-localization: integrate an odometer's egomotion estimate every step (the paper).

    Args:
        env: The env.
        odometer: An odometer (see :func:`resolve_odometer` for the accepted forms).
        expose_pose: Add the observation key ``"pose_estimate"``.
        device: Device of an odometer loaded from a checkpoint.
        check: Check the odometer's input contract against the env's odometer frames
            (``env.unwrapped.odometer_contract()``: the odometer camera's when the env has one).
        goal_margin: Metres added to the observed goal distance.

    Raises:
        ValueError: No odometer, or one whose checkpoint does not match the env's sensors.
    """

    def __init__(
        self,
        env: gym.Env,
        odometer: Any,
        expose_pose: bool = False,
        device: str = "cpu",
        check: bool = True,
        goal_margin: float = 0.0,
    ) -> None:
        super().__init__(env, expose_pose=expose_pose, goal_margin=goal_margin)
        self.device = device
        self.odometer: Any = None
        self.set_odometer(odometer, check=check)

    def set_odometer(self, odometer: Any, check: bool = True) -> None:
        """Replace the odometer (the integrated estimate so far is kept).

        Args:
            odometer: An odometer object, checkpoint path, checkpoint bytes, ``"oracle"`` or
                ``"dead_reckoning"``.
            check: Check its input contract against the env's sensors.
        """
        odo = resolve_odometer(odometer, self.env, device=self.device)
        base = self.env.unwrapped
        if check and hasattr(odo, "check_compatible") and callable(getattr(base, "sensor_contract", None)):
            odo.check_compatible(odometer_contract(base))
        self.odometer = odo

    def on_reset(self, obs: Any, info: Mapping[str, Any]) -> None:
        """Reset the odometer's per-episode state, if it has any."""
        reset = getattr(self.odometer, "reset", None)
        if callable(reset):
            reset()

    def estimate_egomotion(
        self, src_obs: Any, tgt_obs: Any, action: int, info: Mapping[str, Any]
    ) -> np.ndarray:
        """The odometer's estimate for the pair ``(src_obs, tgt_obs)`` and ``action``."""
        return self.odometer.predict(src_obs, tgt_obs, action, info=info)


def make_localization(
    env: gym.Env,
    kind: str = "gt",
    odometer: Any = None,
    expose_pose: bool = False,
    goal_margin: float = 0.0,
    **kwargs: Any,
) -> LocalizationWrapper:
    """Wrap an env with a localization layer.

    Args:
        env: A PointNav env.
        kind: ``"gt"``, ``"none"``, ``"dead_reckoning"`` or ``"ego"``.
        odometer: For ``"ego"``: an Odometer, a checkpoint path, checkpoint bytes, ``"oracle"``
            or ``"dead_reckoning"`` (required).
        expose_pose: Add the observation key ``"pose_estimate"``.
        goal_margin: Metres added to the observed goal distance, so that the policy stops
            closer to the estimated goal (a margin for the localization error; 0: none).
        **kwargs: Further arguments of the wrapper class (e.g. ``device`` for ``"ego"``,
            ``forward_step`` / ``turn_angle`` for ``"dead_reckoning"``).

    Raises:
        ValueError: Unknown ``kind``, ``"ego"`` without an odometer, an odometer for another
            kind, or an odometer whose checkpoint does not match the env.
    """
    if kind not in LOCALIZATION_KINDS:
        raise ValueError(f"unknown localization {kind!r}; choose one of {LOCALIZATION_KINDS}")
    if kind == "ego":
        if odometer is None:
            raise ValueError(
                "localization='ego' needs odometer=...: a checkpoint path, 'pretrained:<name>' (a "
                "bundled odometer, e.g. 'pretrained:noiseless'), an Odometer, 'oracle' or "
                "'dead_reckoning' (on the command line: --localization ego --odometer ...)"
            )
        return EgoLocalization(env, odometer, expose_pose=expose_pose, goal_margin=goal_margin, **kwargs)
    if odometer is not None:
        raise ValueError(f"odometer is only used with localization='ego', not {kind!r}")
    cls = {"gt": GTLocalization, "none": NoLocalization, "dead_reckoning": DeadReckoning}[kind]
    return cls(env, expose_pose=expose_pose, goal_margin=goal_margin, **kwargs)
