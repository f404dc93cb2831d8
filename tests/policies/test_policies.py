"""EgoNav policies: RecurrentPPO smoke runs, save/load with identical predictions, names."""

from __future__ import annotations

import numpy as np
import pytest
import torch as th
from sb3_contrib import RecurrentPPO
from stable_baselines3.common.env_util import make_vec_env

from sb3_egonav.policies import (
    EgoNavExtractor,
    EgoNavLstmPolicy,
    EgoNavResNetLstmPolicy,
    FastRecurrentPPO,
)
from tests.policies.fakes import FakePointNavEnv

th.set_num_threads(1)


def _rollout_actions(model, env, n: int = 12) -> np.ndarray:
    obs = env.reset()
    state, starts, acts = None, np.ones(env.num_envs, dtype=bool), []
    for _ in range(n):
        a, state = model.predict(obs, state, starts, deterministic=True)
        acts.append(a)
        obs, _, dones, _ = env.step(a)
        starts = dones
    return np.stack(acts)


@pytest.mark.parametrize("algo", [RecurrentPPO, FastRecurrentPPO])
@pytest.mark.parametrize("policy", ["EgoNavLstmPolicy", EgoNavResNetLstmPolicy])
def test_smoke_save_load_identical_predict(tmp_path, algo, policy) -> None:
    env = make_vec_env(lambda: FakePointNavEnv(24, 24, rgb=True, max_steps=10), n_envs=2, seed=1)
    model = algo(policy, env, n_steps=16, batch_size=32, n_epochs=1, seed=0,
                 policy_kwargs=dict(lstm_hidden_size=32))
    assert isinstance(model.policy, EgoNavLstmPolicy)
    assert isinstance(model.policy.features_extractor, EgoNavExtractor)
    assert model.policy.normalize_images is False
    model.learn(64)
    assert model.num_timesteps == 64
    model.save(tmp_path / "m.zip")
    loaded = algo.load(tmp_path / "m.zip", env=env)
    assert type(loaded.policy) is type(model.policy)
    assert loaded.policy.fast_lstm is True
    env.seed(5)
    a = _rollout_actions(model, env)
    env.seed(5)
    b = _rollout_actions(loaded, env)
    np.testing.assert_array_equal(a, b)
    for p, q in zip(model.policy.state_dict().values(), loaded.policy.state_dict().values()):
        assert th.equal(p, q)


def test_policy_names_and_paper_sizes(tmp_path) -> None:
    env = make_vec_env(lambda: FakePointNavEnv(16, 16), n_envs=1)
    m = RecurrentPPO("EgoNavLstmPolicy", env, n_steps=8, batch_size=8,
                     policy_kwargs=dict(lstm_hidden_size=64, n_lstm_layers=2, fast_lstm=False))
    assert isinstance(m.policy, EgoNavLstmPolicy) and not m.policy.fast_lstm
    assert m.policy.lstm_actor.num_layers == 2 and m.policy.lstm_actor.hidden_size == 64
    m = FastRecurrentPPO("EgoNavResNetLstmPolicy", env, n_steps=8, batch_size=8)
    assert m.policy.features_extractor.cnn_kind == "resnet"
    # the policy's own save/load keeps the LSTM configuration
    m.policy.save(tmp_path / "policy.pt")
    p = EgoNavResNetLstmPolicy.load(tmp_path / "policy.pt")
    assert p.lstm_actor.hidden_size == m.policy.lstm_actor.hidden_size


def test_real_env_smoke(tmp_path) -> None:
    from sb3_egonav.make import make_vec_env as egonav_vec_env

    env = egonav_vec_env(2, split="tiny", seed=0, vec_env_cls="dummy", width=32, height=32)
    model = FastRecurrentPPO("EgoNavLstmPolicy", env, n_steps=32, batch_size=32, n_epochs=1, seed=0)
    model.learn(64)
    model.save(tmp_path / "r.zip")
    loaded = RecurrentPPO.load(tmp_path / "r.zip")  # a plain RecurrentPPO reads it too
    obs = env.reset()
    a, _ = model.predict(obs, deterministic=True)
    b, _ = loaded.predict(obs, deterministic=True)
    np.testing.assert_array_equal(a, b)
    env.close()


def test_bad_aux_arguments() -> None:
    env = make_vec_env(lambda: FakePointNavEnv(16, 16), n_envs=1)
    with pytest.raises(ValueError, match="privileged"):
        RecurrentPPO("EgoNavLstmPolicy", env, n_steps=8, policy_kwargs=dict(aux_coef=0.5))
    with pytest.raises(ValueError, match="smooth_l1, mse"):
        RecurrentPPO("EgoNavLstmPolicy", env, n_steps=8, policy_kwargs=dict(aux_loss="l3"))
