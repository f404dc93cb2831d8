"""VecLocalization against the per-env localization wrappers (the reference): the same
observations, infos and terminal observations for the same actions, one batched network call
per vector step, the hot-swap, and its errors."""

from __future__ import annotations

import numpy as np
import pytest

import sb3_egonav
from sb3_egonav.actions import MOVE_FORWARD, STOP, TURN_LEFT, TURN_RIGHT
from sb3_egonav.wrappers import swap_odometer
from sb3_egonav.wrappers.vec_localization import VecLocalization, network_of

N_ENVS = 3


def _actions(n_steps: int, seed: int = 0) -> np.ndarray:
    """Mostly moves and turns, with a few STOPs so that episodes end and envs auto-reset."""
    rng = np.random.default_rng(seed)
    return rng.choice([MOVE_FORWARD, MOVE_FORWARD, TURN_LEFT, TURN_RIGHT, STOP], p=[0.4, 0.2, 0.17, 0.17, 0.06],
                      size=(n_steps, N_ENVS))


def _pair(kind: str, odometer=None, preset: str = "noisy", **extra):
    common = dict(n_envs=N_ENVS, preset=preset, split="tiny", seed=3, vec_env_cls="dummy", expose_pose=True, **extra)
    per_env = sb3_egonav.make_vec_env(localization=kind, odometer=odometer, **common)
    vec = sb3_egonav.make_vec_env(localization=kind, odometer=odometer, vec_localization=True, **common)
    return per_env, vec


def _compare(per_env, vec, n_steps: int, atol: float, swap_at: int | None = None, swap_to=None) -> int:
    """Step both with the same actions; returns how many episodes ended."""
    a, b = per_env.reset(), vec.reset()
    for key in a:
        np.testing.assert_allclose(b[key], a[key], atol=atol, err_msg=key)
    for i in range(N_ENVS):
        np.testing.assert_allclose(vec.reset_infos[i]["pose_estimate"], per_env.reset_infos[i]["pose_estimate"])
    ended = 0
    for t, actions in enumerate(_actions(n_steps)):
        if t == swap_at:
            assert swap_odometer(per_env, swap_to) == swap_odometer(vec, swap_to) == N_ENVS
        (oa, ra, da, ia), (ob, rb, db, ib) = per_env.step(actions), vec.step(actions)
        np.testing.assert_array_equal(da, db)
        np.testing.assert_array_equal(ra, rb)
        for key in oa:
            np.testing.assert_allclose(ob[key], oa[key], atol=atol, err_msg=f"step {t} {key}")
        for i in range(N_ENVS):
            for key in ("pose_estimate", "pointgoal_estimate"):
                np.testing.assert_allclose(ib[i][key], ia[i][key], atol=atol, err_msg=f"step {t} env {i} {key}")
            if da[i]:
                ended += 1
                for key, value in ia[i]["terminal_observation"].items():
                    np.testing.assert_allclose(ib[i]["terminal_observation"][key], value, atol=atol, err_msg=key)
                np.testing.assert_allclose(vec.reset_infos[i]["pose_estimate"], per_env.reset_infos[i]["pose_estimate"])
    per_env.close()
    vec.close()
    return ended


@pytest.mark.parametrize("kind, odometer", [("gt", None), ("none", None), ("dead_reckoning", None), ("ego", "oracle")])
def test_kinds_without_a_network_equal_the_per_env_wrappers(kind, odometer) -> None:
    per_env, vec = _pair(kind, odometer, width=16, height=16)
    assert _compare(per_env, vec, 80, atol=1e-9) >= 2


@pytest.mark.parametrize("odometer", ["pretrained:noisy", "pretrained:noisy+manhattan"])
def test_learned_odometer_equals_the_per_env_wrapper_with_one_batched_call_per_step(odometer) -> None:
    per_env, vec = _pair("ego", odometer)
    from sb3_egonav.odometry.odometer import Odometer

    assert isinstance(network_of(vec._odometers[0]), (Odometer, type(vec._networks[0])))
    calls = []
    batch = Odometer.predict_batch

    def counted(self, depth_src, *args, **kwargs):
        calls.append(len(depth_src))
        return batch(self, depth_src, *args, **kwargs)

    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(Odometer, "predict_batch", counted)
        ended = _compare(per_env, vec, 60, atol=2e-4)
    assert ended >= 1
    assert calls == [N_ENVS] * 60  # one call per vector step, every env in it


