"""Geometric odometry: point-cloud registration between consecutive depth frames.

A classic localizer standing in for the paper's ORB-SLAM2: both depth frames become point
clouds in their agent frames, and `small_gicp <https://github.com/koide3/small_gicp>`_'s
GICP registration estimates the target frame's pose in the source frame, starting from the
nominal motion of the action, or from another odometer's estimate (``initial``, e.g. a learned
visual odometer: the registration then refines the network's estimate). It is an optional dependency
(``pip install sb3_egonav[classic]``, or ``pip install small_gicp``).

:class:`GeometricOdometer` has the odometers' call
``predict(src_obs, tgt_obs, action, info) -> (dx, dy, dz, dyaw)``, so the localization wrappers
use it like the learned one. When the registration fails (too few points, no convergence, or
a result implausibly far from the initial guess) it returns the initial guess, i.e. it falls
back to dead reckoning (or to the ``initial`` odometer) for that step.

``resolve_odometer`` builds it from the strings ``"gicp"`` (from the nominal motion) and
``"<odometer>+gicp"`` (e.g. ``"pretrained:noisy+gicp"``: the bundled noisy VO, refined).
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np

from sb3_egonav.actions import STOP, lookup_motion, nominal_motion_table
from sb3_egonav.envs.config import SensorContract
from sb3_egonav.odometry.base import odometer_contract
from sb3_egonav.sim.camera import camera_rays, depth_to_points

__all__ = ["GeometricOdometer", "require_small_gicp"]


def require_small_gicp() -> Any:
    """Import and return :mod:`small_gicp`, with an install hint when it is missing."""
    try:
        import small_gicp
    except ImportError as exc:
        raise ImportError(
            "GeometricOdometer needs the optional dependency small_gicp: "
            "pip install sb3_egonav[classic]  (or: pip install small_gicp)"
        ) from exc
    return small_gicp


class GeometricOdometer:
    """Frame-to-frame GICP odometry on depth point clouds (small_gicp).

    Args:
        sensor_contract: ``env.unwrapped.sensor_contract()`` (width, height, camera_height,
            camera_tilt, min_depth, max_depth).
        intrinsics: ``(fx, fy, cx, cy)`` of the depth camera in pixels.
        forward_step: Nominal MOVE_FORWARD displacement in metres (the initial guess).
        turn_angle: Nominal turn in degrees (the initial guess).
        depth_range: Depths used for registration in metres.
        downsampling: Voxel size of the downsampled clouds in metres.
        max_correspondence_distance: GICP correspondence distance in metres.
        max_iterations: GICP iteration bound.
        min_points: Fewer points (after downsampling) in either cloud falls back to nominal.
        max_deviation: ``(metres, degrees)``: a result further than this from the nominal
            motion falls back to the nominal motion.
        planar: Project the estimate onto the floor plane (``dz = 0``).
        registration_type: small_gicp registration: ``"GICP"``, ``"ICP"`` or ``"PLANE_ICP"``.
        initial: An odometer (``predict(src_obs, tgt_obs, action, info=...)``) whose estimate
            is the initial guess and the fallback, instead of the nominal motion.
    """

    _TYPES = ("GICP", "ICP", "PLANE_ICP")

    def __init__(
        self,
        sensor_contract: Mapping[str, Any],
        intrinsics: Sequence[float],
        forward_step: float = 0.25,
        turn_angle: float = 10.0,
        depth_range: tuple[float, float] = (0.1, 6.0),
        downsampling: float = 0.03,
        max_correspondence_distance: float = 0.3,
        max_iterations: int = 30,
        min_points: int = 50,
        max_deviation: tuple[float, float] = (0.3, 20.0),
        planar: bool = True,
        registration_type: str = "GICP",
        initial: Any = None,
    ) -> None:
        require_small_gicp()
        if initial is not None and not callable(getattr(initial, "predict", None)):
            raise TypeError(f"initial must be an odometer with a predict() method, got {initial!r}")
        SensorContract.camera_of(sensor_contract, "GeometricOdometer")
        if registration_type not in self._TYPES:
            raise ValueError(f"registration_type must be one of {self._TYPES}, got {registration_type!r}")
        if forward_step < 0 or turn_angle < 0:
            raise ValueError("forward_step and turn_angle must be non-negative")
        if not (downsampling > 0 and max_correspondence_distance > 0 and int(max_iterations) >= 1):
            raise ValueError("downsampling, max_correspondence_distance and max_iterations must be positive")
        self.width, self.height = int(sensor_contract["width"]), int(sensor_contract["height"])
        self.camera_height = float(sensor_contract["camera_height"])
        self.min_depth = float(sensor_contract["min_depth"])
        self.max_depth = float(sensor_contract["max_depth"])
        lo, hi = (float(v) for v in depth_range)
        # saturated pixels (at the clip range) carry no geometry
        self.depth_range = (max(lo, self.min_depth + 1e-3), min(hi, self.max_depth - 1e-3))
        if not self.depth_range[0] < self.depth_range[1]:
            raise ValueError(f"depth_range {depth_range} does not overlap the sensor's depth range")
        self.rays = camera_rays(self.width, self.height, intrinsics, float(sensor_contract["camera_tilt"]))
        self.forward_step = float(forward_step)
        self.turn_angle = float(turn_angle)
        self._nominal = nominal_motion_table(self.forward_step, self.turn_angle)
        self.downsampling = float(downsampling)
        self.max_correspondence_distance = float(max_correspondence_distance)
        self.max_iterations = int(max_iterations)
        self.min_points = int(min_points)
        self.max_deviation = (float(max_deviation[0]), math.radians(float(max_deviation[1])))
        self.planar = bool(planar)
        self.registration_type = registration_type
        self.initial = initial
        #: Counts of ``"registered"`` and ``"fallback"`` steps since construction.
        self.stats = {"registered": 0, "fallback": 0}
        # the last target frame and its preprocessed cloud: along an episode it is the next
        # step's source frame, so every frame is preprocessed once
        self._last: tuple[np.ndarray, Any, Any] | None = None

    @classmethod
    def from_env(cls, env: Any, **kwargs: Any) -> GeometricOdometer:
        """Build the odometer from an env's sensor contract, intrinsics and motion settings."""
        base = getattr(env, "unwrapped", env)
        params: dict[str, Any] = {
            "sensor_contract": odometer_contract(base),
            "intrinsics": (getattr(base, "odometer_camera", None) or base.camera).intrinsics(),
        }
        for name in ("forward_step", "turn_angle"):
            for holder in (base, getattr(base, "config", None)):
                value = getattr(holder, name, None) if holder is not None else None
                if isinstance(value, (int, float)):
                    params[name] = float(value)
                    break
        params.update(kwargs)
        return cls(**params)

    # ------------------------------------------------------------------ protocol
    def check_compatible(self, sensor_contract: Mapping[str, Any]) -> None:
        """Any depth camera works; only the image size must match the one given at construction.

        The ``initial`` odometer, if any, is checked too (a learned one has a full contract).
        """
        w, h = sensor_contract.get("width"), sensor_contract.get("height")
        if w is not None and h is not None and (int(w), int(h)) != (self.width, self.height):
            raise ValueError(
                f"GeometricOdometer was built for {self.width}x{self.height} depth, env gives {w}x{h}"
            )
        check = getattr(self.initial, "check_compatible", None)
        if callable(check):
            check(sensor_contract)

    def reset(self) -> None:
        """Start of an episode (resets the ``initial`` odometer, if it has state)."""
        self._last = None
        reset = getattr(self.initial, "reset", None)
        if callable(reset):
            reset()

    def nominal(self, action: int) -> np.ndarray:
        """The nominal egomotion ``(dx, dy, dz, dyaw)`` of an action."""
        return lookup_motion(self._nominal, action)

    def _cloud(self, depth: np.ndarray) -> tuple[Any, Any]:
        small_gicp = require_small_gicp()
        d = np.asarray(depth, dtype=np.float64).reshape(-1)
        if d.size != self.width * self.height:
            raise ValueError(f"depth has {d.size} pixels, expected {self.width}x{self.height}")
        pts = depth_to_points(self.min_depth + d * (self.max_depth - self.min_depth), self.rays,
                              self.camera_height, self.depth_range)  # fmt: skip
        return small_gicp.preprocess_points(pts, downsampling_resolution=self.downsampling, num_threads=1)

    def predict(
        self,
        src_obs: Mapping[str, Any] | np.ndarray,
        tgt_obs: Mapping[str, Any] | np.ndarray,
        action: int,
        info: Mapping[str, Any] | None = None,
    ) -> np.ndarray:
        """Egomotion ``(dx, dy, dz, dyaw)`` of the target frame in the source frame.

        Args:
            src_obs: Observation dict (or its ``depth`` array) before the step.
            tgt_obs: Observation dict (or its ``depth`` array) after the step.
            action: The action taken (its nominal motion is the initial guess, unless an
                ``initial`` odometer gives it).
            info: Passed on to the ``initial`` odometer (the registration itself reads none).

        Returns:
            float64 array of shape (4,).
        """
        small_gicp = require_small_gicp()
        if self.initial is not None and int(action) != STOP:
            guess = np.asarray(self.initial.predict(src_obs, tgt_obs, action, info=info), dtype=np.float64)
            guess = guess.reshape(4).copy()
        else:
            guess = self.nominal(action)
        src_depth = src_obs["depth"] if isinstance(src_obs, Mapping) else src_obs
        tgt_depth = tgt_obs["depth"] if isinstance(tgt_obs, Mapping) else tgt_obs
        if int(action) == STOP:
            return guess
        last = self._last
        src_arr = np.asarray(src_depth)
        if last is not None and last[0].shape == src_arr.shape and np.array_equal(last[0], src_arr):
            src_cloud, src_tree = last[1], last[2]
        else:
            src_cloud, src_tree = self._cloud(src_arr)
        tgt_arr = np.array(tgt_depth, copy=True)
        tgt_cloud, tgt_tree = self._cloud(tgt_arr)
        self._last = (tgt_arr, tgt_cloud, tgt_tree)
        if src_cloud.size() < self.min_points or tgt_cloud.size() < self.min_points:
            self.stats["fallback"] += 1
            return guess
        c, s = math.cos(guess[3]), math.sin(guess[3])
        init = np.array([[c, -s, 0.0, guess[0]], [s, c, 0.0, guess[1]], [0, 0, 1, 0], [0, 0, 0, 1]])
        # T_target_source maps source points into the target's frame: target = src frame
        result = small_gicp.align(
            src_cloud, tgt_cloud, src_tree,
            init_T_target_source=init,
            registration_type=self.registration_type,
            max_correspondence_distance=self.max_correspondence_distance,
            num_threads=1,
            max_iterations=self.max_iterations,
        )  # fmt: skip
        t = np.asarray(result.T_target_source)
        est = np.array([t[0, 3], t[1, 3], 0.0 if self.planar else t[2, 3], math.atan2(t[1, 0], t[0, 0])])
        dev_t = math.hypot(est[0] - guess[0], est[1] - guess[1])
        dev_r = abs(math.remainder(est[3] - guess[3], 2.0 * math.pi))
        if (not result.converged or not np.all(np.isfinite(est)) or dev_t > self.max_deviation[0]
                or dev_r > self.max_deviation[1]):  # fmt: skip
            self.stats["fallback"] += 1
            return guess
        self.stats["registered"] += 1
        return est

    def __repr__(self) -> str:
        """Short description."""
        return (
            f"GeometricOdometer({self.width}x{self.height}, {self.registration_type}, "
            f"voxel={self.downsampling} m"
            + ("" if self.initial is None else f", initial={self.initial!r}") + ")"
        )
