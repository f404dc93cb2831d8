"""Manhattan-world correction: wall directions, the heading lock, wall planes, and its errors."""

from __future__ import annotations

import math

import numpy as np
import pytest

from sb3_egonav.actions import STOP
from sb3_egonav.odometry.manhattan import ManhattanOdometer, fold90, wall_directions
from sb3_egonav.odometry.odometer import BaseOdometer, OracleOdometer

CONTRACT = dict(width=32, height=32, hfov=90.0, camera_height=1.25, camera_tilt=0.0, min_depth=0.0,
                max_depth=10.0)  # fmt: skip


class _Biased(BaseOdometer):
    """The true egomotion with a constant yaw error per step and a scaled translation."""

    def __init__(self, yaw_bias: float = 0.0, scale: float = 1.0) -> None:
        self.oracle, self.yaw_bias, self.scale = OracleOdometer(), yaw_bias, scale
        self.resets = 0

    def predict(self, src_obs, tgt_obs, action, info=None):
        e = self.oracle.predict(src_obs, tgt_obs, action, info=info)
        if action == STOP:
            return e
        e[:2] *= self.scale
        e[3] += self.yaw_bias
        return e

    def reset(self) -> None:
        self.resets += 1


def _wall_points(angle: float, offset: float, n: int = 40) -> np.ndarray:
    """(rows, n, 3) points on a vertical wall at ``offset`` m, its direction ``angle`` rad."""
    s = np.linspace(-1.0, 1.0, n)
    x = offset + s * math.cos(angle)
    y = s * math.sin(angle)
    rows = [np.stack([x, y, np.full(n, z)], axis=1) for z in np.linspace(0.5, 2.0, 6)]
    return np.stack(rows)


def test_fold90_maps_angles_onto_a_quarter_turn():
    assert fold90(0.0) == 0.0
    assert fold90(math.radians(100.0)) == pytest.approx(math.radians(10.0))
    assert fold90(math.radians(-50.0)) == pytest.approx(math.radians(40.0))
    assert fold90(math.radians(45.0)) == pytest.approx(math.radians(-45.0))
    out = fold90(np.radians([10.0, 190.0, -80.0]))
    assert isinstance(out, np.ndarray) and np.allclose(out, math.radians(10.0))


def test_wall_directions_of_a_wall_and_a_corner():
    pts = _wall_points(math.radians(70.0), 2.0)
    got = wall_directions(pts, np.ones(pts.shape[:2], bool))
    assert got.size > 100 and np.allclose(got, math.radians(-20.0), atol=1e-9)  # 70° folds to -20°
    # a corner: two perpendicular walls fold to one direction; the tangents across the corner drop
    a = _wall_points(math.radians(30.0), 2.0, 20)
    b = _wall_points(math.radians(120.0), 2.0, 20)
    corner = np.concatenate([a[:, ::-1], b], axis=1)
    got = wall_directions(corner, np.ones(corner.shape[:2], bool))
    assert np.allclose(got, math.radians(30.0), atol=1e-6)
    assert got.size < corner.shape[0] * (corner.shape[1] - 6)
    # invalid pixels are not used
    valid = np.ones(pts.shape[:2], bool)
    valid[:, ::2] = False
    assert wall_directions(pts, valid).size == 0
    with pytest.raises(ValueError, match="offset"):
        wall_directions(pts, np.ones(pts.shape[:2], bool), offset=0)
    with pytest.raises(ValueError, match=r"\(H, W, 3\)"):
        wall_directions(pts[..., :2], np.ones(pts.shape[:2], bool))


