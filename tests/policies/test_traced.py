"""The traced acting step of recurrent policies: same actions as the eager policy and predict."""

from __future__ import annotations

import numpy as np
import pytest
import torch

import sb3_egonav
from sb3_egonav.policies import EgoNavLstmPolicy, FastRecurrentPPO
from sb3_egonav.policies.traced import TracedPolicyStep, policy_input_keys

SMALL = {"width": 32, "height": 32}


@pytest.fixture(scope="module")
def env_and_model():
    torch.set_num_threads(1)
    env = sb3_egonav.make_env(split="tiny", **SMALL)
    model = FastRecurrentPPO(EgoNavLstmPolicy, env, n_steps=8, batch_size=8, seed=0, device="cpu",
                             policy_kwargs={"lstm_hidden_size": 16, "n_lstm_layers": 2})
    yield env, model
    env.close()


def _play(env, act, reset, episodes=2, steps=30):
    actions, observations = [], []
    for episode in range(episodes):
        obs, _ = env.reset(seed=episode)
        reset(20 + episode)
        for _ in range(steps):
            observations.append(obs)
            actions.append(act(obs))
            obs, *_ = env.step(actions[-1] if actions[-1] != 0 else 1)
    return actions, observations


class _Predict:
    """``model.predict`` with its state, seeded per episode like evaluation."""

    def __init__(self, model, deterministic: bool) -> None:
        self.model, self.deterministic = model, deterministic

    def reset(self, seed: int) -> None:
        self.state, self.start = None, np.ones((1,), dtype=bool)
        torch.manual_seed(seed)

    def act(self, obs) -> int:
        action, self.state = self.model.predict(obs, self.state, self.start, self.deterministic)
        self.start = np.zeros((1,), dtype=bool)
        return int(action)


class _Stepper:
    def __init__(self, step: TracedPolicyStep, deterministic: bool) -> None:
        self.step, self.deterministic = step, deterministic

    def reset(self, seed: int) -> None:
        self.step.reset()
        torch.manual_seed(seed)

    def act(self, obs) -> int:
        return self.step.act(obs, deterministic=self.deterministic)


def test_traced_step_acts_as_predict(env_and_model) -> None:
    env, model = env_and_model
    for deterministic in (False, True):
        ref = _Predict(model, deterministic)
        expected, _ = _play(env, ref.act, ref.reset)
        for trace in (True, False):
            runner = _Stepper(TracedPolicyStep(model.policy, trace=trace), deterministic)
            got, _ = _play(env, runner.act, runner.reset)
            assert got == expected, (trace, deterministic)
            assert (runner.step._traced is not None) == trace
        assert len(set(expected)) > 1


def test_traced_logits_and_state_equal_eager(env_and_model) -> None:
    env, model = env_and_model
    traced, eager = TracedPolicyStep(model.policy), TracedPolicyStep(model.policy, trace=False)
    obs, _ = env.reset(seed=3)
    for t in range(12):
        a = traced.act(obs, deterministic=True)
        assert a == eager.act(obs, deterministic=True)
        if t > 1:
            for x, y in zip(traced._states, eager._states):
                torch.testing.assert_close(x, y, rtol=1e-5, atol=1e-6)
        obs, *_ = env.step(a if a != 0 else 1)


def test_input_keys_skip_what_the_extractor_ignores(env_and_model) -> None:
    env, model = env_and_model
    keys = policy_input_keys(model.policy)
    assert set(keys) == set(model.policy.pi_features_extractor.used_keys)
    step = TracedPolicyStep(model.policy)
    obs, _ = env.reset(seed=0)
    # keys the policy does not read may be missing; a key it reads may not
    step.act({k: obs[k] for k in keys})
    missing = dict(obs)
    del missing["depth"]
    with pytest.raises(KeyError, match="depth"):
        step.act(missing)


def test_tracing_failure_falls_back_to_eager(env_and_model, monkeypatch) -> None:
    env, model = env_and_model

    def broken(*args, **kwargs):
        raise RuntimeError("no tracing here")

    monkeypatch.setattr(torch.jit, "trace", broken)
    step = TracedPolicyStep(model.policy)
    obs, _ = env.reset(seed=0)
    with pytest.warns(UserWarning, match="tracing failed"):
        a = step.act(obs, deterministic=True)
    assert not step.trace and step._traced is None
    assert a == TracedPolicyStep(model.policy, trace=False).act(obs, deterministic=True)


def test_disagreeing_trace_falls_back_to_eager(env_and_model, monkeypatch) -> None:
    env, model = env_and_model
    real = torch.jit.freeze

    def skewed(module, *args, **kwargs):
        frozen = real(module, *args, **kwargs)
        def call(*xs):
            logits, h, c = frozen(*xs)
            return logits + torch.tensor([1.0, 0.0, 0.0, 0.0]), h, c  # not a mere shift

        return call

    monkeypatch.setattr(torch.jit, "freeze", skewed)
    step = TracedPolicyStep(model.policy)
    obs, _ = env.reset(seed=0)
    with pytest.warns(UserWarning, match="disagrees"):
        step.act(obs)
    assert not step.trace


def test_rejects_policies_it_cannot_step() -> None:
    class Box:
        import gymnasium

        observation_space = gymnasium.spaces.Box(0, 1, (3,))
        action_space = gymnasium.spaces.Discrete(2)

    with pytest.raises(ValueError, match="Dict observation space"):
        TracedPolicyStep(Box())


def test_onednn_setting_is_restored_after_each_step(env_and_model) -> None:
    env, model = env_and_model
    step = TracedPolicyStep(model.policy)
    obs, _ = env.reset(seed=0)
    for setting in (True, False):
        torch.backends.mkldnn.enabled = setting
        try:
            step.act(obs)
            step.act(obs)
            assert torch.backends.mkldnn.enabled is setting
        finally:
            torch.backends.mkldnn.enabled = True


def test_the_stopping_rule_masks_stop_while_the_goal_reads_farther(env_and_model) -> None:
    import copy

    from sb3_egonav.actions import STOP

    env, model = env_and_model
    policy = copy.deepcopy(model.policy)
    with torch.no_grad():
        policy.action_net.bias.copy_(torch.tensor([20.0, 0.0, 0.0, 0.0]))  # STOP all but surely
    obs, _ = env.reset(seed=0)
    for trace in (True, False):
        free = TracedPolicyStep(policy, trace=trace)
        ruled = TracedPolicyStep(policy, trace=trace, stop_within=0.5)
        for distance, may_stop in ((3.0, False), (0.51, False), (0.5, True), (0.1, True)):
            reading = {**obs, "pointgoal": np.array([distance, 0.3], dtype=np.float32)}
            for deterministic in (True, False):
                assert free.act(reading, deterministic) == STOP
                assert (ruled.act(reading, deterministic) == STOP) == may_stop, (distance, trace)
    with pytest.raises(KeyError, match="pointgoal"):
        TracedPolicyStep(policy, stop_within=0.5).act({k: v for k, v in obs.items() if k != "pointgoal"})
    with pytest.raises(ValueError, match="stop_within"):
        TracedPolicyStep(policy, stop_within=-0.1)
