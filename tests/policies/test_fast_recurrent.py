"""The fast sequence path gives the same LSTM outputs, losses and gradients as sb3-contrib's."""

from __future__ import annotations

import numpy as np
import pytest
import torch as th
from sb3_contrib import RecurrentPPO
from sb3_contrib.common.recurrent.policies import (
    RecurrentActorCriticPolicy,
    RecurrentMultiInputActorCriticPolicy,
)
from stable_baselines3.common.env_util import make_vec_env

from sb3_egonav.policies.aux_ppo import AuxLossRecurrentPPO
from sb3_egonav.policies.fast_recurrent import (
    FastMultiInputLstmPolicy,
    FastRecurrentPPO,
    MaskedRecurrentDictRolloutBuffer,
    PaddedRNNStates,
    channels_last_images,
    fast_process_sequence,
    packed_process_sequence,
)
from sb3_egonav.policies.policies import EgoNavLstmPolicy
from sb3_egonav.wrappers.privileged import PrivilegedTargets
from tests.policies.fakes import FakePointNavEnv

th.set_num_threads(1)


@pytest.mark.parametrize("n_layers", [1, 2])
def test_fast_process_sequence_matches_stock_loop(n_layers: int) -> None:
    th.manual_seed(0)
    n_seq, steps, dim, hidden = 5, 17, 6, 8
    lstm = th.nn.LSTM(dim, hidden, num_layers=n_layers)
    feats = th.randn(n_seq * steps, dim, requires_grad=True)
    starts = (th.rand(n_seq * steps) < 0.15).float()
    starts[0] = 1.0
    states = (th.randn(n_layers, n_seq, hidden), th.randn(n_layers, n_seq, hidden))
    stock_out, stock_states = RecurrentActorCriticPolicy._process_sequence(feats, states, starts, lstm)
    assert (starts.reshape(n_seq, steps)[:, 1:] > 0).any()  # the slow loop really ran
    (g_stock,) = th.autograd.grad(stock_out.square().sum(), feats)
    fast_out, fast_states = fast_process_sequence(feats, states, starts, lstm)
    (g_fast,) = th.autograd.grad(fast_out.square().sum(), feats)
    assert fast_out.shape == stock_out.shape == (n_seq * steps, hidden)
    th.testing.assert_close(fast_out, stock_out, atol=1e-5, rtol=1e-5)
    th.testing.assert_close(fast_states[0], stock_states[0], atol=1e-5, rtol=1e-5)
    th.testing.assert_close(g_fast, g_stock, atol=1e-5, rtol=1e-5)


def test_no_start_and_single_step_cases() -> None:
    th.manual_seed(1)
    lstm = th.nn.LSTM(3, 4)
    states = (th.randn(1, 2, 4), th.randn(1, 2, 4))
    feats = th.randn(2 * 6, 3)
    for starts in (th.zeros(12), th.tensor([1.0] + [0.0] * 11)):
        a, _ = RecurrentActorCriticPolicy._process_sequence(feats, states, starts, lstm)
        b, _ = fast_process_sequence(feats, states, starts, lstm)
        th.testing.assert_close(a, b, atol=1e-6, rtol=1e-6)
    one = th.randn(2, 3)
    a, sa = RecurrentActorCriticPolicy._process_sequence(one, states, th.tensor([1.0, 0.0]), lstm)
    b, sb = fast_process_sequence(one, states, th.tensor([1.0, 0.0]), lstm)
    th.testing.assert_close(a, b)
    th.testing.assert_close(sa[1], sb[1])