def test_frames_without_walls_leave_the_wrapped_estimate_alone():
    odo = ManhattanOdometer(_Biased(yaw_bias=0.01), sensor_contract=CONTRACT)
    far = {"depth": np.ones((32, 32), np.float32)}  # saturated: no geometry
    info = {"egomotion": [0.25, 0.0, 0.0, 0.0]}
    for _ in range(3):
        assert np.allclose(odo.predict(far, far, 1, info=info), [0.25, 0.0, 0.0, 0.01])
    assert odo.stats == {"corrected": 0, "ignored": 0, "reference": 0, "planes": 0}
    assert np.array_equal(odo.predict(far, far, STOP, info={"egomotion": [0, 0, 0, 0]}), np.zeros(4))
    odo.reset()
    assert odo.odometer.resets == 2  # construction and reset() both reset the wrapped odometer


def _drift(odometer, episodes=4, steps=80, seed=3):
    from sb3_egonav.evaluation.odometry import odometry_drift

    return odometry_drift(odometer, preset="habitat2019", split="tiny", n_episodes=episodes, steps=steps,
                          seed=seed, exploration=0.3, width=32, height=32)  # fmt: skip


def test_walls_lock_a_biased_heading_and_planes_a_biased_step_length():
    from sb3_egonav.make import make_env

    env = make_env("habitat2019", "tiny", width=32, height=32)
    contract = env.unwrapped.sensor_contract()
    env.close()
    biased = _drift(_Biased(yaw_bias=math.radians(0.3)))
    locked = ManhattanOdometer(_Biased(yaw_bias=math.radians(0.3)), sensor_contract=contract, planes=False)
    heading = _drift(locked)
    assert biased["ego"]["heading_error"] > math.radians(8.0), biased["ego"]
    assert heading["ego"]["heading_error"] < math.radians(1.0), heading["ego"]  # 15.7° unlocked
    assert heading["ego"]["position_error"] < 0.5 * biased["ego"]["position_error"]
    assert locked.stats["reference"] == 4 and locked.stats["corrected"] > 100 and locked.stats["planes"] == 0
    # a 10% long step: the heading alone cannot help, the wall planes do (over 8 episodes: on
    # 4 the few walls seen again decide too much)
    scaled = {p: _drift(ManhattanOdometer(_Biased(scale=1.1), sensor_contract=contract, planes=p), episodes=8)
              for p in (False, True)}  # fmt: skip
    assert scaled[True]["ego"]["position_error"] < 0.5 * scaled[False]["ego"]["position_error"], scaled
    # exact odometry stays exact (to the walls' measurement)
    exact = _drift(ManhattanOdometer(_Biased(), sensor_contract=contract))
    assert exact["ego"]["position_error"] < 0.02 and exact["ego"]["heading_error"] < math.radians(0.3)


def test_settings_and_camera_are_checked():
    inner = _Biased()
    with pytest.raises(ValueError, match="needs the camera"):
        ManhattanOdometer(inner)
    with pytest.raises(ValueError, match="needs the camera"):
        ManhattanOdometer(inner, sensor_contract={"width": 32})
    with pytest.raises(TypeError, match="predict"):
        ManhattanOdometer(object(), sensor_contract=CONTRACT)
    for kwargs, match in (
        (dict(gain=0.0), "gain"), (dict(gain=1.5), "gain"), (dict(gate=0.0), "gate"), (dict(gate=50), "gate"),
        (dict(reach=43.0), "reach"), (dict(reach=-1.0), "reach"), (dict(band=(2.0, 1.0)), "band"), (dict(depth_range=(3.0, 1.0)), "depth_range"),
        (dict(min_support=0), "min_support"), (dict(min_support=2.5), "min_support"),
        (dict(init_fraction=0.0), "init_fraction"), (dict(match_distance=0.0), "match_distance"),
        (dict(reference_frames=0), "reference_frames"), (dict(reference_frames=1.5), "reference_frames"),
        (dict(tangent_offset=0), "tangent_offset"), (dict(tangent_offset=16), "tangent_offset"),
        (dict(tangent_offset=2.5), "tangent_offset"), (dict(planarity=0.0), "planarity"),
    ):  # fmt: skip
        with pytest.raises(ValueError, match=match):
            ManhattanOdometer(inner, sensor_contract=CONTRACT, **kwargs)
    odo = ManhattanOdometer(inner, sensor_contract=CONTRACT)
    odo.check_compatible(CONTRACT)
    with pytest.raises(ValueError, match="built for 32x32 depth, env gives 64x64"):
        odo.check_compatible(dict(CONTRACT, width=64, height=64))
    with pytest.raises(ValueError, match="another camera: hfov 90.0 \\(env: 70.0\\), camera_tilt"):
        odo.check_compatible(dict(CONTRACT, hfov=70.0, camera_tilt=-20.0))
    with pytest.raises(ValueError, match="pixels"):
        odo.directions(np.zeros((16, 16)))
    assert "gain=0.5" in repr(odo)


