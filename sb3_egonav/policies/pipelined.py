"""Recurrent rollout collection that acts for one group of envs while the others step.

A vector env whose envs step in groups (one worker process each, :class:`~sb3_egonav.envs.
batched.BatchedVecEnv`) otherwise idles while the learner's process acts: the policy waits for
every env, then every worker waits for the policy. Here, as soon as one group's step arrives,
its next actions are computed and sent while the other groups are still stepping.

The result is sb3-contrib's ``RecurrentPPO.collect_rollouts``, transition for transition: the
same policy for the whole rollout (nothing is one update behind), each env's action from its
own observation and LSTM state, and, because torch samples a batch's rows one after the
other, the same sampled actions for the same seed (groups act in order within each step).
"""

from __future__ import annotations

from typing import Any

import numpy as np
import torch as th
from gymnasium import spaces
from sb3_contrib.common.recurrent.type_aliases import RNNStates
from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.utils import obs_as_tensor
from stable_baselines3.common.vec_env import VecEnv

__all__ = ["collect_pipelined", "supports_group_steps"]


def supports_group_steps(env: VecEnv) -> bool:
    """Whether ``env`` itself (not an inner env reached through a wrapper's attribute
    forwarding) steps its envs in two or more groups."""
    return callable(getattr(type(env), "step_group_async", None)) and len(env.step_groups) > 1


def _rows(obs: Any, s: slice) -> Any:
    return {k: v[s] for k, v in obs.items()} if isinstance(obs, dict) else obs[s]


def _concat(parts: list[Any]) -> Any:
    if isinstance(parts[0], dict):
        return {k: np.concatenate([p[k] for p in parts]) for k in parts[0]}
    return np.concatenate(parts)


def _state_rows(states: RNNStates, s: slice) -> RNNStates:
    return RNNStates(pi=(states.pi[0][:, s], states.pi[1][:, s]), vf=(states.vf[0][:, s], states.vf[1][:, s]))


def _concat_states(parts: list[RNNStates]) -> RNNStates:
    def cat(get: Any) -> th.Tensor:
        return th.cat([get(p) for p in parts], dim=1)

    return RNNStates(pi=(cat(lambda p: p.pi[0]), cat(lambda p: p.pi[1])),
                     vf=(cat(lambda p: p.vf[0]), cat(lambda p: p.vf[1])))


class _Acted:
    """One group's policy outputs for one step."""

    def __init__(self, model: Any, obs: Any, starts: np.ndarray, states: RNNStates) -> None:
        with th.no_grad():
            starts_t = th.tensor(starts, dtype=th.float32, device=model.device)
            actions, self.values, self.log_probs, self.states = model.policy(
                obs_as_tensor(obs, model.device), states, starts_t)
        self.actions = actions.cpu().numpy()
        self.sent = self.actions
        if isinstance(model.action_space, spaces.Box):
            self.sent = np.clip(self.actions, model.action_space.low, model.action_space.high)


def _act_and_send(model: Any, env: VecEnv, g: int, obs: Any, starts: np.ndarray, states: RNNStates) -> _Acted:
    acted = _Acted(model, obs, starts, states)
    env.step_group_async(g, acted.sent)
    return acted


def _bootstrap_timeouts(model: Any, rewards: np.ndarray, dones: np.ndarray, infos: list[dict],
                        states: RNNStates) -> None:
    """Add ``gamma * V(terminal observation)`` to the rewards of episodes cut by a time limit
    (sb3-contrib's rule: the critic's LSTM state after the step's action)."""
    for idx, done in enumerate(dones):
        info = infos[idx]
        if done and info.get("terminal_observation") is not None and info.get("TimeLimit.truncated", False):
            terminal_obs = model.policy.obs_to_tensor(info["terminal_observation"])[0]
            vf = (states.vf[0][:, idx : idx + 1, :].contiguous(), states.vf[1][:, idx : idx + 1, :].contiguous())
            with th.no_grad():
                start = th.tensor([False], dtype=th.float32, device=model.device)
                rewards[idx] += model.gamma * model.policy.predict_values(terminal_obs, vf, start)[0]


def _finish_in_flight(model: Any, env: VecEnv, groups: list[slice], acted: list[_Acted]) -> None:
    """After a callback stopped the rollout: wait for the steps already sent, and leave the
    model's last observation, episode starts and LSTM states where the envs now are (those
    transitions are not stored)."""
    results = [env.step_group_wait(g) for g in range(len(groups))]
    model._last_obs = _concat([r[0] for r in results])
    model._last_episode_starts = np.concatenate([r[2] for r in results])
    model._last_lstm_states = _concat_states([a.states for a in acted])


def collect_pipelined(model: Any, env: VecEnv, callback: BaseCallback, rollout_buffer: Any,
                      n_rollout_steps: int) -> bool:
    """``RecurrentPPO.collect_rollouts`` for a vector env with step groups (see the module);
    returns False when a callback stopped the rollout."""
    groups = env.step_groups
    model.policy.set_training_mode(False)
    rollout_buffer.reset()
    callback.on_rollout_start()
    n = env.num_envs
    acted = [_act_and_send(model, env, g, _rows(model._last_obs, s), model._last_episode_starts[s],
                           _state_rows(model._last_lstm_states, s)) for g, s in enumerate(groups)]
    for n_steps in range(n_rollout_steps):
        last = n_steps == n_rollout_steps - 1
        results, following = [], []
        for g in range(len(groups)):
            results.append(env.step_group_wait(g))
            if not last:  # this group's next step, while the others still step
                obs_g, _, dones_g, _ = results[-1]
                following.append(_act_and_send(model, env, g, obs_g, dones_g, acted[g].states))
        new_obs = _concat([r[0] for r in results])
        rewards = np.concatenate([r[1] for r in results])
        dones = np.concatenate([r[2] for r in results])
        infos = [info for r in results for info in r[3]]
        actions = np.concatenate([a.actions for a in acted])
        values = th.cat([a.values for a in acted])
        log_probs = th.cat([a.log_probs for a in acted])
        lstm_states = _concat_states([a.states for a in acted])
        model.num_timesteps += n
        callback.update_locals(locals())
        if not callback.on_step():
            if following:
                _finish_in_flight(model, env, groups, following)
            return False
        model._update_info_buffer(infos, dones)
        if isinstance(model.action_space, spaces.Discrete):
            actions = actions.reshape(-1, 1)
        _bootstrap_timeouts(model, rewards, dones, infos, lstm_states)
        rollout_buffer.add(model._last_obs, actions, rewards, model._last_episode_starts, values, log_probs,
                           lstm_states=model._last_lstm_states)
        model._last_obs, model._last_episode_starts, model._last_lstm_states = new_obs, dones, lstm_states
        acted = following
    with th.no_grad():
        starts = th.tensor(dones, dtype=th.float32, device=model.device)
        values = model.policy.predict_values(obs_as_tensor(new_obs, model.device), lstm_states.vf, starts)
    rollout_buffer.compute_returns_and_advantage(last_values=values, dones=dones)
    callback.on_rollout_end()
    return True
