"""Pinhole camera description (pure data): resolution, field of view, mounting and intrinsics."""

from __future__ import annotations

import math
from dataclasses import dataclass

__all__ = ["CameraSpec"]


@dataclass(frozen=True)
class CameraSpec:
    """A forward-looking pinhole camera rigidly mounted on the agent.

    Attributes:
        width, height: image size in pixels.
        hfov: horizontal field of view in degrees (``0 < hfov < 180``).
        camera_height: height of the optical centre above the floor in metres.
        tilt: pitch in degrees, negative looks down (the 2021 challenge uses -20).
        near, far: clipping planes of the renderer in metres.
    """

    width: int = 64
    height: int = 64
    hfov: float = 90.0
    camera_height: float = 1.25
    tilt: float = 0.0
    near: float = 0.01
    far: float = 10.5

    def __post_init__(self) -> None:
        if int(self.width) != self.width or int(self.height) != self.height:
            raise ValueError(f"camera width/height must be integers, got {self.width}x{self.height}")
        if not (8 <= self.width <= 2048 and 8 <= self.height <= 2048):
            raise ValueError(
                f"camera resolution {self.width}x{self.height} out of range: each side in [8, 2048]"
            )
        if not (0.0 < self.hfov < 180.0):
            raise ValueError(f"hfov must be in (0, 180) degrees, got {self.hfov}")
        if not (-90.0 < self.tilt < 90.0):
            raise ValueError(f"camera tilt must be in (-90, 90) degrees, got {self.tilt}")
        if not (self.camera_height > 0.0):
            raise ValueError(f"camera_height must be > 0 m, got {self.camera_height}")
        if not (0.0 < self.near < self.far):
            raise ValueError(f"need 0 < near < far, got near={self.near}, far={self.far}")

    @property
    def aspect(self) -> float:
        """Width over height."""
        return self.width / self.height

    @property
    def vfov(self) -> float:
        """Vertical field of view in degrees (square pixels)."""
        return math.degrees(2.0 * math.atan(math.tan(math.radians(self.hfov) / 2.0) / self.aspect))

    def intrinsics(self) -> tuple[float, float, float, float]:
        """``(fx, fy, cx, cy)`` in pixels.

        Pixel ``(u, v)`` (column, row, integers, row 0 at the top) looks along the camera-frame ray
        ``((u - cx) / fx, (v - cy) / fy, 1)`` with x right, y down, z along the optical axis; the
        depth image holds the z component (distance along the optical axis), as Habitat's does.
        """
        fx = (self.width / 2.0) / math.tan(math.radians(self.hfov) / 2.0)
        return fx, fx, (self.width - 1) / 2.0, (self.height - 1) / 2.0