def test_spec_wraps_any_odometer_for_the_env_camera():
    import sb3_egonav
    from sb3_egonav.odometry.odometer import DeadReckoningOdometer
    from sb3_egonav.odometry.spec import resolve_odometer

    env = sb3_egonav.make_env(split="tiny", localization="ego", odometer="dead_reckoning+manhattan",
                              width=32, height=32)  # fmt: skip
    try:
        odo = env.get_wrapper_attr("odometer")
        assert isinstance(odo, ManhattanOdometer) and isinstance(odo.odometer, DeadReckoningOdometer)
        assert (odo.width, odo.height) == (32, 32)
        env.reset(seed=0)
        for a in (2, 2, 1, 3, 1):
            env.step(a)
        assert odo.stats["reference"] == 1 and odo.stats["corrected"] >= 1, odo.stats
        env.reset()
        assert odo._grid is None  # a new episode forgets the walls
    finally:
        env.close()
    with pytest.raises(ValueError, match="'\\+manhattan' needs an odometer before it"):
        resolve_odometer("+manhattan")


def _polygon_depth(pose, corners, contract) -> np.ndarray:
    """Normalized z-depth of a room bounded by vertical walls along ``corners`` (a closed polygon),
    seen from ``pose`` ``(x, y, yaw)``: a tiny ray caster."""
    from sb3_egonav.sim.camera import camera_rays

    w, h = contract["width"], contract["height"]
    fx = (w / 2.0) / math.tan(math.radians(contract["hfov"]) / 2.0)
    rays = camera_rays(w, h, (fx, fx, (w - 1) / 2.0, (h - 1) / 2.0), 0.0)
    c, s = math.cos(pose[2]), math.sin(pose[2])
    dirs = np.stack([c * rays[:, 0] - s * rays[:, 1], s * rays[:, 0] + c * rays[:, 1]], axis=1)
    best = np.full(len(rays), np.inf)
    pts = np.asarray(corners, dtype=np.float64)
    for a, b in zip(pts, np.roll(pts, -1, axis=0)):
        e = b - a
        den = dirs[:, 0] * (-e[1]) - dirs[:, 1] * (-e[0])
        ok = np.abs(den) > 1e-12
        rx, ry = a[0] - pose[0], a[1] - pose[1]
        t = np.where(ok, (rx * (-e[1]) - ry * (-e[0])) / np.where(ok, den, 1.0), np.inf)
        u = np.where(ok, (dirs[:, 0] * ry - dirs[:, 1] * rx) / np.where(ok, den, 1.0), -1.0)
        hit = ok & (t > 1e-9) & (u >= 0.0) & (u <= 1.0)
        best = np.where(hit & (t < best), t, best)
    return (np.minimum(best, contract["max_depth"]) / contract["max_depth"]).reshape(h, w).astype(np.float32)


