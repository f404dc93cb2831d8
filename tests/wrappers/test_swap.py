"""Hot-swapping the odometer in built envs and SB3 VecEnvs (in-process and subprocess)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

import sb3_egonav
from sb3_egonav.actions import MOVE_FORWARD, TURN_LEFT
from sb3_egonav.geometry import cartesian_to_polar, world_to_agent
from sb3_egonav.wrappers import EgoLocalization, swap_odometer

KW = dict(width=16, height=16)


def _check_oracle_steps(vec, n_steps: int = 6) -> None:
    """After a reset, the (oracle) pointgoal of every env equals the true one."""
    vec.reset()
    for i in range(n_steps):
        actions = np.array([MOVE_FORWARD if i % 2 else TURN_LEFT] * vec.num_envs)
        obs, _r, _d, infos = vec.step(actions)
        for k, info in enumerate(infos):
            gt = cartesian_to_polar(*world_to_agent(info["pose"], info["goal"]))
            assert obs["pointgoal"][k][0] == pytest.approx(gt[0], abs=1e-5)


def _drifting(vec) -> bool:
    """Whether dead reckoning differs from the truth somewhere (it does under noise)."""
    vec.reset()
    for _ in range(15):
        obs, _r, _d, infos = vec.step(np.array([MOVE_FORWARD] * vec.num_envs))
        for k, info in enumerate(infos):
            gt = cartesian_to_polar(*world_to_agent(info["pose"], info["goal"]))
            if abs(obs["pointgoal"][k][0] - gt[0]) > 1e-3:
                return True
    return False


def test_swap_in_a_gym_wrapper_stack() -> None:
    from stable_baselines3.common.monitor import Monitor

    env = Monitor(sb3_egonav.make_env("noisy", "tiny", localization="ego",
                                      odometer="dead_reckoning", **KW))
    assert swap_odometer(env, "oracle") == 1
    layer = env.env
    assert isinstance(layer, EgoLocalization) and type(layer.odometer).__name__ == "OracleOdometer"
    plain = sb3_egonav.make_env("habitat2019", "tiny", **KW)
    with pytest.raises(ValueError, match="no EgoLocalization layer"):
        swap_odometer(plain, "oracle")
    env.close()
    plain.close()


def test_swap_in_dummy_vec_env() -> None:
    vec = sb3_egonav.make_vec_env(2, "noisy", "tiny", vec_env_cls="dummy", localization="ego",
                                  odometer="dead_reckoning", **KW)
    assert _drifting(vec)
    assert swap_odometer(vec, "oracle") == 2
    _check_oracle_steps(vec)
    vec.close()
    gt_vec = sb3_egonav.make_vec_env(2, "habitat2019", "tiny", vec_env_cls="dummy", **KW)
    with pytest.raises(ValueError, match="no EgoLocalization layer"):
        swap_odometer(gt_vec, "oracle")
    gt_vec.close()


def test_swap_in_subproc_vec_env(tmp_path: Path) -> None:
    torch = pytest.importorskip("torch")
    from sb3_egonav.odometry.models import build_model, default_model_config
    from sb3_egonav.odometry.odometer import Odometer

    vec = sb3_egonav.make_vec_env(2, "noisy", "tiny", vec_env_cls="subproc", localization="ego",
                                  odometer="dead_reckoning", **KW)
    try:
        assert _drifting(vec)
        swap_odometer(vec, "oracle")
        _check_oracle_steps(vec)
        # a trained odometer travels as its serialized checkpoint, not as a live module
        torch.manual_seed(0)
        cfg = default_model_config("resnet", 16, 16, base_width=4, blocks=[1])
        contract = {"width": 16, "height": 16, "hfov": 90.0, "camera_height": 1.25,
                    "camera_tilt": 0.0, "min_depth": 0.0, "max_depth": 10.0,
                    "channels": "depth", "action_conditioning": True}
        odo = Odometer(build_model(cfg), cfg, contract, [0.1, 0.01, 1e-4, 0.1])
        swap_odometer(vec, odo)
        assert vec.env_method("get_wrapper_attr", "odometer")[0].__class__.__name__ == "Odometer"
        path = odo.save(tmp_path / "vo.pt")
        swap_odometer(vec, path, indices=[1])
        vec.reset()
        obs, *_ = vec.step(np.array([MOVE_FORWARD, MOVE_FORWARD]))
        assert np.all(np.isfinite(obs["pointgoal"]))
        bad = Odometer(build_model(default_model_config("paper", 40, 40)),
                       default_model_config("paper", 40, 40), {**contract, "width": 40, "height": 40},
                       [0.1, 0.01, 1e-4, 0.1])
        with pytest.raises(ValueError, match="checkpoint expects 40x40 depth"):
            swap_odometer(vec, bad)
    finally:
        vec.close()
    from stable_baselines3.common.vec_env import SubprocVecEnv

    gt_vec = SubprocVecEnv([lambda: sb3_egonav.make_env("habitat2019", "tiny", **KW)],
                           start_method="forkserver")
    try:
        with pytest.raises(ValueError, match="no EgoLocalization layer"):
            swap_odometer(gt_vec, "oracle")
    finally:
        gt_vec.close()
