"""Manhattan-world correction: walls on a rectilinear grid as a drift-free compass and landmarks.

Integrated odometry drifts, in heading most of all, and a heading error turns every later step
the wrong way. Most buildings, and every procedural house here, have their walls on a
rectilinear grid (a *Manhattan world*). The direction of a wall seen in a depth image then
fixes the agent's heading modulo 90° without drift, and a wall plane seen again fixes the
position across it.

:class:`ManhattanOdometer` wraps any odometer and integrates its estimate along the episode.
From each depth frame it takes the horizontal tangents of vertical surfaces in a height band
(:func:`wall_directions`, folded modulo 90°):

* *Heading.* The first ``reference_frames`` consecutive frames whose tangents mostly agree,
  and agree with each other, fix the grid's direction in the episode's start frame. In every later frame the densest ``gate``-wide bundle of tangents
  within ``reach`` of the direction the integrated heading predicts (at least ``min_support``
  tangents, and ``init_fraction`` of those near it, so that clutter does not count) pulls the
  heading back by ``gain`` times the difference; a single step's large error (up to ``reach``)
  is caught the same way.
* *Planes.* The points of that bundle, placed with the corrected heading, are grouped into
  wall planes by axis, facing side and offset. A plane within ``match_distance`` of one seen
  before pulls the position across it back by ``gain`` times the difference; a plane further
  than twice that from every known one becomes a landmark (the two faces of a wall are told
  apart by the side they face).
* *Slides.* A wall filling the view (the agent pushed against it, or turning in front of it)
  shows no motion along it, and the base can slide along it unseen. For each grid axis the
  correction counts the steps whose frames show no surface across that axis, each of which may
  have moved ``slip`` (one standard deviation) unseen along it, and widens the matching
  distance on that axis by three standard deviations of their sum (at most 0.5 m), so that
  the walls around, when they come into view again, take the slide back. Only a landmark
  alone in that widened reach is matched (two would leave it unsure which one it sees); a
  match narrows it again.

Translation along walls is otherwise left to the wrapped odometer. The correction assumes what
it says: in a scene whose walls are not on one rectilinear grid (curved or angled walls) fewer frames
agree and it corrects less, and a surface at another angle within the gate, or a plane within
the matching distance of another (after a slide, a plane never seen before within the widened
reach of a known one), pulls wrongly. Use it as ``make_env(...,
localization="ego", odometer="pretrained:noisy+manhattan")`` or wrap an odometer yourself. No
training is involved: a policy trained with the wrapped odometer is evaluated with it as it is
(a hot-swap).
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import Any

import numpy as np

from sb3_egonav.actions import STOP
from sb3_egonav.envs.config import SensorContract
from sb3_egonav.geometry import compose, egomotion, wrap_angle
from sb3_egonav.odometry.base import BaseOdometer, odometer_contract
from sb3_egonav.sim.camera import CameraSpec, camera_rays

__all__ = ["ManhattanOdometer", "wall_directions", "fold90"]

_QUARTER = math.pi / 2.0
#: Most a plane's matching distance widens by (metres), however long the walls were out of view.
_MAX_SLACK = 0.5


def fold90(angle: np.ndarray | float) -> np.ndarray | float:
    """An angle (radians) folded into ``[-45°, 45°)``: a direction on a rectilinear grid."""
    folded = np.mod(np.asarray(angle, dtype=np.float64) + math.pi / 4.0, _QUARTER) - math.pi / 4.0
    return float(folded) if folded.ndim == 0 else folded


def _tangents(
    points: np.ndarray, valid: np.ndarray, offset: int, planarity: float
) -> tuple[np.ndarray, np.ndarray]:
    """Raw horizontal tangent directions (radians) and their middle points ``(N, 2)``."""
    if points.ndim != 3 or points.shape[2] != 3 or valid.shape != points.shape[:2]:
        raise ValueError(f"need (H, W, 3) points and (H, W) valid, got {points.shape} and {valid.shape}")
    k = int(offset)
    if k < 1 or 2 * k >= points.shape[1]:
        raise ValueError(f"offset must be in [1, width / 2), got {offset}")
    left, mid, right = points[:, : -2 * k, :2], points[:, k:-k, :2], points[:, 2 * k :, :2]
    ok = valid[:, : -2 * k] & valid[:, k:-k] & valid[:, 2 * k :]
    t = right - left
    length = np.hypot(t[..., 0], t[..., 1])
    ok &= length > 1e-6
    # distance of the middle point from the line through the outer two
    rel = mid - left
    off = np.abs(t[..., 0] * rel[..., 1] - t[..., 1] * rel[..., 0]) / np.maximum(length, 1e-9)
    dist = np.hypot(mid[..., 0], mid[..., 1])
    ok &= off <= planarity + 0.01 * dist
    return np.arctan2(t[..., 1][ok], t[..., 0][ok]), mid[ok].astype(np.float64)


def wall_directions(
    points: np.ndarray,
    valid: np.ndarray,
    offset: int = 3,
    planarity: float = 0.01,
) -> np.ndarray:
    """Directions (radians, agent frame, folded by :func:`fold90`) of vertical surfaces.

    Along every image row, the points ``offset`` pixels left and right of a pixel give the
    surface's horizontal tangent there; a tangent counts when all three points are valid and
    the middle one lies on the line through the outer two (within ``planarity`` metres plus
    1% of its distance), which drops corners and depth edges.

    Args:
        points: ``(H, W, 3)`` points in the agent frame (x forward, y left, z up), metres.
        valid: ``(H, W)`` bool, the pixels to use (e.g. a height band that holds walls only).
        offset: Pixel offset of the tangent's end points (>= 1).
        planarity: Off-line tolerance in metres.

    Returns:
        float64 ``(N,)`` tangent directions in ``[-45°, 45°)`` (radians).
    """
    angles, _ = _tangents(points, valid, offset, planarity)
    return np.asarray(fold90(angles), dtype=np.float64)


def _planes(values: np.ndarray, gap: float, min_points: int) -> list[tuple[float, int]]:
    """Clusters of 1-D wall offsets split at gaps wider than ``gap``: ``(median, count)`` each."""
    if values.size < min_points:
        return []
    v = np.sort(values)
    cuts = np.flatnonzero(np.diff(v) > gap) + 1
    return [(float(np.median(c)), int(c.size)) for c in np.split(v, cuts) if c.size >= min_points]


def _circular_mean90(angles: np.ndarray) -> float:
    """Mean of folded directions (the circular mean of 4 x angle, folded back)."""
    return float(math.atan2(np.sin(4.0 * angles).sum(), np.cos(4.0 * angles).sum()) / 4.0)


class ManhattanOdometer(BaseOdometer):
    """Heading and position corrected by the walls around any odometer (see the module docstring).

    Args:
        odometer: The odometer whose motion is integrated (anything with ``predict``).
        sensor_contract: The camera (``width``, ``height``, ``hfov``, ``camera_height``,
            ``camera_tilt``, ``min_depth``, ``max_depth``); default: the wrapped odometer's
            ``contract`` (a learned checkpoint's camera).
        gain: Fraction of the measured heading difference corrected per frame (0 < gain <= 1).
        gate: Frames whose walls differ from the integrated heading by more than this many
            degrees are ignored (0 < gate < 45).
        band: Height band ``(low, high)`` in metres above the floor whose points are used:
            above the floor and below the ceiling, where the walls are.
        depth_range: Depth band in metres whose pixels are used.
        min_support: Tangents a frame needs within the gate to count.
        init_fraction: A frame counts when its densest gate-wide bundle holds this fraction of
            the tangents near it (walls, not clutter).
        planes: Also correct the position from wall planes seen again.
        match_distance: A plane within this many metres of a known one is that one.
        reach: Search this many degrees around the predicted direction (catches a single
            step's large heading error; 0 <= reach < 45 - gate).
        reference_frames: Consecutive frames that must agree (within the gate) on the grid's
            direction before it is fixed (noisy depth can mislead one frame).
        tangent_offset: Pixels between a tangent's middle point and its two end points along
            an image row; default 3, or 8 where the camera's depth is noisy (``depth_noise`` > 0
            in the contract, else in a learned odometer's ``trained_on``): a longer tangent
            averages the noise.
        planarity: Metres a tangent's middle point may lie off the line through its end points
            (plus 1% of its distance); default 0.01, or 0.04 with depth noise.
        slip: Metres (one standard deviation) a step may have moved unseen along an axis when
            one of its two frames shows no surface across that axis (a wall filling the view):
            the planes' matching distance on that axis widens by three standard deviations of
            the steps since a plane was matched on it, so a slide along a wall is taken back
            when the walls around come into view (0 keeps the matching distance fixed).

    ``stats`` counts the frames ``"corrected"``, ``"ignored"`` and ``"reference"`` and the
    matched ``"planes"`` since construction; :meth:`reset` (every episode start) forgets the
    grid's direction and the planes.

    Raises:
        ValueError: Out-of-range settings, or no camera (no ``sensor_contract`` and none on
            the odometer).
    """

    def __init__(
        self,
        odometer: Any,
        sensor_contract: Mapping[str, Any] | None = None,
        gain: float = 0.5,
        gate: float = 3.0,
        band: tuple[float, float] = (0.3, 2.3),
        depth_range: tuple[float, float] = (0.2, 6.0),
        min_support: int = 40,
        init_fraction: float = 0.6,
        planes: bool = True,
        match_distance: float = 0.15,
        reach: float = 10.0,
        reference_frames: int = 2,
        slip: float = 0.035,
        tangent_offset: int | None = None,
        planarity: float | None = None,
    ) -> None:
        if not callable(getattr(odometer, "predict", None)):
            raise TypeError(f"odometer must have a predict() method, got {odometer!r}")
        contract = sensor_contract if sensor_contract is not None else getattr(odometer, "contract", None)
        if not isinstance(contract, Mapping):
            raise ValueError(
                "ManhattanOdometer needs the camera: pass sensor_contract=env.unwrapped."
                f"sensor_contract() (it must hold {', '.join(SensorContract.CAMERA_FIELDS)}), or wrap a "
                "learned Odometer"
            )
        camera = SensorContract.camera_of(contract, "ManhattanOdometer")
        if not 0.0 < float(gain) <= 1.0:
            raise ValueError(f"gain must be in (0, 1], got {gain}")
        if not 0.0 < float(gate) < 45.0:
            raise ValueError(f"gate must be in (0, 45) degrees, got {gate}")
        lo, hi = (float(v) for v in band)
        if not lo < hi:
            raise ValueError(f"band must be (low, high) with low < high metres, got {band}")
        dlo, dhi = (float(v) for v in depth_range)
        if not 0.0 <= dlo < dhi:
            raise ValueError(f"depth_range must be (near, far) with 0 <= near < far metres, got {depth_range}")
        if isinstance(min_support, bool) or int(min_support) != min_support or int(min_support) < 1:
            raise ValueError(f"min_support must be an integer >= 1, got {min_support!r}")
        if not 0.0 < float(init_fraction) <= 1.0:
            raise ValueError(f"init_fraction must be in (0, 1], got {init_fraction}")

        self.odometer = odometer
        self.camera = camera
        self.width, self.height = int(contract["width"]), int(contract["height"])
        intrinsics = CameraSpec(width=self.width, height=self.height, hfov=float(contract["hfov"])).intrinsics()
        self._rays = camera_rays(self.width, self.height, intrinsics, float(contract["camera_tilt"]))
        self.camera_height = float(contract["camera_height"])
        self.min_depth, self.max_depth = float(contract["min_depth"]), float(contract["max_depth"])
        self.gain = float(gain)
        self.gate = math.radians(float(gate))
        self.band = (lo, hi)
        # saturated pixels (at the clip range) carry no geometry
        self.depth_range = (max(dlo, self.min_depth + 1e-3), min(dhi, self.max_depth - 1e-3))
        self.min_support = int(min_support)
        self.init_fraction = float(init_fraction)
        if not float(match_distance) > 0.0:
            raise ValueError(f"match_distance must be > 0 metres, got {match_distance}")
        if not 0.0 <= float(reach) < 45.0 - float(gate):
            raise ValueError(f"reach must be in [0, 45 - gate) degrees, got {reach}")
        self.reach = math.radians(float(reach))
        if isinstance(reference_frames, bool) or int(reference_frames) != reference_frames or reference_frames < 1:
            raise ValueError(f"reference_frames must be an integer >= 1, got {reference_frames!r}")
        self.reference_frames = int(reference_frames)
        self.planes = bool(planes)
        self.match_distance = float(match_distance)
        if not 0.0 <= float(slip) <= 1.0:
            raise ValueError(f"slip must be in [0, 1] metres, got {slip}")
        self.slip = float(slip)
        trained_on = getattr(odometer, "trained_on", None)
        noise = contract.get("depth_noise", trained_on.get("depth_noise") if isinstance(trained_on, Mapping) else 0.0)
        noisy = float(noise or 0.0) > 0.0
        self.tangent_offset = (8 if noisy else 3) if tangent_offset is None else tangent_offset
        if (isinstance(self.tangent_offset, bool) or int(self.tangent_offset) != self.tangent_offset
                or not 1 <= int(self.tangent_offset) < self.width / 2):
            raise ValueError(f"tangent_offset must be an integer in [1, width / 2 = {self.width / 2:g}), "
                             f"got {tangent_offset!r}")
        self.tangent_offset = int(self.tangent_offset)
        self.planarity = (0.04 if noisy else 0.01) if planarity is None else float(planarity)
        if not self.planarity > 0.0:
            raise ValueError(f"planarity must be > 0 metres, got {planarity}")
        self.stats = {"corrected": 0, "ignored": 0, "reference": 0, "planes": 0}
        self.reset()

    @classmethod
    def from_env(cls, env: Any, odometer: Any, **kwargs: Any) -> ManhattanOdometer:
        """Wrap ``odometer`` for an env's camera."""
        base = getattr(env, "unwrapped", env)
        return cls(odometer, sensor_contract=odometer_contract(base), **kwargs)

    def reset(self) -> None:
        """Forget the episode: the integrated pose, the grid's direction and the wall planes."""
        self._pose: tuple[float, float, float] = (0.0, 0.0, 0.0)
        self._grid: float | None = None
        self._candidates: list[float] = []
        # wall planes seen so far: (axis 0 = u / 1 = v, facing side) -> offsets along that axis
        self._landmarks: dict[tuple[int, int], list[float]] = {(a, s): [] for a in (0, 1) for s in (1, -1)}
        # variance (m^2) of how far the position may have moved unseen along each grid axis since
        # a plane was matched on it (see _slack)
        self._slack_var = [0.0, 0.0]
        self._seen: tuple[bool, bool] | None = None  # the previous frame's view across each axis
        reset = getattr(self.odometer, "reset", None)
        if callable(reset):
            reset()

    def check_compatible(self, sensor_contract: Mapping[str, Any]) -> None:
        """The env's camera must be the one built for; the wrapped odometer is checked too."""
        w, h = sensor_contract.get("width"), sensor_contract.get("height")
        if w is not None and h is not None and (int(w), int(h)) != (self.width, self.height):
            raise ValueError(
                f"ManhattanOdometer was built for {self.width}x{self.height} depth, env gives {w}x{h}"
            )
        differ = [
            f"{k} {self.camera[k]} (env: {sensor_contract[k]})"
            for k in self.camera
            if k in sensor_contract and not math.isclose(float(self.camera[k]), float(sensor_contract[k]))
        ]
        if differ:
            raise ValueError("ManhattanOdometer was built for another camera: " + ", ".join(differ))
        check = getattr(self.odometer, "check_compatible", None)
        if callable(check):
            check(sensor_contract)

    def directions(self, depth: np.ndarray) -> np.ndarray:
        """Folded wall-tangent directions (radians, agent frame) of one depth frame."""
        return np.asarray(fold90(self._frame_tangents(depth)[0]), dtype=np.float64)

    def wall_direction(self, depth: np.ndarray) -> float | None:
        """The dominant wall direction of one depth frame (radians, agent frame, folded by
        :func:`fold90`), or None where the frame has too few tangents that agree on one
        (``min_support`` in a ``gate``-wide bundle holding ``init_fraction`` of them): the test a
        frame passes to fix the grid's direction."""
        found = self._densest(self.directions(depth), math.pi / 4.0)
        return None if found is None else found[0]

    def _frame_tangents(self, depth: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Raw tangent directions and middle points (agent frame) of one depth frame."""
        d = np.asarray(depth, dtype=np.float64).reshape(-1)
        if d.size != self.width * self.height:
            raise ValueError(f"depth has {d.size} pixels, expected {self.width}x{self.height}")
        metres = self.min_depth + d * (self.max_depth - self.min_depth)
        pts = self._rays * metres[:, None]
        pts[:, 2] += self.camera_height
        valid = (
            (metres >= self.depth_range[0]) & (metres <= self.depth_range[1])
            & (pts[:, 2] >= self.band[0]) & (pts[:, 2] <= self.band[1])
        )  # fmt: skip
        shape = (self.height, self.width)
        return _tangents(pts.reshape(*shape, 3), valid.reshape(shape), self.tangent_offset, self.planarity)

    def _densest(self, offsets: np.ndarray, reach: float) -> tuple[float, np.ndarray] | None:
        """The gate-wide window within ``reach`` holding most of the folded ``offsets``.

        Returns its mean and the mask of the offsets inside it, if it holds at least
        ``min_support`` of them and ``init_fraction`` of those within ``reach`` (walls, not clutter).
        """
        near = np.abs(offsets) <= reach + self.gate
        if near.sum() < self.min_support:
            return None
        step = math.radians(0.5)
        centres = np.arange(-reach, reach + step / 2, step)
        # offsets within the gate of each centre, counted on the sorted offsets repeated a quarter
        # turn either side (a folded direction is that close to a centre at most once)
        ordered = np.sort(offsets[near])
        ring = np.concatenate([ordered - _QUARTER, ordered, ordered + _QUARTER])
        counts = np.searchsorted(ring, centres + self.gate, side="right") - np.searchsorted(
            ring, centres - self.gate, side="left"
        )
        best = int(counts.argmax())
        mask = (np.abs(np.asarray(fold90(offsets - centres[best]))) <= self.gate) & near
        if mask.sum() < self.min_support or mask.sum() < self.init_fraction * near.sum():
            return None
        mean = centres[best] + _circular_mean90(np.asarray(fold90(offsets[mask] - centres[best])))
        return float(fold90(mean)), mask

    def predict(
        self,
        src_obs: Mapping[str, Any],
        tgt_obs: Mapping[str, Any],
        action: int,
        *,
        info: Mapping[str, Any] | None = None,
    ) -> np.ndarray:
        """The wrapped odometer's egomotion, corrected towards the walls' heading (and planes)."""
        step = np.asarray(self.odometer.predict(src_obs, tgt_obs, action, info=info), dtype=np.float64)
        step = step.reshape(4).copy()
        if int(action) == STOP:
            return step
        x, y, heading = compose(self._pose, step)
        angles, mids = self._frame_tangents(np.asarray(tgt_obs["depth"]))
        folded = np.asarray(fold90(angles), dtype=np.float64)
        if self._grid is None:
            found = self._densest(folded, math.pi / 4.0)
            if found is None:
                self._candidates.clear()
            else:
                # a wall at direction ``d`` in the agent frame lies at heading + d in the start frame
                grid = float(fold90(heading + found[0]))
                if self._candidates and abs(fold90(grid - self._candidates[0])) > self.gate:
                    self._candidates.clear()  # consecutive frames must agree on the grid
                self._candidates.append(grid)
                if len(self._candidates) >= self.reference_frames:
                    first = self._candidates[0]
                    self._grid = float(fold90(first + _circular_mean90(
                        np.asarray(fold90(np.asarray(self._candidates) - first))
                    )))  # fmt: skip
                    self.stats["reference"] += 1
        else:
            # the walls' directions relative to where the heading puts them
            found = self._densest(np.asarray(fold90(folded - fold90(self._grid - heading))), self.reach)
            self._grow_slack(angles, heading, math.hypot(step[0], step[1]))
            if found is not None:
                # the walls appear rotated by e from where the heading puts them: it is e too small
                heading = wrap_angle(heading - self.gain * found[0])
                self.stats["corrected"] += 1
                if self.planes:
                    x, y = self._correct_position(x, y, heading, angles[found[1]], mids[found[1]])
            else:
                self.stats["ignored"] += 1
        out = np.asarray(egomotion(self._pose, (x, y, heading)), dtype=np.float64)
        out[2] = step[2]
        self._pose = (x, y, heading)
        return out

    def _grow_slack(self, angles: np.ndarray, heading: float, moved: float) -> None:
        """Widen each axis's matching distance by what the step may have moved unseen along it.

        A frame sees across a grid axis when its surfaces' tangents hold ``min_support`` worth of
        direction across it. A step whose two frames do not both see across an axis may have
        moved along it by about ``slip`` (one standard deviation) unseen, any other step by 2%
        of its estimated translation ``moved``; the variances add up, and the matching distance
        widens by three standard deviations of the sum (at most ``_MAX_SLACK``).
        """
        assert self._grid is not None
        if self.slip == 0.0 or not self.planes:
            return  # the matching distance stays fixed (or there are no planes to match)
        phi = heading + angles - self._grid
        # a tangent along u (phi = 0) shows the position across u, i.e. on axis v (1)
        seen = (float(np.abs(np.sin(phi)).sum()) >= self.min_support,
                float(np.abs(np.cos(phi)).sum()) >= self.min_support)  # fmt: skip
        before = self._seen if self._seen is not None else seen
        self._seen = seen
        for axis in (0, 1):
            sigma = 0.02 * moved if seen[axis] and before[axis] else self.slip
            self._slack_var[axis] += sigma * sigma

    def _slack(self, axis: int) -> float:
        """Metres the matching distance on ``axis`` is widened by: three deviations, at most 0.5."""
        return min(3.0 * math.sqrt(self._slack_var[axis]), _MAX_SLACK)

    def _correct_position(
        self, x: float, y: float, heading: float, angles: np.ndarray, mids: np.ndarray
    ) -> tuple[float, float]:
        """Position pulled towards the wall planes seen before (new planes become landmarks)."""
        assert self._grid is not None
        cg, sg = math.cos(self._grid), math.sin(self._grid)
        c, s = math.cos(heading), math.sin(heading)
        # the points in the start frame, then in grid coordinates (u along the grid, v across)
        px = x + c * mids[:, 0] - s * mids[:, 1]
        py = y + s * mids[:, 0] + c * mids[:, 1]
        coords = (cg * px + sg * py, -sg * px + cg * py)
        robot = (cg * x + sg * y, -sg * x + cg * y)
        # a wall along u (a multiple of 180° from the grid) has its offset in v, and vice versa
        along_u = np.rint((heading + angles - self._grid) / _QUARTER).astype(np.int64) % 2 == 0
        shift = [0.0, 0.0]
        observed: list[tuple[int, int, float]] = []
        innovations: tuple[list[tuple[float, int]], ...] = ([], [])  # (offset - landmark, points) by axis
        for axis, mask in ((1, along_u), (0, ~along_u)):
            values = coords[axis][mask]
            for side in (1, -1):
                facing = values[np.sign(robot[axis] - values) == side]
                for offset, count in _planes(facing, 0.05, self.min_support):
                    observed.append((axis, side, offset))
                    gaps = sorted((abs(v - offset), v) for v in self._landmarks[(axis, side)])
                    reach = self.match_distance + self._slack(axis)
                    if not gaps or gaps[0][0] > reach:
                        continue
                    if len(gaps) > 1 and gaps[1][0] <= reach:
                        continue  # two known planes are in reach: not sure which one this is
                    innovations[axis].append((offset - gaps[0][1], count))
        for axis in (0, 1):
            found = innovations[axis]
            if found:
                delta = np.array([d for d, _ in found])
                weight = np.array([w for _, w in found], dtype=np.float64)
                # the walls appear shifted by the position error: move the other way
                shift[axis] = -self.gain * float((delta * weight).sum() / weight.sum())
                self.stats["planes"] += len(found)
        for axis, side, offset in observed:
            offset += shift[axis]
            known = self._landmarks[(axis, side)]
            if all(abs(v - offset) > 2 * self.match_distance + self._slack(axis) for v in known):
                known.append(offset)
        for axis in (0, 1):
            if innovations[axis]:
                self._slack_var[axis] = 0.0
        du, dv = shift
        return x + cg * du - sg * dv, y + sg * du + cg * dv

    def __repr__(self) -> str:
        return (
            f"ManhattanOdometer({self.odometer!r}, gain={self.gain:g}, "
            f"gate={math.degrees(self.gate):g})"
        )