@pytest.mark.parametrize("n_layers", [1, 2])
def test_packed_sequences_give_the_stock_outputs_on_real_steps(n_layers: int) -> None:
    """Sequences padded at the end (the buffer's layout): the packed LSTM gives sb3-contrib's
    outputs, final states and gradients on the real steps, and computes only those."""
    th.manual_seed(2)
    n_seq, steps, dim, hidden = 6, 9, 5, 7
    lstm = th.nn.LSTM(dim, hidden, num_layers=n_layers)
    lengths = th.tensor([9, 1, 4, 9, 2, 6])
    valid = (th.arange(steps).unsqueeze(0) < lengths.unsqueeze(1)).reshape(-1)
    feats = th.randn(n_seq * steps, dim, requires_grad=True)
    starts = th.zeros(n_seq, steps)
    starts[[0, 2, 5], 0] = 1.0  # some sequences start an episode at t = 0, none later
    starts = starts.reshape(-1)
    states = (th.randn(n_layers, n_seq, hidden), th.randn(n_layers, n_seq, hidden))
    stock, _ = RecurrentActorCriticPolicy._process_sequence(feats, states, starts, lstm)
    (g_stock,) = th.autograd.grad(stock[valid].square().sum(), feats)
    rows = []
    forward = lstm.forward

    def spy(x, hx=None):
        rows.append(int(x.data.shape[0]))
        return forward(x, hx)

    lstm.forward = spy
    out, (h, _c) = packed_process_sequence(feats, states, starts, lstm, valid)
    (g_packed,) = th.autograd.grad(out[valid].square().sum(), feats)
    assert rows == [int(lengths.sum())]  # one call over the real steps only
    th.testing.assert_close(out[valid], stock[valid], atol=1e-5, rtol=1e-5)
    assert th.all(out[~valid] == 0)
    th.testing.assert_close(g_packed, g_stock, atol=1e-5, rtol=1e-5)
    # the final state of each sequence is the one after its last real step
    for k in range(n_seq):
        last = k * steps + int(lengths[k]) - 1
        th.testing.assert_close(h[-1, k], stock[last], atol=1e-5, rtol=1e-5)
    # layouts the buffer never makes are left to the unpacked path
    later_start = starts.clone().reshape(n_seq, steps)
    later_start[0, 3] = 1.0
    assert packed_process_sequence(feats, states, later_start.reshape(-1), lstm, valid) is None
    holes = valid.clone()
    holes[1] = False  # a padded step before a real one
    assert packed_process_sequence(feats, states, starts, lstm, holes) is None


def test_training_images_are_channels_last_with_the_same_values() -> None:
    depth, goal = th.rand(5, 1, 8, 8), th.rand(5, 2)
    out = channels_last_images({"depth": depth, "pointgoal": goal})
    assert out["depth"].stride() == (64, 1, 8, 1)  # restrided, one channel too
    assert th.equal(out["depth"], depth) and out["pointgoal"] is goal
    rgb = channels_last_images(th.rand(2, 3, 4, 4))
    assert rgb.is_contiguous(memory_format=th.channels_last)


def _ppo_loss(model: RecurrentPPO, data, values, log_prob, entropy) -> th.Tensor:
    """sb3-contrib's RecurrentPPO loss (clip 0.2, no value clipping)."""
    mask = data.mask > 1e-8
    values = values.flatten()
    adv = data.advantages
    adv = (adv - adv[mask].mean()) / (adv[mask].std() + 1e-8)
    ratio = th.exp(log_prob - data.old_log_prob)
    pg = -th.mean(th.min(adv * ratio, adv * th.clamp(ratio, 0.8, 1.2))[mask])
    vl = th.mean(((data.returns - values) ** 2)[mask])
    ent = -th.mean(entropy[mask])
    return pg + model.ent_coef * ent + model.vf_coef * vl


def _filled_model(policy, n_envs: int = 3, n_steps: int = 48, **policy_kwargs) -> RecurrentPPO:
    env = make_vec_env(lambda: FakePointNavEnv(24, 24, max_steps=9), n_envs=n_envs, seed=0)
    model = RecurrentPPO(
        policy, env, n_steps=n_steps, batch_size=64, seed=0, ent_coef=0.01,
        policy_kwargs=dict(lstm_hidden_size=32, **policy_kwargs),
    )
    _, callback = model._setup_learn(n_steps * n_envs, callback=None)
    model.collect_rollouts(model.env, callback, model.rollout_buffer, n_rollout_steps=n_steps)
    return model


@pytest.mark.parametrize(
    "policy, kwargs",
    [(EgoNavLstmPolicy, {}), (FastMultiInputLstmPolicy, {}), (EgoNavLstmPolicy, {"shared_lstm": True, "enable_critic_lstm": False})],
)
def test_fast_training_loss_and_gradients_equal_stock(policy, kwargs) -> None:
    model = _filled_model(policy, **kwargs)
    np.random.seed(3)
    batches = list(model.rollout_buffer.get(64))
    pol = model.policy
    pol.set_training_mode(True)
    checked_padding = False
    for data in batches:
        actions = data.actions.long().flatten()
        results = []
        for fast in (False, True):
            pol.fast_lstm = fast
            pol.zero_grad()
            extra = {"valid_mask": data.mask > 1e-8} if fast else {}
            values, log_prob, entropy = pol.evaluate_actions(
                data.observations, actions, data.lstm_states, data.episode_starts, **extra
            )
            loss = _ppo_loss(model, data, values, log_prob, entropy)
            loss.backward()
            grads = {n: p.grad.detach().clone() for n, p in pol.named_parameters() if p.grad is not None}
            results.append((loss.detach(), grads))
        (l_stock, g_stock), (l_fast, g_fast) = results
        checked_padding |= bool((data.mask < 0.5).any())
        th.testing.assert_close(l_fast, l_stock, atol=1e-5, rtol=1e-5)
        assert g_fast.keys() == g_stock.keys() and len(g_stock) > 5
        for name in g_stock:
            th.testing.assert_close(g_fast[name], g_stock[name], atol=1e-5, rtol=1e-5, msg=name)
    assert checked_padding, "the batch had no padding: the masked feature path went untested"
    # episode starts inside minibatch sequences make the stock code loop step by step
    assert any(float(d.episode_starts.sum()) > 0 for d in batches)


