"""Tests of the localization wrappers against the true pose, and of the egomotion math."""

from __future__ import annotations

import math

import numpy as np
import pytest

import sb3_egonav
from sb3_egonav.actions import MOVE_FORWARD, STOP, TURN_LEFT
from sb3_egonav.agents import ShortestPathExpert
from sb3_egonav.geometry import (
    apply_egomotion_to_goal,
    cartesian_to_polar,
    egomotion,
    pose_to_matrix,
    world_to_agent,
)
from sb3_egonav.wrappers import (
    DeadReckoning,
    EgoLocalization,
    GTLocalization,
    NoLocalization,
    make_localization,
)


def _gt_pointgoal(info: dict) -> np.ndarray:
    return np.asarray(cartesian_to_polar(*world_to_agent(info["pose"], info["goal"])))


def _angle_close(a: float, b: float) -> float:
    return abs(math.remainder(a - b, 2 * math.pi))


def test_egomotion_math_against_matrices() -> None:
    rng = np.random.default_rng(0)
    for _ in range(50):
        src = rng.uniform([-5, -5, -math.pi], [5, 5, math.pi])
        tgt = rng.uniform([-5, -5, -math.pi], [5, 5, math.pi])
        t_src, t_tgt = pose_to_matrix(src), pose_to_matrix(tgt)
        rel = np.linalg.inv(t_src) @ t_tgt  # T_tgt->src, computed independently
        d = egomotion(src, tgt)
        assert d[0] == pytest.approx(rel[0, 3], abs=1e-9)
        assert d[1] == pytest.approx(rel[1, 3], abs=1e-9)
        assert d[3] == pytest.approx(math.atan2(rel[1, 0], rel[0, 0]), abs=1e-9)
        # goal update g_t = inv(T_t->t-1) g_t-1, with 4x4 matrices
        goal_w = np.array([*rng.uniform(-5, 5, 2), 0.0, 1.0])
        g_prev = np.linalg.inv(t_src) @ goal_w
        g_new = np.linalg.inv(rel) @ g_prev
        assert apply_egomotion_to_goal(g_prev[:2], d) == pytest.approx(tuple(g_new[:2]), abs=1e-9)


def _unroll(env, steps: int = 500, seed: int = 0, episode: int = 0, exploration: float = 0.0):
    obs, info = env.reset(seed=seed, options={"episode_index": episode})
    expert = ShortestPathExpert(env, exploration=exploration, seed=seed)
    yield obs, info
    for _ in range(steps):
        a = expert.act()
        obs, _r, term, trunc, info = env.step(a)
        yield obs, info
        if term or trunc:
            return


@pytest.mark.parametrize("preset", ["habitat2019", "noisy"])
def test_ego_localization_with_oracle_reproduces_gt(preset: str) -> None:
    env = sb3_egonav.make_env(preset, "tiny", localization="ego", odometer="oracle",
                              width=16, height=16, expose_pose=True)
    assert isinstance(env, EgoLocalization)
    n = 0
    for obs, info in _unroll(env, exploration=0.2):
        gt = _gt_pointgoal(info)
        assert obs["pointgoal"][0] == pytest.approx(gt[0], abs=1e-5)
        assert _angle_close(float(obs["pointgoal"][1]), gt[1]) < 1e-5
        np.testing.assert_allclose(info["pose_estimate"][:2], info["pose"][:2], atol=1e-5)
        rel = egomotion(info["start_pose"], info["pose"])
        np.testing.assert_allclose(obs["pose_estimate"][:2], rel[:2], atol=1e-5)
        assert obs["pose_estimate"].dtype == np.float32
        n += 1
    assert n > 10
    assert env.observation_space["pose_estimate"].shape == (3,)
    env.close()


def test_gt_and_no_localization() -> None:
    base = sb3_egonav.make_env("habitat2019", "tiny", width=16, height=16)
    gt = GTLocalization(base.unwrapped)
    for obs, info in _unroll(gt, steps=30):
        np.testing.assert_allclose(obs["pointgoal"], base.unwrapped.pointgoal(), atol=1e-6)
        np.testing.assert_allclose(info["pose_estimate"], info["pose"], atol=1e-9)
    none = NoLocalization(base.unwrapped)
    first = None
    moved = False
    for obs, info in _unroll(none, steps=30):
        if first is None:
            first = obs["pointgoal"].copy()
            np.testing.assert_allclose(first, _gt_pointgoal(info), atol=1e-5)
        np.testing.assert_array_equal(obs["pointgoal"], first)
        moved |= bool(np.abs(info["pose"][:2] - info["start_pose"][:2]).max() > 0.1)
    assert moved
    base.close()


