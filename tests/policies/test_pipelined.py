"""Pipelined rollouts (acting for one worker's envs while the other steps) record what
sb3-contrib's own ``collect_rollouts`` records, transition for transition."""

from __future__ import annotations

import numpy as np
import pytest
import torch as th
from stable_baselines3.common.callbacks import BaseCallback

import sb3_egonav
from sb3_egonav.policies.fast_recurrent import FastRecurrentPPO
from sb3_egonav.policies.pipelined import supports_group_steps
from sb3_egonav.policies.policies import EgoNavLstmPolicy

KW = dict(width=16, height=16)
N_ENVS, N_STEPS = 4, 24


def _model(pipelined: bool, max_episode_steps: int = 9, **env_kwargs) -> FastRecurrentPPO:
    venv = sb3_egonav.make_vec_env(N_ENVS, "noisy", "tiny", seed=4, vec_env_cls="batched", workers=2,
                                   max_episode_steps=max_episode_steps, **KW, **env_kwargs)
    return FastRecurrentPPO(EgoNavLstmPolicy, venv, n_steps=N_STEPS, batch_size=48, n_epochs=1, seed=3,
                            device="cpu", pipelined_rollouts=pipelined, policy_kwargs=dict(lstm_hidden_size=16))


class _Recorder(BaseCallback):
    """Records the step locals callbacks see and, every few steps, calls into the env (which
    then has group steps in flight: it answers, and the steps' answers still arrive)."""

    def __init__(self, stop_at: int | None = None) -> None:
        super().__init__()
        self.calls, self.stop_at, self.seen, self.distances = 0, stop_at, [], []

    def _on_step(self) -> bool:
        self.calls += 1
        loc = self.locals
        self.seen.append((loc["dones"].tolist(), np.round(loc["rewards"], 6).tolist(), loc["actions"].tolist(),
                          [i.get("episode_id") for i in loc["infos"]]))
        if self.calls % 5 == 0:
            self.distances.append(self.training_env.get_attr("distance_to_goal"))
        return self.stop_at is None or self.calls < self.stop_at


def _collect(model: FastRecurrentPPO, callback: BaseCallback) -> bool:
    _, cb = model._setup_learn(N_ENVS * N_STEPS, callback=callback)
    return model.collect_rollouts(model.env, cb, model.rollout_buffer, n_rollout_steps=N_STEPS)


def _collected(pipelined: bool, **kwargs) -> tuple[FastRecurrentPPO, _Recorder, list[bool]]:
    """A model built and its first rollout collected, one model at a time (each seeds torch)."""
    model, rec, used = _model(pipelined, **kwargs), _Recorder(), []
    choose = model._collector

    def spy(env):
        fn = choose(env)
        used.append(getattr(fn, "__name__", "") == "<lambda>")
        return fn

    model._collector = spy
    try:
        assert _collect(model, rec)
    finally:
        model.env.close()
    return model, rec, used


def test_pipelined_rollouts_record_the_stock_transitions() -> None:
    th.set_num_threads(1)
    stock, rec_s, used_s = _collected(False)
    piped, rec_p, used_p = _collected(True)
    assert used_s == [False] and used_p == [True]
    a, b = stock.rollout_buffer, piped.rollout_buffer
    np.testing.assert_array_equal(a.actions, b.actions)
    assert len(np.unique(a.actions)) > 1
    for key in a.observations:
        np.testing.assert_array_equal(a.observations[key], b.observations[key], err_msg=key)
    np.testing.assert_array_equal(a.episode_starts, b.episode_starts)
    assert a.episode_starts[1:].sum() >= N_ENVS  # auto-resets inside the rollout
    for name in ("rewards", "values", "log_probs", "returns", "advantages",
                 "hidden_states_pi", "cell_states_pi", "hidden_states_vf", "cell_states_vf"):
        np.testing.assert_allclose(getattr(a, name), getattr(b, name), rtol=1e-5, atol=1e-6, err_msg=name)
    assert stock.num_timesteps == piped.num_timesteps == N_ENVS * N_STEPS
    assert [e["l"] for e in stock.ep_info_buffer] == [e["l"] for e in piped.ep_info_buffer]
    assert rec_s.calls == rec_p.calls == N_STEPS
    # callbacks see the stock step locals; a callback reading the envs themselves finds them
    # one step further on (their next actions were sent before it ran)
    assert rec_s.seen == rec_p.seen
    assert len(rec_p.distances) == N_STEPS // 5 and all(len(d) == N_ENVS for d in rec_p.distances)
    for key in stock._last_obs:
        np.testing.assert_array_equal(stock._last_obs[key], piped._last_obs[key])


def test_time_limit_truncations_are_bootstrapped_as_stock() -> None:
    """Episodes cut at 3 steps: each truncated reward gets gamma * V(terminal obs)."""
    th.set_num_threads(1)
    stock, piped = _collected(False, max_episode_steps=3)[0], _collected(True, max_episode_steps=3)[0]
    np.testing.assert_array_equal(stock.rollout_buffer.actions, piped.rollout_buffer.actions)
    for name in ("rewards", "returns"):
        np.testing.assert_allclose(getattr(stock.rollout_buffer, name), getattr(piped.rollout_buffer, name),
                                   rtol=1e-5, atol=1e-6, err_msg=name)


def test_a_callback_stop_leaves_the_model_where_the_envs_are() -> None:
    """Stopped mid-rollout, the steps already sent are finished: the model's last observation is
    each env's current one, and the env steps again normally."""
    th.set_num_threads(1)
    model = _model(True, localization="gt")
    try:
        assert not _collect(model, _Recorder(stop_at=5))
        np.testing.assert_allclose(model._last_obs["pointgoal"], np.stack(model.env.env_method("pointgoal")),
                                   atol=1e-6)
        model.env.step(np.zeros(N_ENVS, dtype=np.int64))
    finally:
        model.env.close()


@pytest.mark.parametrize("vec_localization", [True, False])
def test_only_an_env_that_itself_steps_in_groups_is_pipelined(vec_localization: bool) -> None:
    """A wrapper forwards unknown attributes to the env inside it; the pipelined collector must
    not step the inner env past the wrapper (the vector-level localization)."""
    venv = sb3_egonav.make_vec_env(2, "noisy", "tiny", seed=0, vec_env_cls="batched", workers=2,
                                   localization="ego", odometer="dead_reckoning",
                                   vec_localization=vec_localization, **KW)
    try:
        assert supports_group_steps(venv) is (not vec_localization)
    finally:
        venv.close()


def test_the_option_must_be_a_bool() -> None:
    """A command line's ``pipelined_rollouts=False`` (not JSON) arrives as a string: refused, not
    read as true."""
    venv = sb3_egonav.make_vec_env(2, "habitat2019", "tiny", seed=0, vec_env_cls="dummy", **KW)
    with pytest.raises(ValueError, match="pipelined_rollouts must be True or False"):
        FastRecurrentPPO(EgoNavLstmPolicy, venv, n_steps=8, batch_size=16, pipelined_rollouts="False")
    venv.close()