def test_fast_recurrent_ppo_learns_and_reloads(tmp_path) -> None:
    env = make_vec_env(lambda: FakePointNavEnv(16, 16, max_steps=12), n_envs=2, seed=0)
    model = FastRecurrentPPO("MultiInputLstmPolicy", env, n_steps=32, batch_size=32, n_epochs=1, seed=0)
    assert isinstance(model.policy, FastMultiInputLstmPolicy) and model.policy.fast_lstm
    before = [p.detach().clone() for p in model.policy.parameters()]
    model.learn(128)
    assert any(not th.equal(a, b) for a, b in zip(before, model.policy.parameters()))
    model.save(tmp_path / "m.zip")
    loaded = FastRecurrentPPO.load(tmp_path / "m.zip")
    obs = env.reset()
    a1, _ = model.predict(obs, deterministic=True)
    a2, _ = loaded.predict(obs, deterministic=True)
    np.testing.assert_array_equal(a1, a2)


def _rollout(without_onednn: bool):
    env = make_vec_env(lambda: FakePointNavEnv(24, 24, max_steps=9), n_envs=2, seed=0)
    model = FastRecurrentPPO(EgoNavLstmPolicy, env, n_steps=32, batch_size=64, seed=0, device="cpu",
                             policy_kwargs=dict(lstm_hidden_size=32))
    model.rollouts_without_onednn = without_onednn
    seen: dict[str, list[bool]] = {"lstm": [], "cnn": []}
    for key, module in (("lstm", model.policy.lstm_actor), ("cnn", model.policy.features_extractor)):
        forward = module.forward

        def spy(*args, _forward=forward, _key=key, **kwargs):
            seen[_key].append(th.backends.mkldnn.enabled)
            return _forward(*args, **kwargs)

        module.forward = spy
    _, callback = model._setup_learn(64, callback=None)
    model.collect_rollouts(model.env, callback, model.rollout_buffer, n_rollout_steps=32)
    return model.rollout_buffer, seen


def test_rollouts_run_the_lstm_without_onednn_and_the_setting_restored() -> None:
    """Acting: the LSTM on ATen's kernels (oneDNN off), the convolutions on oneDNN's."""
    assert th.backends.mkldnn.enabled
    buf_off, seen_off = _rollout(True)
    assert seen_off["lstm"] and not any(seen_off["lstm"])
    assert seen_off["cnn"] and all(seen_off["cnn"])
    assert th.backends.mkldnn.enabled  # restored
    buf_on, seen_on = _rollout(False)
    assert all(seen_on["lstm"]) and all(seen_on["cnn"])
    # the same rollouts up to float rounding
    np.testing.assert_array_equal(buf_off.actions, buf_on.actions)
    np.testing.assert_allclose(buf_off.values, buf_on.values, rtol=1e-4, atol=1e-5)
    np.testing.assert_allclose(buf_off.log_probs, buf_on.log_probs, rtol=1e-4, atol=1e-5)


def test_rollouts_call_the_policy_once_per_vector_step() -> None:
    """Acting is one batched policy call per vector step for all envs; the only other calls are
    the value of each time-limit truncation's terminal observation (bootstrapping) and the last
    observation's value."""
    n_envs, n_steps = 4, 20
    env = make_vec_env(lambda: FakePointNavEnv(16, 16, max_steps=7), n_envs=n_envs, seed=0)
    model = FastRecurrentPPO(EgoNavLstmPolicy, env, n_steps=n_steps, batch_size=40, n_epochs=1, seed=0,
                             policy_kwargs=dict(lstm_hidden_size=16))
    calls: dict[str, list[int]] = {"forward": [], "predict_values": []}
    truncations = []
    for name in calls:
        original = getattr(model.policy, name)

        def counted(obs, *args, _name=name, _original=original, **kwargs):
            calls[_name].append(next(iter(obs.values())).shape[0])
            return _original(obs, *args, **kwargs)

        setattr(model.policy, name, counted)
    step = env.step_wait

    def step_wait():
        out = step()
        truncations.append(sum(bool(i.get("TimeLimit.truncated")) for i in out[3]))
        return out

    env.step_wait = step_wait
    model.learn(n_steps * n_envs)
    assert calls["forward"] == [n_envs] * n_steps  # one call, all envs in the batch
    assert sum(truncations) > 0
    assert calls["predict_values"] == [1] * sum(truncations) + [n_envs]
    env.close()