def test_dead_reckoning_exact_without_noise_and_collisions_and_drifts_with_noise() -> None:
    env = DeadReckoning(sb3_egonav.make_env("habitat2019", "tiny", width=16, height=16).unwrapped)
    checked = 0
    for ep in range(3):
        for obs, info in _unroll(env, episode=ep):
            if info["collided"]:
                break  # from here on dead reckoning is allowed to be wrong
            gt = _gt_pointgoal(info)
            assert obs["pointgoal"][0] == pytest.approx(gt[0], abs=1e-5)
            assert _angle_close(float(obs["pointgoal"][1]), gt[1]) < 1e-5
            checked += 1
    assert checked > 30
    noisy = DeadReckoning(sb3_egonav.make_env("noisy", "tiny", width=16, height=16).unwrapped)
    errors = []
    for ep in range(3):
        *_, (_obs, info) = _unroll(noisy, episode=ep, seed=ep)
        errors.append(np.linalg.norm(info["pose_estimate"][:2] - info["pose"][:2]))
    assert max(errors) > 0.05, errors  # several cm of drift over an episode
    env.close()
    noisy.close()


def test_make_localization_errors_and_kinds() -> None:
    base = sb3_egonav.make_env("habitat2019", "tiny", width=16, height=16).unwrapped
    with pytest.raises(ValueError, match="unknown localization"):
        make_localization(base, "gps")
    with pytest.raises(ValueError, match="needs odometer"):
        make_localization(base, "ego")
    with pytest.raises(ValueError, match="only used with localization='ego'"):
        make_localization(base, "gt", odometer="oracle")
    with pytest.raises(ValueError, match="cannot use"):
        make_localization(base, "ego", odometer=3.5)
    with pytest.raises(FileNotFoundError):
        make_localization(base, "ego", odometer="/nonexistent/vo.pt")
    dr = make_localization(base, "ego", odometer="dead_reckoning")
    obs, info = dr.reset(seed=0, options={"episode_index": 0})
    obs, *_ = dr.step(MOVE_FORWARD)
    obs, *_ = dr.step(TURN_LEFT)
    assert dr.relative_pose_estimate[0] == pytest.approx(0.25)
    assert dr.relative_pose_estimate[2] == pytest.approx(math.radians(10))
    base.close()


def test_ego_checks_the_checkpoint_contract(tmp_path) -> None:
    torch = pytest.importorskip("torch")
    from sb3_egonav.odometry.models import build_model, default_model_config
    from sb3_egonav.odometry.odometer import Odometer

    torch.manual_seed(0)
    cfg = default_model_config("paper", 40, 40)
    contract = {"width": 40, "height": 40, "hfov": 90.0, "camera_height": 1.25, "camera_tilt": 0.0,
                "min_depth": 0.0, "max_depth": 10.0, "channels": "depth", "action_conditioning": True}
    path = Odometer(build_model(cfg), cfg, contract, [0.1, 0.01, 1e-4, 0.1]).save(tmp_path / "vo.pt")
    with pytest.raises(ValueError, match="checkpoint expects 40x40 depth, env gives 24x24"):
        sb3_egonav.make_env("habitat2019", "tiny", localization="ego", odometer=str(path),
                            width=16, height=16, odometer_width=24, odometer_height=24)
    with pytest.raises(ValueError, match="expects hfov 90"):  # its own camera changes only the size
        sb3_egonav.make_env("habitat2019", "tiny", localization="ego", odometer=str(path),
                            width=16, height=16, hfov=70.0)
    env = sb3_egonav.make_env("habitat2019", "tiny", localization="ego", odometer=str(path),
                              width=40, height=40)
    obs, _ = env.reset(seed=0)
    obs, *_ = env.step(MOVE_FORWARD)
    assert np.all(np.isfinite(obs["pointgoal"]))
    env.close()


def test_gicp_odometer_specs() -> None:
    pytest.importorskip("small_gicp")
    from sb3_egonav.agents.classic import GeometricOdometer
    from sb3_egonav.odometry.odometer import DeadReckoningOdometer
    from sb3_egonav.odometry.spec import resolve_odometer

    env = sb3_egonav.make_env("noisy", "tiny", width=32, height=32)
    try:
        plain = resolve_odometer("gicp", env)
        assert isinstance(plain, GeometricOdometer) and plain.initial is None
        refined = resolve_odometer("dead_reckoning+gicp", env)
        assert isinstance(refined.initial, DeadReckoningOdometer)
        with pytest.raises(ValueError, match="needs the env"):
            resolve_odometer("gicp")
        with pytest.raises(FileNotFoundError):
            resolve_odometer("/nonexistent/vo.pt+gicp", env)
        ego = make_localization(env, "ego", odometer="gicp")
        ego.reset(seed=0, options={"episode_index": 0})
        for _ in range(5):
            ego.step(MOVE_FORWARD)
        assert ego.odometer.stats["registered"] >= 1
    finally:
        env.close()


