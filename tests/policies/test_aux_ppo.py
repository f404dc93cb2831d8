"""Aux-loss recurrent PPO: trains the head, never leaks targets into acting, saves and loads."""

from __future__ import annotations

import numpy as np
import pytest
import torch as th
from sb3_contrib import RecurrentPPO
from stable_baselines3.common.env_util import make_vec_env

from sb3_egonav.policies import AuxLossRecurrentPPO, EgoNavLstmPolicy
from sb3_egonav.wrappers.privileged import PrivilegedTargets
from tests.policies.fakes import FakePointNavEnv

th.set_num_threads(1)


def _env(kind: str = "goal", n: int = 2):
    return make_vec_env(
        lambda: PrivilegedTargets(FakePointNavEnv(20, 20, max_steps=10), kind=kind), n_envs=n, seed=0
    )


@pytest.mark.parametrize("aux", ["goal", "ego"])
def test_aux_ppo_trains_saves_loads(tmp_path, aux: str) -> None:
    env = _env(aux)
    model = AuxLossRecurrentPPO("EgoNavLstmPolicy", env, aux=aux, aux_coef=1.0, n_steps=32,
                                batch_size=32, n_epochs=2, seed=0, policy_kwargs=dict(lstm_hidden_size=32))
    assert model.policy.aux_dim == (2 if aux == "goal" else 4)
    head = [p.detach().clone() for p in model.policy.aux_head.parameters()]
    model.learn(128)
    assert model.policy.last_aux_loss is not None and float(model.policy.last_aux_loss) > 0
    assert any(not th.equal(a, b) for a, b in zip(head, model.policy.aux_head.parameters()))
    model.save(tmp_path / "aux.zip")
    loaded = AuxLossRecurrentPPO.load(tmp_path / "aux.zip", env=env)
    assert loaded.aux == aux and loaded.policy.aux_coef == 1.0
    obs = env.reset()
    np.testing.assert_array_equal(model.predict(obs, deterministic=True)[0],
                                  loaded.predict(obs, deterministic=True)[0])


def test_privileged_targets_never_reach_acting() -> None:
    env = _env("goal", n=4)
    model = AuxLossRecurrentPPO("EgoNavLstmPolicy", env, aux="goal", n_steps=16, batch_size=32, seed=0)
    model.learn(64)
    obs = env.reset()
    rng = np.random.default_rng(0)
    state, starts = None, np.ones(4, dtype=bool)
    for _ in range(8):
        a, new_state = model.predict(obs, state, starts, deterministic=True)
        for _ in range(3):
            tampered = dict(obs, privileged=rng.normal(0, 50, obs["privileged"].shape).astype(np.float32))
            b, other_state = model.predict(tampered, state, starts, deterministic=True)
            np.testing.assert_array_equal(a, b)
            np.testing.assert_array_equal(new_state[0], other_state[0])
        # the action distribution itself is unchanged, not just its argmax
        with th.no_grad():
            pol = model.policy
            o1 = pol.obs_to_tensor(obs)[0]
            o2 = pol.obs_to_tensor(dict(obs, privileged=obs["privileged"] * 0 + 7))[0]
            st = tuple(th.zeros(1, 4, pol.lstm_output_dim) for _ in range(2))
            d1, _ = pol.get_distribution(o1, st, th.ones(4))
            d2, _ = pol.get_distribution(o2, st, th.ones(4))
            assert th.equal(d1.distribution.logits, d2.distribution.logits)
        state, starts = new_state, np.zeros(4, dtype=bool)
        obs, _, dones, _ = env.step(a)
        starts = dones
    # without any privileged key (evaluation env) the policy still acts, identically
    plain = {k: v for k, v in obs.items() if k != "privileged"}
    np.testing.assert_array_equal(model.predict(plain, deterministic=True)[0],
                                  model.predict(obs, deterministic=True)[0])


def test_attached_aux_gradient_equals_explicit_sum() -> None:
    env = _env("goal")
    model = RecurrentPPO(EgoNavLstmPolicy, env, n_steps=24, batch_size=48, seed=0,
                         policy_kwargs=dict(aux_coef=0.7, lstm_hidden_size=16))
    _, cb = model._setup_learn(48, callback=None)
    model.collect_rollouts(model.env, cb, model.rollout_buffer, n_rollout_steps=24)
    data = next(model.rollout_buffer.get(48))
    pol = model.policy
    pol.set_training_mode(True)
    acts = data.actions.long().flatten()
    mask = data.mask > 1e-8

    pol.zero_grad()
    values, logp, _ = pol.evaluate_actions(data.observations, acts, data.lstm_states, data.episode_starts)
    ((values.flatten() - data.returns) ** 2)[mask].mean().add(logp[mask].mean()).backward()
    attached = {n: p.grad.clone() for n, p in pol.named_parameters() if p.grad is not None}

    pol.zero_grad()
    pol.aux_coef, coef = 0.0, pol.aux_coef
    pol.aux_dim, dim = 0, pol.aux_dim  # disable attachment, compute the sum by hand
    values, logp, _ = pol.evaluate_actions(data.observations, acts, data.lstm_states, data.episode_starts)
    pol.aux_dim = dim
    feats = pol.extract_features(data.observations)
    latent, _ = pol._process_sequence(feats, data.lstm_states.pi, data.episode_starts, pol.lstm_actor)
    aux = pol.compute_aux_loss(data.observations, latent)
    loss = ((values.flatten() - data.returns) ** 2)[mask].mean() + logp[mask].mean() + coef * aux
    loss.backward()
    explicit = {n: p.grad.clone() for n, p in pol.named_parameters() if p.grad is not None}
    assert attached.keys() == explicit.keys() and any("aux_head" in n for n in attached)
    for n in explicit:
        th.testing.assert_close(attached[n], explicit[n], atol=1e-6, rtol=1e-5, msg=n)


def test_padding_is_excluded_by_the_validity_flag() -> None:
    pol_env = _env("goal", n=1)
    model = RecurrentPPO(EgoNavLstmPolicy, pol_env, n_steps=8, policy_kwargs=dict(aux_coef=1.0))
    pol = model.policy
    latent = th.randn(6, pol.lstm_output_dim)
    priv = th.randn(6, 3)
    priv[:, -1] = 1.0
    base = pol.compute_aux_loss({"privileged": priv[:3]}, latent[:3])
    padded = priv.clone()
    padded[3:] = 0.0  # what the recurrent buffer pads with
    th.testing.assert_close(pol.compute_aux_loss({"privileged": padded}, latent), base)


def test_errors() -> None:
    plain = make_vec_env(lambda: FakePointNavEnv(16, 16), n_envs=1)
    with pytest.raises(ValueError, match="PrivilegedTargets"):
        AuxLossRecurrentPPO("EgoNavLstmPolicy", plain, aux="goal", n_steps=8)
    with pytest.raises(ValueError, match=r"\(5,\)"):
        AuxLossRecurrentPPO("EgoNavLstmPolicy", _env("goal", 1), aux="ego", n_steps=8)
    with pytest.raises(ValueError, match="goal, ego"):
        AuxLossRecurrentPPO("EgoNavLstmPolicy", _env("goal", 1), aux="pose", n_steps=8)
    with pytest.raises(TypeError, match="EgoNavLstmPolicy"):
        AuxLossRecurrentPPO("MultiInputLstmPolicy", _env("goal", 1), aux="goal", n_steps=8)
