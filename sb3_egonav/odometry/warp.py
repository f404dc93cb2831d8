"""Geometric input channels for VO networks: the source depth warped by the action's nominal motion.

A learned odometer regresses a continuous egomotion from two depth frames. Most of that motion is
known before looking: the action's nominal motion (0.25 m forward, a fixed turn). What is left —
actuation noise, collisions — shows up as a small misalignment between the target frame and the
source frame warped by the nominal motion. :class:`NominalWarp` computes that warp (by the
nominal motion, or by any reference motion: :class:`~sb3_egonav.odometry.models.GeometricInputVO`
re-warps by its own estimate and refines it) inside the network — pure torch, differentiable,
batched — and hands the encoder the extra channels:

* ``warped``: the source depth sampled where each target pixel lands under the motion
  (normalized depth, 0 where invalid),
* ``residual``: the sampled depth minus the depth each target point should have in the source
  camera, in metres times ``residual_scale`` (zero where the motion is right),
* ``grad_u * residual`` and ``grad_v * residual``: the residual times the sampled depth's
  horizontal and vertical gradients — the per-pixel terms of a Gauss-Newton step, so that a
  convolutional network with ReLUs need not learn the products itself,
* ``valid``: 1 where the target depth is in range, its point projects inside the source image,
  the sampled depth is no depth edge (``max_gradient``) and the residual is no occlusion
  (``max_residual``); the other channels are zero elsewhere.

Given the pair's intensities (an RGB-D pair's grey levels), four photometric channels follow
(:data:`N_PHOTOMETRIC_CHANNELS`): the source intensity sampled at the same places, its residual
against the target intensity, and that residual times the sampled intensity's two gradients.
Where depth is flat along the motion — sliding along a wall or over the floor — the depth
residual vanishes whatever the motion, and only a textured surface's intensity shows it.

Frames follow ``DESIGN.md``: the agent frame is x forward, y left, z up; the camera sits on the
agent's vertical axis at ``camera_height`` with pitch ``camera_tilt`` (negative looks down) and
intrinsics ``fx = fy = (W / 2) / tan(hfov / 2)``, ``c = ((W - 1) / 2, (H - 1) / 2)``, like
:class:`sb3_egonav.sim.camera.CameraSpec`. The egomotion ``(dx, dy, dyaw)`` of a step maps a point
of the target agent frame into the source agent frame: ``p_src = R(dyaw) p_tgt + (dx, dy)``.

Mirroring both frames left-right (flip augmentation) and swapping the turn actions gives exactly the
mirrored warp, because the nominal turns are symmetric and the principal point is centred.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import Any

import torch
import torch.nn.functional as F
from torch import nn

from sb3_egonav.actions import nominal_motion_table
from sb3_egonav.sim.camera import CameraSpec

__all__ = ["GEOMETRY_KEYS", "N_PHOTOMETRIC_CHANNELS", "N_WARP_CHANNELS", "NominalWarp", "check_geometry"]

#: Keys of the ``geometry`` configuration (all floats).
GEOMETRY_KEYS = (
    "hfov",
    "camera_height",
    "camera_tilt",
    "min_depth",
    "max_depth",
    "forward_step",
    "turn_angle",
)
#: Channels :class:`NominalWarp` adds to the input.
N_WARP_CHANNELS = 5
#: Further channels it adds given the pair's intensities.
N_PHOTOMETRIC_CHANNELS = 4
#: Factors on the intensity residual and on its products with the intensity gradients.
_INTENSITY_SCALE, _INTENSITY_GRADIENT_SCALE = 4.0, 20.0
#: Number of action codes (STOP, FORWARD, LEFT, RIGHT, NO_ACTION); unknown codes warp by identity.
_N_ACTION_CODES = 5


def check_geometry(geometry: Mapping[str, Any]) -> dict[str, float]:
    """Validate a ``geometry`` configuration and return it as a dict of floats.

    Raises:
        ValueError: A key is missing or unknown, or a value is out of range (named).
    """
    if not isinstance(geometry, Mapping):
        raise ValueError(f"geometry must be a mapping with keys {GEOMETRY_KEYS}, got {geometry!r}")
    missing = [k for k in GEOMETRY_KEYS if k not in geometry]
    unknown = [k for k in geometry if k not in GEOMETRY_KEYS]
    if missing or unknown:
        raise ValueError(f"geometry: missing keys {missing}, unknown keys {unknown}")
    g = {k: float(geometry[k]) for k in GEOMETRY_KEYS}
    if not 0.0 < g["hfov"] < 180.0:
        raise ValueError(f"geometry: hfov must be in (0, 180) degrees, got {g['hfov']}")
    if not -90.0 < g["camera_tilt"] < 90.0:
        raise ValueError(f"geometry: camera_tilt must be in (-90, 90) degrees, got {g['camera_tilt']}")
    if not 0.0 <= g["min_depth"] < g["max_depth"]:
        raise ValueError(
            f"geometry: need 0 <= min_depth < max_depth, got {g['min_depth']} and {g['max_depth']}"
        )
    if g["forward_step"] < 0 or g["turn_angle"] < 0:
        raise ValueError("geometry: forward_step and turn_angle must be non-negative")
    return g


class NominalWarp(nn.Module):
    """Warp the source depth into the target view by each action's nominal motion.

    Args:
        height: Image height in pixels.
        width: Image width in pixels.
        geometry: Camera and motion: ``hfov`` (deg), ``camera_height`` (m), ``camera_tilt`` (deg),
            ``min_depth`` / ``max_depth`` (m, what normalized depth 0 and 1 stand for),
            ``forward_step`` (m) and ``turn_angle`` (deg).
        residual_scale: Factor on the depth residual in metres, so that centimetre
            misalignments reach the encoder at a useful magnitude.
        gradient_scale: Factor on the depth gradient (metres per pixel) in the product channels.
        max_residual: Residuals larger than this (metres: occlusions, points that left the
            view) are masked out.
        max_gradient: Pixels whose sampled source depth changes by more than this per pixel
            (metres: depth edges) are masked out.
    """

    def __init__(
        self,
        height: int,
        width: int,
        geometry: Mapping[str, Any],
        residual_scale: float = 5.0,
        gradient_scale: float = 20.0,
        max_residual: float = 0.5,
        max_gradient: float = 0.25,
    ) -> None:
        super().__init__()
        g = check_geometry(geometry)
        self.height, self.width = int(height), int(width)
        self.geometry = g
        self.residual_scale = float(residual_scale)
        self.gradient_scale = float(gradient_scale)
        self.max_residual = float(max_residual)
        self.max_gradient = float(max_gradient)
        self.min_depth, self.max_depth = g["min_depth"], g["max_depth"]
        fx, _, cx, cy = CameraSpec(width=self.width, height=self.height, hfov=float(g["hfov"])).intrinsics()
        t = math.radians(g["camera_tilt"])
        forward = torch.tensor([math.cos(t), 0.0, math.sin(t)])
        right = torch.tensor([0.0, -1.0, 0.0])
        down = torch.tensor([math.sin(t), 0.0, -math.cos(t)])
        u = (torch.arange(self.width, dtype=torch.float32) - cx) / fx
        v = (torch.arange(self.height, dtype=torch.float32) - cy) / fx
        vv, uu = torch.meshgrid(v, u, indexing="ij")
        rays = forward + uu.reshape(-1, 1) * right + vv.reshape(-1, 1) * down  # (HW, 3), unit z-depth
        # ray components in the agent frame (x forward, y left, z up), per unit z-depth
        self.register_buffer("rays_x", rays[:, 0].reshape(1, -1).contiguous(), persistent=False)
        self.register_buffer("rays_y", rays[:, 1].reshape(1, -1).contiguous(), persistent=False)
        self.register_buffer("rays_z", rays[:, 2].reshape(1, -1).contiguous(), persistent=False)
        self._tilted = abs(t) > 0.0
        self._sin_t, self._cos_t = math.sin(t), math.cos(t)
        # a camera point (right, down, optical) = (-y, sin t x - cos t z, cos t x + sin t z)
        # projects to grid_sample's normalized coordinates u' = -fx y / (optical (W-1) / 2)
        self._ku = -fx / max((self.width - 1) / 2.0, 0.5)
        self._kv = fx / max((self.height - 1) / 2.0, 0.5)
        self.fx, self.cx, self.cy = fx, cx, cy
        table = nominal_motion_table(g["forward_step"], g["turn_angle"])[:, [0, 1, 3]]
        motion = torch.as_tensor(table, dtype=torch.float32)  # (dx, dy, dyaw) per action code
        self.register_buffer("motion", motion, persistent=False)

    def target_points(self, depth_tgt: torch.Tensor) -> tuple[torch.Tensor, ...]:
        """``(valid, x, y, z)`` of the target frame's points in its agent frame, relative to the
        camera (``(B, H*W)`` each; ``valid``: the depth is inside the sensor's range)."""
        b = depth_tgt.shape[0]
        d_t = depth_tgt.reshape(b, -1)
        valid = (d_t > 1e-3) & (d_t < 1.0 - 1e-3)
        z_t = d_t * (self.max_depth - self.min_depth)
        if self.min_depth:
            z_t = z_t + self.min_depth  # metres
        return valid, self.rays_x * z_t, self.rays_y * z_t, self.rays_z * z_t

    def forward(
        self,
        depth_src: torch.Tensor,
        depth_tgt: torch.Tensor,
        actions: torch.Tensor,
        motion: torch.Tensor | None = None,
        prefix: torch.Tensor | None = None,
        points: tuple[torch.Tensor, ...] | None = None,
        intensity: tuple[torch.Tensor, torch.Tensor] | None = None,
    ) -> torch.Tensor:
        """The ``(B, 5, H, W)`` warp channels of normalized depth pairs (``(B, 9, H, W)`` with
        ``intensity``).

        Args:
            depth_src: ``(B, 1, H, W)`` normalized source depth.
            depth_tgt: ``(B, 1, H, W)`` normalized target depth.
            actions: ``(B,)`` action codes (their nominal motion is the warp).
            motion: Optional ``(B, 3)`` ``(dx, dy, dyaw)`` to warp by instead of the nominal
                motion (iterative refinement, checks).
            prefix: Optional ``(B, C, H, W)`` channels to put before the warp channels in the
                returned tensor (saves a copy when the caller concatenates them anyway).
            points: :meth:`target_points` of ``depth_tgt``, when already computed (the
                iterations of a refinement warp the same target frame).
            intensity: Optional ``(B, 1, H, W)`` source and target intensities in ``[0, 1]``:
                adds the photometric channels.
        """
        b = depth_src.shape[0]
        span = self.max_depth - self.min_depth
        valid_t, px, py, pz = points if points is not None else self.target_points(depth_tgt)
        if motion is None:
            m = self.motion[actions.long().clamp(0, _N_ACTION_CODES - 1)]  # (B, 3)
        else:
            m = motion.reshape(b, 3).to(depth_src.dtype)
        c, s = torch.cos(m[:, 2:3]), torch.sin(m[:, 2:3])
        # into the source agent frame, relative to the camera: R(dyaw) p + (dx, dy)
        x = c * px - s * py + m[:, 0:1]
        y = s * px + c * py + m[:, 1:2]
        if self._tilted:
            down = self._sin_t * x - self._cos_t * pz
            z_s = self._cos_t * x + self._sin_t * pz
        else:
            down, z_s = -pz, x
        in_front = z_s > max(self.min_depth, 1e-3)
        inv = 1.0 / torch.where(in_front, z_s, torch.ones_like(z_s))
        gx = y * inv * self._ku  # grid_sample coordinates (align_corners=True), -1 .. 1 inside
        gy = down * inv * self._kv
        valid = valid_t & in_front & (gx.abs() <= 1.0) & (gy.abs() <= 1.0)
        grid = torch.stack([gx, gy], dim=-1).view(b, self.height, self.width, 2)
        shape = (b, 1, self.height, self.width)
        raw = F.grid_sample(depth_src, grid, mode="bilinear", padding_mode="border", align_corners=True)
        valid = valid.view(shape) & (raw > 1e-3) & (raw < 1.0 - 1e-3)
        raw_m = raw * span
        if self.min_depth:
            raw_m = raw_m + self.min_depth
        res_m = raw_m - z_s.view(shape)  # metres; 0 where the reference motion is right
        # gradients of the sampled (unmasked) source depth in metres per pixel
        gu = F.pad(0.5 * (raw_m[..., 2:] - raw_m[..., :-2]), (1, 1, 0, 0))
        gv = F.pad(0.5 * (raw_m[..., 2:, :] - raw_m[..., :-2, :]), (0, 0, 1, 1))
        # robust mask: depth edges (bilinear sampling across them is meaningless) and gross
        # residuals (occlusions, points that left the view) carry no small-motion signal
        valid &= (gu.abs() < self.max_gradient) & (gv.abs() < self.max_gradient)
        valid &= res_m.abs() < self.max_residual
        validf = valid.to(depth_src.dtype)
        res = res_m * validf * self.residual_scale
        kg = self.gradient_scale
        channels = [raw * validf, res, gu * res * kg, gv * res * kg, validf]
        if intensity is not None:
            channels += self._photometric(grid, validf, *intensity)
        if prefix is not None:
            channels.insert(0, prefix)
        return torch.cat(channels, dim=1)

    @staticmethod
    def _photometric(grid: torch.Tensor, validf: torch.Tensor, src: torch.Tensor, tgt: torch.Tensor) -> list:
        """Sampled source intensity, its residual against the target's and the Gauss-Newton
        products with its gradients, masked like the depth channels."""
        sampled = F.grid_sample(src, grid, mode="bilinear", padding_mode="border", align_corners=True)
        res = (sampled - tgt) * validf * _INTENSITY_SCALE
        gu = F.pad(0.5 * (sampled[..., 2:] - sampled[..., :-2]), (1, 1, 0, 0))
        gv = F.pad(0.5 * (sampled[..., 2:, :] - sampled[..., :-2, :]), (0, 0, 1, 1))
        k = _INTENSITY_GRADIENT_SCALE
        return [sampled * validf, res, gu * res * k, gv * res * k]