@pytest.mark.parametrize("odometer", ["pretrained:noisy", "pretrained:noisy+manhattan"])
def test_an_odometer_camera_of_its_own(odometer: str) -> None:
    """A 64x64 odometer on an env whose policy sees 32x32: through the odometer camera it is
    accepted and integrates exactly what it does on a 64x64 env along the same noisy path (the
    reference: no depth noise in ``noisy``, and the actuation noise keeps its stream)."""
    kw = dict(split="tiny", seed=4, localization="ego", odometer=odometer)
    own = sb3_egonav.make_env("noisy", width=32, height=32, odometer_width=64, odometer_height=64, **kw)
    ref = sb3_egonav.make_env("noisy", **kw)
    auto = sb3_egonav.make_env("noisy", width=32, height=32, **kw)  # make_env gives it one
    assert auto.unwrapped.odometer_camera == own.unwrapped.odometer_camera
    auto.close()
    from sb3_egonav.envs.pointnav import PointNavEnv

    bare = PointNavEnv("noisy", "tiny", width=32, height=32)
    with pytest.raises(ValueError, match="odometer_width=64, odometer_height=64"):  # 32x32 refused
        make_localization(bare, "ego", odometer=odometer)
    bare.close()
    (oa, ia), (ob, ib) = own.reset(seed=4), ref.reset(seed=4)
    assert oa["depth"].shape == (1, 32, 32) and "odometer_frame" in ia
    moves = [MOVE_FORWARD, MOVE_FORWARD, TURN_LEFT, MOVE_FORWARD] * 8
    for a in moves:
        oa, _, ta, _, ia = own.step(a)
        ob, _, tb, _, ib = ref.step(a)
        np.testing.assert_allclose(ia["pose"], ib["pose"])
        np.testing.assert_allclose(ia["pose_estimate"], ib["pose_estimate"], atol=1e-5)
        np.testing.assert_allclose(oa["pointgoal"], ob["pointgoal"], atol=1e-5)
    assert not np.allclose(ia["pose_estimate"], ia["pose"], atol=1e-4)  # a real, imperfect estimate
    own.close()
    ref.close()


@pytest.mark.parametrize("kind, odometer", [("gt", None), ("ego", "oracle"), ("dead_reckoning", None)])
def test_goal_margin_adds_to_the_observed_distance_only(kind: str, odometer) -> None:
    plain = sb3_egonav.make_env("habitat2019", "tiny", localization=kind, odometer=odometer, width=16, height=16)
    margin = sb3_egonav.make_env("habitat2019", "tiny", localization=kind, odometer=odometer, width=16, height=16,
                                 goal_margin=0.25)
    assert margin.goal_margin == 0.25
    n = 0
    for (oa, ia), (ob, ib) in zip(_unroll(plain, steps=60), _unroll(margin, steps=60)):
        assert ob["pointgoal"][0] == pytest.approx(oa["pointgoal"][0] + 0.25, abs=1e-6)
        assert ob["pointgoal"][1] == oa["pointgoal"][1]
        np.testing.assert_array_equal(ib["pointgoal_estimate"], ia["pointgoal_estimate"])  # the estimate itself
        np.testing.assert_array_equal(ib["pose"], ia["pose"])
        if kind == "gt":  # against the true goal
            assert ob["pointgoal"][0] == pytest.approx(_gt_pointgoal(ib)[0] + 0.25, abs=1e-5)
        n += 1
    assert n > 10
    plain.close()
    margin.close()


def test_goal_margin_makes_a_radius_stopper_stop_closer() -> None:
    """An agent that stops once its goal reading is within the success radius (as a trained
    policy does) ends at least ``margin`` closer to the goal with the margin."""
    finals = {}
    for m in (0.0, 0.2):
        env = sb3_egonav.make_env("habitat2019", "tiny", width=16, height=16, success_distance=0.5, goal_margin=m)
        ends = []
        for ep in range(3):
            obs, info = env.reset(seed=ep, options={"episode_index": ep})
            expert = ShortestPathExpert(env, stop_margin=1.0)  # the expert itself never stops
            for _ in range(300):
                obs, _r, term, trunc, info = env.step(STOP if obs["pointgoal"][0] < 0.5 else expert.act())
                if term or trunc:
                    break
            assert info["is_success"] == 1.0
            ends.append(info["distance_to_goal"])
        finals[m] = ends
        env.close()
    assert max(finals[0.2]) < 0.3, finals
    assert max(finals[0.0]) > 0.3, finals  # without the margin it stops as soon as it may


@pytest.mark.parametrize("bad", [-0.1, float("nan"), 2.5, "near"])
def test_goal_margin_errors(bad) -> None:
    with pytest.raises(ValueError, match="goal_margin"):
        sb3_egonav.make_env("habitat2019", "tiny", width=16, height=16, goal_margin=bad)
    with pytest.raises(ValueError, match="goal_margin"):  # in this process, before any worker starts
        sb3_egonav.make_vec_env(2, "habitat2019", "tiny", vec_env_cls="subproc", width=16, height=16, goal_margin=bad)
