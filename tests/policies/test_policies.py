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


def _stop_biased(model) -> None:
    with th.no_grad():
        model.policy.action_net.bias.copy_(th.tensor([8.0, 0.0, 0.0, 0.0]))  # STOP nearly always


def test_a_policy_trained_with_the_stopping_rule(tmp_path) -> None:
    """STOP has probability 0 where the reading is farther than the radius, in the rollout's
    distribution (forward), predict's (get_distribution) and the update's (evaluate_actions),
    which agree on the log-probabilities; the rule is saved with the policy and acting keeps it."""
    from sb3_egonav.policies.traced import TracedPolicyStep

    env = make_vec_env(lambda: FakePointNavEnv(24, 24, max_steps=10), n_envs=2, seed=1)
    model = FastRecurrentPPO("EgoNavLstmPolicy", env, n_steps=16, batch_size=32, n_epochs=1, seed=0,
                             policy_kwargs={"lstm_hidden_size": 32, "stop_within": 0.5})
    _stop_biased(model)
    policy = model.policy
    obs = env.reset()
    obs["pointgoal"][:, 0] = [3.0, 0.3]  # env 0 reads the goal far, env 1 within the radius
    obs_t, _ = policy.obs_to_tensor(obs)
    state = (th.zeros(policy.lstm_hidden_state_shape[0], 2, policy.lstm_hidden_state_shape[2]),) * 2
    from sb3_contrib.common.recurrent.type_aliases import RNNStates

    states, starts = RNNStates(state, state), th.ones(2)
    with th.no_grad():
        for _ in range(20):
            actions, _, log_prob, _ = policy(obs_t, states, starts)
            assert actions[0] != 0 and actions[1] == 0
            _, eval_log_prob, entropy = policy.evaluate_actions(obs_t, actions, states, starts)
            th.testing.assert_close(eval_log_prob, log_prob)
            assert th.isfinite(entropy).all()
        _, stop_log_prob, _ = policy.evaluate_actions(obs_t, th.zeros(2), states, starts)
        assert stop_log_prob[0] == -th.inf and th.isfinite(stop_log_prob[1])
        dist, _ = policy.get_distribution(obs_t, state, starts)
        assert dist.distribution.probs[0, 0] == 0 and dist.distribution.probs[1, 0] > 0.9
    model.learn(32)  # PPO updates run with the rule (finite losses)
    assert all(th.isfinite(p).all() for p in policy.parameters())
    model.save(tmp_path / "rule.zip")
    loaded = FastRecurrentPPO.load(tmp_path / "rule.zip")
    assert loaded.policy.stop_within == 0.5
    _stop_biased(loaded)
    single = {k: v[:1] for k, v in obs.items()}
    for trace in (True, False):
        step = TracedPolicyStep(loaded.policy, trace=trace)
        assert step.stop_within == 0.5
        for distance, may_stop in ((3.0, False), (0.4, True)):
            single["pointgoal"][0, 0] = distance
            assert (step.act({k: v[0] for k, v in single.items()}) == 0) == may_stop
        assert (step._traced is not None) == trace  # the trace agrees with the masked eager step
    assert TracedPolicyStep(loaded.policy, stop_within=0.2).stop_within == 0.2  # the smaller radius


def test_the_stopping_rule_s_errors() -> None:
    env = make_vec_env(lambda: FakePointNavEnv(24, 24, max_steps=10), n_envs=1, seed=1)
    with pytest.raises(ValueError, match="stop_within"):
        FastRecurrentPPO("EgoNavLstmPolicy", env, policy_kwargs={"stop_within": -1.0})
