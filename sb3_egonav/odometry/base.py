"""The odometer protocol and the odometers without a network (no torch): the oracle (the true
egomotion) and dead reckoning (the nominal motion of each action)."""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import numpy as np

from sb3_egonav.actions import lookup_motion, nominal_motion_table
from sb3_egonav.envs.config import ODOMETER_FRAME_KEY

__all__ = ["BaseOdometer", "OracleOdometer", "DeadReckoningOdometer", "odometer_view", "odometer_contract"]


def odometer_view(obs: Mapping[str, Any], info: Mapping[str, Any] | None) -> Mapping[str, Any]:
    """The observation an odometer reads: ``obs`` with its frames replaced by the odometer
    camera's (``info["odometer_frame"]``) when the env has one, else ``obs`` itself."""
    frame = None if info is None else info.get(ODOMETER_FRAME_KEY)
    return obs if frame is None else {**obs, **frame}


def odometer_contract(env: Any) -> Any:
    """The sensor contract of the frames an env's odometer reads: ``odometer_contract()`` of the
    base env where it has one (the odometer camera's), else its ``sensor_contract()``."""
    base = getattr(env, "unwrapped", env)
    fn = getattr(base, "odometer_contract", None)
    return fn() if callable(fn) else base.sensor_contract()


class BaseOdometer:
    """Protocol of every odometer the localization wrappers use."""

    def predict(
        self, src_obs: Any, tgt_obs: Any, action: int, info: Mapping[str, Any] | None = None
    ) -> np.ndarray:
        """Egomotion ``(dx, dy, dz, dyaw)`` of the step from ``src_obs`` to ``tgt_obs``.

        Args:
            src_obs: Observation dict before the step.
            tgt_obs: Observation dict after the step.
            action: The action taken.
            info: The step's info dict (only privileged odometers read it).

        Returns:
            float64 array of shape (4,).
        """
        raise NotImplementedError

    def check_compatible(self, sensor_contract: Mapping[str, Any]) -> None:  # noqa: B027
        """Raise ``ValueError`` if this odometer cannot read the env's observations."""

    def reset(self) -> None:  # noqa: B027
        """Called at the start of every episode (stateless odometers do nothing)."""


class OracleOdometer(BaseOdometer):
    """Returns the true egomotion of the step (``info["egomotion"]``)."""

    def predict(
        self, src_obs: Any, tgt_obs: Any, action: int, info: Mapping[str, Any] | None = None
    ) -> np.ndarray:
        """The true egomotion from ``info`` (raises ``ValueError`` without it)."""
        if info is None or "egomotion" not in info:
            raise ValueError("OracleOdometer needs the step's info with an 'egomotion' entry")
        return np.asarray(info["egomotion"], dtype=np.float64).reshape(4).copy()

    def __repr__(self) -> str:
        """Short description."""
        return "OracleOdometer()"


class DeadReckoningOdometer(BaseOdometer):
    """Nominal motion per action: forward step along the heading, turns on the spot, STOP zero.

    Args:
        forward_step: MOVE_FORWARD displacement in metres.
        turn_angle: TURN_LEFT / TURN_RIGHT rotation in degrees.
    """

    def __init__(self, forward_step: float = 0.25, turn_angle: float = 10.0) -> None:
        self._table = nominal_motion_table(forward_step, turn_angle)  # validates
        self.forward_step = float(forward_step)
        self.turn_angle = float(turn_angle)

    def motion(self, action: int) -> np.ndarray:
        """The nominal egomotion of ``action`` (float64 (4,))."""
        return lookup_motion(self._table, action)

    def predict(
        self, src_obs: Any, tgt_obs: Any, action: int, info: Mapping[str, Any] | None = None
    ) -> np.ndarray:
        """The nominal egomotion of ``action`` (observations are ignored)."""
        return self.motion(action)

    def __repr__(self) -> str:
        """Short description."""
        return f"DeadReckoningOdometer(forward_step={self.forward_step}, turn_angle={self.turn_angle})"