def _room_run(corners, walls: bool, steps: int = 60, bias: float = math.radians(0.4)):
    """Turn and walk inside a polygonal room with a yaw-biased odometer; final heading error."""
    from sb3_egonav.geometry import compose, egomotion

    class Exact(BaseOdometer):
        def predict(self, src_obs, tgt_obs, action, info=None):
            e = np.asarray(egomotion(src_obs["pose"], tgt_obs["pose"]), dtype=np.float64)
            e[3] += bias
            return e

    odo = ManhattanOdometer(Exact(), sensor_contract=CONTRACT) if walls else Exact()
    pose, est = (0.0, 0.0, 0.3), (0.0, 0.0, 0.0)
    obs = {"pose": pose, "depth": _polygon_depth(pose, corners, CONTRACT)}
    for k in range(steps):
        move = (0.0, 0.0, math.radians(10.0)) if k % 3 else (0.15 * (1 if (k // 9) % 2 else -1), 0.0, 0.0)
        pose = compose(pose, move)
        nxt = {"pose": pose, "depth": _polygon_depth(pose, corners, CONTRACT)}
        est = compose(est, odo.predict(obs, nxt, 1))
        obs = nxt
    truth = pose[2] - 0.3
    return abs(math.remainder(est[2] - truth, 2 * math.pi)), odo


def test_a_grid_at_any_angle_locks_and_angled_walls_do_no_harm():
    square = [(math.cos(a) * 2.5, math.sin(a) * 2.5) for a in np.radians([17.0, 107.0, 197.0, 287.0])]
    hexagon = [(math.cos(a) * 2.5, math.sin(a) * 2.5) for a in np.radians(np.arange(0.0, 360.0, 60.0))]
    drift, _ = _room_run(square, walls=False)
    assert drift > math.radians(15.0)  # 60 steps x 0.4°
    locked, odo = _room_run(square, walls=True)
    assert locked < math.radians(1.5) and odo.stats["corrected"] > 40, (math.degrees(locked), odo.stats)
    # a hexagonal room is not on one grid: only the walls parallel or perpendicular to the first
    # reference agree, the others (folded to ±30°) are ignored, and the heading still locks
    hexed, odo = _room_run(hexagon, walls=True)
    assert odo.stats["ignored"] > 0 and hexed < math.radians(3.0), (math.degrees(hexed), odo.stats)


class _Blindfolded(BaseOdometer):
    """The true egomotion, less its lateral part on steps whose target frame says ``blind``."""

    def predict(self, src_obs, tgt_obs, action, info=None):
        from sb3_egonav.geometry import egomotion

        e = np.asarray(egomotion(src_obs["pose"], tgt_obs["pose"]), dtype=np.float64)
        if tgt_obs.get("blind"):
            e[1] = 0.0  # a wall filling the view shows no motion along it
        return e


_ROOM = [(-2.0, -1.5), (2.0, -1.5), (2.0, 1.5), (-2.0, 1.5)]


def _stepped(x: float) -> list[tuple[float, float]]:
    """The same room with a 0.4 m step at ``x`` in its far wall: two planes facing the same way."""
    return [(-2.0, -1.5), (2.0, -1.5), (2.0, 1.9), (x, 1.9), (x, 1.5), (-2.0, 1.5)]


def _slide_run(slip: float | None, room=_ROOM):
    """Look round a 4 x 3 m room, walk up to a wall, slide 0.3 m along it unseen, turn away."""
    from sb3_egonav.geometry import compose

    kwargs = {} if slip is None else {"slip": slip}
    odo = ManhattanOdometer(_Blindfolded(), sensor_contract=CONTRACT, **kwargs)
    moves = [(0.0, 0.0, math.radians(10.0))] * 36 + [(0.25, 0.0, 0.0)] * 7 + [(0.13, 0.0, 0.0)]
    moves += [(0.0, 0.1, 0.0)] * 3 + [(0.0, 0.0, math.radians(10.0))] * 9 + [(-0.0, 0.0, 0.0)] * 6
    pose = est = (0.0, 0.0, 0.0)
    obs = {"pose": pose, "depth": _polygon_depth(pose, room, CONTRACT)}
    errors = []
    for k, move in enumerate(moves):
        pose = compose(pose, move)
        nxt = {"pose": pose, "depth": _polygon_depth(pose, room, CONTRACT), "blind": 44 <= k < 47}
        est = compose(est, odo.predict(obs, nxt, 1))
        obs = nxt
        errors.append(math.hypot(est[0] - pose[0], est[1] - pose[1]))
    return errors, odo


def test_a_slide_along_a_wall_is_taken_back_when_the_walls_around_come_into_view():
    fixed, odo = _slide_run(slip=0.0)
    assert odo._slack(0) == odo._slack(1) == 0.0  # slip 0: the matching distance stays fixed
    widened, odo = _slide_run(slip=None)  # the default
    # the unseen slide: 0.3 m off either way
    assert fixed[46] > 0.25 and widened[46] > 0.25, (fixed[46], widened[46])
    # facing the side wall 1.2 m away, its plane shows the slide: with a fixed matching distance
    # it is too far from the landmark to be that wall; with the widened one it is taken back
    assert fixed[-1] > 0.25, fixed[-1]
    assert widened[-1] < 0.05, widened[-1]
    # and the side wall is still one landmark, not a second one where the slide put it
    assert len(odo._landmarks[(1, -1)]) == 1, odo._landmarks
    # a stepped far wall, both of its planes known: the one in view at 1.9 m has both in its
    # widened reach, so it is not matched (the nearer landmark would pull the wrong way)
    for step_at in (0.0, 0.7):
        unsure, odo = _slide_run(slip=None, room=_stepped(step_at))
        assert 0.29 < unsure[-1] < 0.31, (step_at, unsure[-1])
        assert sorted(round(v, 1) for v in odo._landmarks[(1, -1)]) == [1.5, 1.9], odo._landmarks
    with pytest.raises(ValueError, match="slip must be in"):
        ManhattanOdometer(_Blindfolded(), sensor_contract=CONTRACT, slip=-0.1)


def test_noisy_depth_gets_longer_tangents_that_find_the_walls_in_most_challenge_frames():
    """Under the challenge's depth noise, 3-pixel tangents agree on a wall direction in under half
    of the frames; the defaults for a noisy camera (8 pixels, 4 cm) find it in most, near the true
    direction (the val houses' walls lie on the world axes: fold90(-yaw))."""
    import sb3_egonav
    from sb3_egonav.agents import ShortestPathExpert
    from sb3_egonav.odometry.base import DeadReckoningOdometer

    env = sb3_egonav.make_env("challenge2021", "val")
    noisy = ManhattanOdometer.from_env(env, DeadReckoningOdometer())
    assert (noisy.tangent_offset, noisy.planarity) == (8, 0.04)
    short = ManhattanOdometer.from_env(env, DeadReckoningOdometer(), tangent_offset=3, planarity=0.01)
    plain = ManhattanOdometer(DeadReckoningOdometer(), sensor_contract=dict(CONTRACT, depth_noise=0.0))
    assert (plain.tangent_offset, plain.planarity) == (3, 0.01)
    expert = ShortestPathExpert(env, exploration=0.1, seed=0)
    obs, _ = env.reset(seed=0)
    found = {"noisy": [], "short": []}
    for _ in range(150):
        truth = fold90(-env.unwrapped.pose[2])
        for name, walls in (("noisy", noisy), ("short", short)):
            d = walls.wall_direction(obs["depth"])
            if d is not None:
                found[name].append(abs(math.degrees(fold90(d - truth))))
        obs, _, term, trunc, _ = env.step(expert.act())
        if term or trunc:
            obs, _ = env.reset()
    env.close()
    assert len(found["noisy"]) > 0.75 * 150 and len(found["short"]) < 0.6 * 150, {k: len(v) for k, v in found.items()}
    assert np.median(found["noisy"]) < 0.5 and np.median(found["noisy"]) < np.median(found["short"]), found
