"""RayVecEnv: envs in Ray actors give the same trajectories as DummyVecEnv (a local Ray instance on
127.0.0.1, started and shut down here)."""

from __future__ import annotations

import time

import numpy as np
import pytest

import sb3_egonav
from sb3_egonav.actions import MOVE_FORWARD, TURN_LEFT
from sb3_egonav.envs.ray_vec_env import ray_available
from tests.envs.test_batched import KW, _actions, _assert_same_info, _assert_same_obs

pytestmark = pytest.mark.skipif(not ray_available(), reason='the Ray backend is an optional extra: pip install -e ".[ray]"')


@pytest.fixture(scope="module", autouse=True)
def _with_ray(local_ray):
    """Every test of this module runs with the local Ray instance."""
    return local_ray


def test_the_local_instance_listens_on_loopback_only(local_ray) -> None:
    assert local_ray.get_runtime_context().gcs_address.startswith("127.0.0.1:")
    assert {n["NodeManagerAddress"] for n in local_ray.nodes()} == {"127.0.0.1"}


def test_trajectories_match_dummy_vec_env() -> None:
    n_envs, steps = 4, 200
    kw = dict(localization="ego", odometer="dead_reckoning", **KW)
    dummy = sb3_egonav.make_vec_env(n_envs, "noisy", "tiny", seed=5, vec_env_cls="dummy", **kw)
    remote = sb3_egonav.make_vec_env(n_envs, "noisy", "tiny", seed=5, vec_env_cls="ray", workers=2, **kw)
    try:
        assert remote.envs_per_worker == 2 and remote.observation_space == dummy.observation_space
        _assert_same_obs(remote.reset(), dummy.reset())
        rng = np.random.default_rng(0)
        ends = np.zeros(n_envs, dtype=int)
        for t in range(steps):
            if t == steps // 2:
                assert remote.seed(11) == dummy.seed(11)
                _assert_same_obs(remote.reset(), dummy.reset())
            actions = _actions(rng, n_envs)
            obs_r, rew_r, done_r, infos_r = remote.step(actions)
            obs_d, rew_d, done_d, infos_d = dummy.step(actions)
            _assert_same_obs(obs_r, obs_d)
            np.testing.assert_array_equal(rew_r, rew_d)
            np.testing.assert_array_equal(done_r, done_d)
            for a, b in zip(infos_r, infos_d, strict=True):
                _assert_same_info(a, b)
            ends += done_d
        assert (ends >= 2).all(), ends
    finally:
        remote.close()
        dummy.close()


def test_group_steps_match_full_steps() -> None:
    """One actor's envs at a time (what pipelined rollouts do) gives the full steps' trajectories."""
    n_envs = 4
    dummy = sb3_egonav.make_vec_env(n_envs, "noisy", "tiny", seed=6, vec_env_cls="dummy", **KW)
    remote = sb3_egonav.make_vec_env(n_envs, "noisy", "tiny", seed=6, vec_env_cls="ray", workers=2, **KW)
    try:
        _assert_same_obs(remote.reset(), dummy.reset())
        rng = np.random.default_rng(1)
        for _ in range(40):
            actions = _actions(rng, n_envs)
            obs_d, rew_d, done_d, infos_d = dummy.step(actions)
            remote.step_group_async(1, actions[2:])
            remote.step_group_async(0, actions[:2])
            parts = [remote.step_group_wait(g) for g in (0, 1)]
            _assert_same_obs({k: np.concatenate([p[0][k] for p in parts]) for k in obs_d}, obs_d)
            np.testing.assert_array_equal(np.concatenate([p[1] for p in parts]), rew_d)
            np.testing.assert_array_equal(np.concatenate([p[2] for p in parts]), done_d)
            for a, b in zip(parts[0][3] + parts[1][3], infos_d, strict=True):
                _assert_same_info(a, b)
    finally:
        remote.close()
        dummy.close()


def test_attributes_methods_and_errors_reach_the_right_env() -> None:
    from sb3_egonav.wrappers import swap_odometer

    venv = sb3_egonav.make_vec_env(4, "noisy", "tiny", seed=0, vec_env_cls="ray", workers=2,
                                   localization="ego", odometer="dead_reckoning", **KW)
    try:
        venv.reset()
        venv.step(np.full(4, TURN_LEFT))
        assert venv.has_attr("pointgoal") is True
        goals = venv.env_method("pointgoal")
        np.testing.assert_array_equal(venv.env_method("pointgoal", indices=[3, 0]), [goals[3], goals[0]])
        venv.set_attr("marker", "x", indices=[1, 2])
        assert venv.get_attr("marker", indices=[2, 1]) == ["x", "x"]
        with pytest.raises(AttributeError, match="no_such_method"):
            venv.env_method("no_such_method", indices=2)
        assert swap_odometer(venv, "oracle", indices=[1]) == 1
        assert [type(o).__name__ for o in venv.get_attr("odometer")][:2] == ["DeadReckoningOdometer",
                                                                            "OracleOdometer"]
        obs, *_ = venv.step(np.full(4, MOVE_FORWARD))  # still usable after the error
        assert obs["depth"].shape == (4, 1, 16, 16)
        assert len(venv.nodes()) == 2
    finally:
        venv.close()


def test_bad_input_is_named(local_ray) -> None:
    from sb3_egonav.envs.ray_vec_env import RayVecEnv, connect

    ray = local_ray
    with pytest.raises(ValueError, match="not divisible"):
        sb3_egonav.make_vec_env(3, "habitat2019", "tiny", vec_env_cls="ray", workers=2, **KW)
    with pytest.raises(ValueError, match="only used with vec_env_cls='ray'"):
        sb3_egonav.make_vec_env(2, "habitat2019", "tiny", vec_env_cls="batched", ray_address="auto", **KW)
    with pytest.raises(ValueError, match="at least one env"):
        RayVecEnv([])
    ray.shutdown()
    try:
        t0 = time.time()
        with pytest.raises(ConnectionError, match="127.0.0.1:1"):
            connect("127.0.0.1:1")
        assert time.time() - t0 < 10
    finally:
        connect(num_cpus=2)


def test_ray_vec_env_trains_the_same_policy(tmp_path) -> None:
    """train_policy on Ray actors: the same trajectories as the local vector env, so the same weights."""
    import torch as th

    from sb3_egonav.pipelines.train_policy import train_policy
    from sb3_egonav.policies import FastRecurrentPPO

    kw = dict(total_timesteps=64, eval_freq=0, checkpoint_freq=0, split="tiny", n_envs=2, progress=False,
              env_kwargs=dict(width=16, height=16), policy_kwargs=dict(lstm_hidden_size=32), n_steps=32,
              batch_size=32, n_epochs=1)
    local = FastRecurrentPPO.load(train_policy("gt", out_dir=tmp_path / "local", vec_env_cls="dummy", **kw))
    remote = FastRecurrentPPO.load(train_policy("gt", out_dir=tmp_path / "ray", vec_env_cls="ray", workers=2, **kw))
    assert local.num_timesteps == remote.num_timesteps == 64
    ref = local.policy.state_dict()
    for k, v in remote.policy.state_dict().items():
        assert th.equal(v, ref[k]), k
