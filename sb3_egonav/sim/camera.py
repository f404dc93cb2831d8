"""Pinhole camera geometry: the camera description (resolution, field of view, mounting,
intrinsics) and the back-projection of depth images into the agent frame."""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

__all__ = ["CameraSpec", "camera_rays", "check_intrinsics", "depth_to_points"]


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


def check_intrinsics(intrinsics: Sequence[float]) -> tuple[float, float, float, float]:
    """``(fx, fy, cx, cy)`` as floats.

    Raises:
        ValueError: not four finite numbers with ``fx, fy > 0``.
    """
    try:
        fx, fy, cx, cy = (float(v) for v in intrinsics)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"intrinsics must be four numbers (fx, fy, cx, cy), got {intrinsics!r}") from exc
    if not all(math.isfinite(v) for v in (fx, fy, cx, cy)) or fx <= 0.0 or fy <= 0.0:
        raise ValueError(f"intrinsics need finite values and fx, fy > 0, got {intrinsics!r}")
    return fx, fy, cx, cy


def camera_rays(
    width: int,
    height: int,
    intrinsics: Sequence[float],
    camera_tilt: float = 0.0,
) -> np.ndarray:
    """Per-pixel vectors that, times the z-depth, give the point in the agent frame.

    Pixel ``(u, v)`` (integer column and row, u to the right, v down; the camera's
    convention: it looks along ``((u - cx) / fx, (v - cy) / fy, 1)``) seen at z-depth ``d`` along the optical axis lies at ``d * ray + (0, 0, camera_height)`` in the
    agent frame (x forward, y left, z up).

    Args:
        width: Image width in pixels.
        height: Image height in pixels.
        intrinsics: ``(fx, fy, cx, cy)`` in pixels.
        camera_tilt: Camera pitch in degrees, negative looks down.

    Returns:
        float64 array ``(height * width, 3)`` in row-major pixel order.
    """
    if int(width) < 1 or int(height) < 1:
        raise ValueError(f"image size must be positive, got {width}x{height}")
    fx, fy, cx, cy = check_intrinsics(intrinsics)
    u = (np.arange(int(width), dtype=np.float64) - cx) / fx
    v = (np.arange(int(height), dtype=np.float64) - cy) / fy
    uu, vv = np.meshgrid(u, v)  # (H, W): optical x right, optical y down, per unit depth
    t = math.radians(float(camera_tilt))
    forward = np.array([math.cos(t), 0.0, math.sin(t)])
    right = np.array([0.0, -1.0, 0.0])
    down = np.array([math.sin(t), 0.0, -math.cos(t)])
    rays = forward[None, :] + uu.reshape(-1, 1) * right[None, :] + vv.reshape(-1, 1) * down[None, :]
    return rays


def depth_to_points(
    depth_m: np.ndarray,
    rays: np.ndarray,
    camera_height: float,
    depth_range: tuple[float, float] = (0.1, 4.0),
) -> np.ndarray:
    """Egocentric point cloud of a metric z-depth image.

    Args:
        depth_m: Depth in metres, any shape with ``rays.shape[0]`` elements (e.g. ``(1, H, W)``).
        rays: Output of :func:`camera_rays` for the image.
        camera_height: Height of the camera above the floor in metres.
        depth_range: Keep pixels with ``lo <= depth <= hi``.

    Returns:
        float64 ``(N, 3)`` points in the agent frame (z = height above the floor).
    """
    d = np.asarray(depth_m, dtype=np.float64).reshape(-1)
    if d.shape[0] != rays.shape[0]:
        raise ValueError(f"depth has {d.shape[0]} pixels but the rays are for {rays.shape[0]}")
    keep = (d >= depth_range[0]) & (d <= depth_range[1])
    pts = rays[keep] * d[keep, None]
    pts[:, 2] += float(camera_height)
    return pts