def _trained(algo, policy, env_fn=None, steps: int = 128, **policy_kwargs) -> RecurrentPPO:
    """``algo`` trained for two rollouts of a tiny config (minibatches cut across sequences)."""
    env = make_vec_env(env_fn or (lambda: FakePointNavEnv(16, 16, max_steps=9)), n_envs=2, seed=0)
    model = algo(policy, env, n_steps=32, batch_size=24, n_epochs=2, seed=0, device="cpu", ent_coef=0.01,
                 policy_kwargs=dict(lstm_hidden_size=16, **policy_kwargs))
    model.rollouts_without_onednn = False  # the same rollout kernels as RecurrentPPO's
    model.learn(steps)
    return model


def _train_logs(model: RecurrentPPO) -> dict[str, float]:
    # learn() dumps the log before each train(), so the last train's values are still there
    return {k: v for k, v in model.logger.name_to_value.items() if k.startswith("train/")}


@pytest.mark.parametrize(
    "policy, kwargs",
    [(RecurrentMultiInputActorCriticPolicy, {}), (EgoNavLstmPolicy, {"fast_lstm": False})],
)
def test_training_is_stock_recurrent_ppo_bit_for_bit(policy, kwargs) -> None:
    """Without the fast path FastRecurrentPPO is RecurrentPPO: same parameters, same logs."""
    stock = _trained(RecurrentPPO, policy, **kwargs)
    ours = _trained(FastRecurrentPPO, policy, **kwargs)
    assert isinstance(ours.rollout_buffer, MaskedRecurrentDictRolloutBuffer)
    a, b = stock.policy.state_dict(), ours.policy.state_dict()
    assert a.keys() == b.keys()
    for name in a:
        assert th.equal(a[name], b[name]), name
    assert ours._n_updates == stock._n_updates == 4
    assert _train_logs(ours) == _train_logs(stock)


def test_fast_training_matches_stock_recurrent_ppo() -> None:
    """The fast path (one LSTM call per chunk, features of real steps only) trains like stock
    RecurrentPPO up to float rounding, and it did use the padding mask."""
    stock = _trained(RecurrentPPO, EgoNavLstmPolicy, fast_lstm=False)
    seen: list[bool] = []
    masked = EgoNavLstmPolicy._masked_features

    def spy(self, obs, valid_mask):
        if self.training:
            seen.append(valid_mask is not None and not bool(valid_mask.all()))
        return masked(self, obs, valid_mask)

    import sb3_egonav.policies.fast_recurrent as fast_module

    packed_calls: list[bool] = []
    packed = fast_module.packed_process_sequence

    def packed_spy(*args):
        out = packed(*args)
        packed_calls.append(out is not None)
        return out

    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(EgoNavLstmPolicy, "_masked_features", spy)
        mp.setattr(fast_module, "packed_process_sequence", packed_spy)
        fast = _trained(FastRecurrentPPO, EgoNavLstmPolicy)
    assert fast.policy.fast_lstm and any(seen)  # padded minibatches got their mask
    assert packed_calls and all(packed_calls)  # every minibatch ran the packed LSTM
    a, b = stock.policy.state_dict(), fast.policy.state_dict()
    for name in a:
        th.testing.assert_close(b[name], a[name], atol=1e-6, rtol=1e-5, msg=name)
    assert _train_logs(fast).keys() == _train_logs(stock).keys()


def test_buffer_states_carry_the_padding_mask() -> None:
    model = _trained(FastRecurrentPPO, EgoNavLstmPolicy, steps=64)
    np.random.seed(0)
    batches = list(model.rollout_buffer.get(24))
    assert any(bool((d.mask < 0.5).any()) for d in batches)
    for d in batches:
        assert isinstance(d.lstm_states, PaddedRNNStates)
        pi, vf = d.lstm_states  # still a two-field RNNStates to sb3-contrib
        assert pi[0].shape[1] == vf[0].shape[1]
        assert th.equal(d.lstm_states.valid_mask, d.mask > 1e-8)


def test_aux_loss_is_logged_alongside_the_stock_logs() -> None:
    env_fn = lambda: PrivilegedTargets(FakePointNavEnv(16, 16, max_steps=9), kind="goal")  # noqa: E731
    model = _trained(AuxLossRecurrentPPO, "EgoNavLstmPolicy", env_fn=env_fn)
    logs = _train_logs(model)
    assert logs["train/aux_loss"] > 0
    stock = _trained(RecurrentPPO, EgoNavLstmPolicy, fast_lstm=False)
    assert logs.keys() - {"train/aux_loss"} == _train_logs(stock).keys()
    assert model.policy._aux_loss_log is None  # only collected during train()