def test_hot_swap_on_the_vector_layer_keeps_the_estimate() -> None:
    per_env, vec = _pair("ego", "pretrained:noisy")
    _compare(per_env, vec, 40, atol=2e-4, swap_at=15, swap_to="dead_reckoning")


def test_errors_name_the_problem() -> None:
    with pytest.raises(ValueError, match="unknown localization"):
        sb3_egonav.make_vec_env(2, "noisy", "tiny", vec_env_cls="dummy", localization="gps", vec_localization=True)
    with pytest.raises(ValueError, match="odometer is needed"):
        sb3_egonav.make_vec_env(2, "noisy", "tiny", vec_env_cls="dummy", localization="ego", vec_localization=True)
    gt = sb3_egonav.make_vec_env(2, "noisy", "tiny", vec_env_cls="dummy", width=32, height=32)
    with pytest.raises(ValueError, match="64"):  # a 64x64 odometer on 32x32 depth
        VecLocalization(gt, "ego", "pretrained:noisy")
    with pytest.raises(ValueError, match="threads"):
        VecLocalization(gt, "dead_reckoning", threads=0)
    layer = VecLocalization(gt, "dead_reckoning")
    with pytest.raises(ValueError, match="'ego' localization layer"):
        layer.set_odometer("oracle")
    with pytest.raises(RuntimeError, match="reset"):
        layer.step(np.zeros(2, dtype=int))
    gt.close()


def test_batched_workers() -> None:
    """The vector layer over BatchedVecEnv workers gives the in-process layer's estimates, its
    network call on 2 threads (the process's setting restored after each call)."""
    import torch

    common = dict(localization="ego", odometer="pretrained:noisy", vec_localization=True, width=64, height=64)
    ref = sb3_egonav.make_vec_env(2, "noisy", "tiny", seed=1, vec_env_cls="dummy", **common)
    batched = sb3_egonav.make_vec_env(2, "noisy", "tiny", seed=1, vec_env_cls="batched", workers=2, **common)
    batched.threads = 2
    seen = []
    predict = batched._networks[0].predict_batch

    def spy(*args, **kwargs):
        seen.append(torch.get_num_threads())
        return predict(*args, **kwargs)

    batched._networks[0].predict_batch = spy
    before = torch.get_num_threads()
    try:
        a, b = ref.reset(), batched.reset()
        np.testing.assert_array_equal(a["pointgoal"], b["pointgoal"])
        for actions in _actions(30)[:, :2]:
            (oa, *_), (ob, *_) = ref.step(actions), batched.step(actions)
            np.testing.assert_allclose(ob["pointgoal"], oa["pointgoal"], atol=1e-5)
        assert seen and set(seen) == {2} and torch.get_num_threads() == before
    finally:
        ref.close()
        batched.close()


@pytest.mark.parametrize("odometer", ["pretrained:noisy", "pretrained:noisy+manhattan"])
def test_odometer_camera_feeds_the_batched_network(odometer) -> None:
    """With an odometer camera of its own (64x64 beside the policy's 32x32), the vector layer
    batches that camera's frames and gives the per-env wrapper's estimates, terminal steps too."""
    per_env, vec = _pair("ego", odometer, width=32, height=32, odometer_width=64, odometer_height=64)
    assert vec.observation_space["depth"].shape == (1, 32, 32)
    assert _compare(per_env, vec, 40, atol=2e-4) >= 1


def test_goal_margin_on_the_vector_layer_equals_the_per_env_wrappers() -> None:
    per_env, vec = _pair("ego", "oracle", width=16, height=16, goal_margin=0.3)
    assert all(m == 0.3 for m in per_env.get_attr("goal_margin"))
    assert _compare(per_env, vec, 60, atol=1e-6) >= 1
