"""Frame-to-keyframe visual odometry: register each frame against an older keyframe.

Integrating frame-to-frame estimates adds every step's error to the pose: ``n`` steps of
independent errors drift like ``sqrt(n)`` single-step errors. :class:`KeyframeOdometer` instead
registers the new frame against a *keyframe* a few steps back, starting the geometric-input
network's refinement (:meth:`Odometer.predict_from`) from the chained estimate; the motion since
the keyframe then carries one registration's error, not the sum of the steps' errors, and the
per-step egomotion handed to the localization wrapper is the difference of two such estimates.
A new keyframe starts when the motion since the current one exceeds a yaw, distance or step
bound (the views must still overlap).

The network must have been trained on multi-step pairs as well (``collect-egomotion --gaps 1 1
2 3 4`` then ``train-odometer``; a pair spanning several steps carries the action code
``NO_ACTION``), else registering across several steps is outside what it learnt and a warning
says so.

Use it as ``make_env(..., localization="ego", odometer="pretrained:noisy+keyframe")`` or wrap an
:class:`~sb3_egonav.odometry.odometer.Odometer` yourself.
"""

from __future__ import annotations

import math
import warnings
from collections.abc import Mapping
from typing import Any

import numpy as np

from sb3_egonav.actions import NO_ACTION, STOP, lookup_motion, nominal_motion_table
from sb3_egonav.geometry import compose, egomotion
from sb3_egonav.odometry.base import BaseOdometer

__all__ = ["KeyframeOdometer"]


class KeyframeOdometer(BaseOdometer):
    """Frame-to-keyframe odometry around a geometric-input :class:`Odometer`.

    Args:
        odometer: A geometric-input odometer (``train-odometer --geometric-inputs``), ideally
            trained with multi-step pairs.
        max_yaw: Start a new keyframe once the estimated rotation since the current one exceeds
            this many degrees (0 < max_yaw <= 90).
        max_distance: ... or the estimated translation exceeds this many metres (> 0).
        max_steps: ... or this many steps have passed (>= 1; 1 is plain frame-to-frame).

    Per-episode state (the keyframe) is cleared by :meth:`reset`, which the localization
    wrappers call at every episode start; a source frame that is not the previous call's target
    (another episode or env) also starts afresh, so a shared instance never mixes streams.

    Raises:
        ValueError: An odometer without geometric inputs, or bounds out of range.
    """

    def __init__(
        self, odometer: Any, max_yaw: float = 15.0, max_distance: float = 0.5, max_steps: int = 3
    ) -> None:
        geometry = (getattr(odometer, "model_config", None) or {}).get("geometry")
        if not callable(getattr(odometer, "predict_from", None)) or not geometry:
            raise ValueError(
                "KeyframeOdometer needs a geometric-input Odometer (train-odometer "
                f"--geometric-inputs), got {odometer!r}"
            )
        if not 0.0 < float(max_yaw) <= 90.0:
            raise ValueError(f"max_yaw must be in (0, 90] degrees, got {max_yaw}")
        if not float(max_distance) > 0.0:
            raise ValueError(f"max_distance must be > 0 metres, got {max_distance}")
        if isinstance(max_steps, bool) or int(max_steps) != max_steps or int(max_steps) < 1:
            raise ValueError(f"max_steps must be an integer >= 1, got {max_steps!r}")
        gaps = list(getattr(odometer, "trained_on", {}).get("gaps", [1]) or [1])
        if max(gaps) < 2 and int(max_steps) > 1:
            warnings.warn(
                "this odometer was trained on consecutive pairs only (no multi-step pairs): "
                "registering against a keyframe several steps back is outside what it learnt",
                UserWarning,
                stacklevel=2,
            )
        self.odometer = odometer
        self.max_yaw = math.radians(float(max_yaw))
        self.max_distance = float(max_distance)
        self.max_steps = int(max_steps)
        # the nominal motion the network's warp was built with (its geometry)
        self._table = nominal_motion_table(float(geometry["forward_step"]), float(geometry["turn_angle"]))
        self.reset()

    def reset(self) -> None:
        """Forget the keyframe (a new episode)."""
        self._key: dict[str, np.ndarray] | None = None
        self._key_to_prev = (0.0, 0.0, 0.0)
        self._steps = 0
        self._last_depth: np.ndarray | None = None

    def check_compatible(self, sensor_contract: Mapping[str, Any]) -> None:
        """The wrapped odometer's check."""
        check = getattr(self.odometer, "check_compatible", None)
        if callable(check):
            check(sensor_contract)

    @staticmethod
    def _frame(obs: Mapping[str, Any]) -> dict[str, np.ndarray]:
        """A copy of the frame's images (the env may reuse its buffers)."""
        out = {"depth": np.array(obs["depth"], dtype=np.float32, copy=True)}
        if obs.get("rgb") is not None:
            out["rgb"] = np.array(obs["rgb"], copy=True)
        return out

    def predict(
        self,
        src_obs: Mapping[str, Any],
        tgt_obs: Mapping[str, Any],
        action: int,
        *,
        info: Mapping[str, Any] | None = None,
    ) -> np.ndarray:
        """Egomotion ``(dx, dy, dz, dyaw)`` of this step (the keyframe estimates' difference)."""
        a = int(action)
        if a == STOP:
            return np.zeros(4)
        src_depth = np.asarray(src_obs["depth"])
        continues = (
            self._key is not None
            and self._last_depth is not None
            and self._last_depth.shape == src_depth.shape
            and np.array_equal(self._last_depth, src_depth)
        )
        if not continues or self._steps == 0:
            # the keyframe is the source frame: a plain frame-to-frame step with the action
            if not continues:
                self._key, self._key_to_prev, self._steps = self._frame(src_obs), (0.0, 0.0, 0.0), 0
            key_to_tgt4 = np.asarray(self.odometer.predict(src_obs, tgt_obs, a), dtype=np.float64)
            key_to_tgt = (float(key_to_tgt4[0]), float(key_to_tgt4[1]), float(key_to_tgt4[3]))
        else:
            guess = compose(self._key_to_prev, lookup_motion(self._table, a))
            refined = self.odometer.predict_from(self._key, tgt_obs, NO_ACTION, guess)
            key_to_tgt = (float(refined[0]), float(refined[1]), float(refined[3]))
        step = np.asarray(egomotion(self._key_to_prev, key_to_tgt), dtype=np.float64)
        self._steps += 1
        self._key_to_prev = key_to_tgt
        if (
            abs(key_to_tgt[2]) > self.max_yaw
            or math.hypot(key_to_tgt[0], key_to_tgt[1]) > self.max_distance
            or self._steps >= self.max_steps
        ):
            self._key, self._key_to_prev, self._steps = self._frame(tgt_obs), (0.0, 0.0, 0.0), 0
        self._last_depth = np.array(tgt_obs["depth"], dtype=np.float32, copy=True)
        return step

    def __repr__(self) -> str:
        return (
            f"KeyframeOdometer({self.odometer!r}, max_yaw={math.degrees(self.max_yaw):g}, "
            f"max_distance={self.max_distance:g}, max_steps={self.max_steps})"
        )
