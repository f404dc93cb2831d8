"""A recurrent policy's acting step as one frozen TorchScript graph.

Acting with an sb3-contrib recurrent policy one step at a time spends much of its time in
Python: ``get_distribution`` goes through observation preprocessing, the features extractor, the
LSTM's sequence handling and the heads, each a chain of small modules. :class:`TracedPolicyStep`
traces that chain for a batch of one observation into a frozen TorchScript graph and checks it
against the eager policy on the first call; evaluation (:func:`sb3_egonav.evaluation.evaluate`)
acts through it on the CPU.

The traced step computes exactly what ``policy.get_distribution`` computes for one step (the
LSTM state zeroed at an episode start, then one LSTM step, the actor MLP and the action head),
so the action logits agree with the eager ones to float rounding (checked on the first call;
any disagreement, or a policy the tracer cannot handle, falls back to the eager step with a
warning).

The traced step runs with oneDNN (``torch.backends.mkldnn``) switched off for its duration:
for one LSTM step at batch 1 on a CPU thread, oneDNN's kernel is several times slower than
ATen's own (``benchmarks/policy_step.py`` measures the whole step; the documentation's results
page states the figures). The flag is restored after every call, so the rest of the process
(the odometer's convolutions, training) keeps its setting.
"""

from __future__ import annotations

from collections.abc import Iterator, Mapping
from contextlib import contextmanager
from typing import Any

import numpy as np
import torch as th
from torch import nn

from sb3_egonav.actions import STOP, check_stop_within
from sb3_egonav.networks import freeze_trace

__all__ = ["TracedPolicyStep", "forbid_stop", "policy_input_keys", "onednn_off"]

def forbid_stop(logits: th.Tensor, rows: th.Tensor | None = None) -> th.Tensor:
    """A copy of action ``logits`` with STOP's at -inf (probability 0): in every row, or where
    the bool per row ``rows`` is true. The one mask of the stopping rule, for the acting step
    here and for :class:`~sb3_egonav.policies.EgoNavLstmPolicy`'s distribution."""
    logits = logits.clone()
    stop = logits[..., STOP]
    logits[..., STOP] = -th.inf if rows is None else stop.masked_fill(rows.to(stop.device), -th.inf)
    return logits


def _goal_distance(obs: Mapping[str, Any]) -> float:
    """The goal distance the observation holds (``pointgoal`` is ``(distance, angle)``)."""
    try:
        return float(np.asarray(obs["pointgoal"]).reshape(-1)[0])
    except KeyError:
        raise KeyError("the stopping rule (stop_within) reads the observation's 'pointgoal', missing here") from None


@contextmanager
def onednn_off() -> Iterator[None]:
    """Run the block with oneDNN (``torch.backends.mkldnn``) off, then restore the setting.

    oneDNN's LSTM is slower than ATen's kernels for the small batches of acting (see the module
    docstring).
    """
    mkldnn = th.backends.mkldnn
    enabled = mkldnn.enabled
    mkldnn.enabled = False
    try:
        yield
    finally:
        mkldnn.enabled = enabled


def policy_input_keys(policy: Any) -> tuple[str, ...]:
    """The observation keys the policy's actor reads: its features extractor's ``used_keys``
    when it declares them (:class:`~sb3_egonav.policies.extractors.EgoNavExtractor`), else every
    key of its ``Dict`` observation space."""
    keys = tuple(policy.observation_space.spaces)
    used = getattr(getattr(policy, "pi_features_extractor", None), "used_keys", None)
    if callable(used):
        used = used()
    if used:
        chosen = tuple(k for k in keys if k in set(used))
        if chosen:
            return chosen
    return keys


class _Step(nn.Module):
    """``(obs tensors..., h, c, start) -> (logits, h, c)`` of one acting step."""

    def __init__(self, policy: Any, keys: tuple[str, ...]) -> None:
        super().__init__()
        self.policy = policy
        self.keys = keys

    def forward(self, *args: th.Tensor) -> tuple[th.Tensor, th.Tensor, th.Tensor]:
        n = len(self.keys)
        obs = dict(zip(self.keys, args[:n]))
        h, c, start = args[n], args[n + 1], args[n + 2]
        policy = self.policy
        # as RecurrentActorCriticPolicy.get_distribution, for a single step of one env
        features = _actor_features(policy, obs)
        keep = (1.0 - start).view(1, -1, 1)
        out, (h, c) = policy.lstm_actor(features.unsqueeze(0), (keep * h, keep * c))
        latent = policy.mlp_extractor.forward_actor(th.flatten(out.transpose(0, 1), 0, 1))
        return policy.action_net(latent), h, c


def _actor_features(policy: Any, obs: dict[str, th.Tensor]) -> th.Tensor:
    from stable_baselines3.common.policies import BaseModel

    return BaseModel.extract_features(policy, obs, policy.pi_features_extractor)


class TracedPolicyStep:
    """Act with an sb3-contrib recurrent ``Dict``-observation, ``Discrete``-action policy one
    step at a time through a frozen TorchScript trace of its acting step (CPU).

    Args:
        policy: A ``RecurrentActorCriticPolicy`` (e.g. ``model.policy``); put in eval mode.
        trace: Trace the step (``False``: always run the eager ``get_distribution``).
        stop_within: The stopping rule (:func:`~sb3_egonav.actions.check_stop_within`): STOP is masked out of the
            action distribution while the observed goal distance (``obs["pointgoal"][0]``, the
            localization's estimate) is above this many metres; the policy then takes its
            choice among the other actions. ``None``: the policy stops when it chooses. A policy
            trained with a rule of its own (``EgoNavLstmPolicy(stop_within=...)``) keeps it: the
            smaller of the two radii applies.

    The LSTM state lives in the object: :meth:`reset` before each episode, then :meth:`act`.
    """

    def __init__(self, policy: Any, trace: bool = True, stop_within: float | None = None) -> None:
        from gymnasium import spaces

        if not isinstance(getattr(policy, "observation_space", None), spaces.Dict):
            raise ValueError("TracedPolicyStep needs a policy with a Dict observation space")
        if not isinstance(getattr(policy, "action_space", None), spaces.Discrete):
            raise ValueError("TracedPolicyStep needs a policy with a Discrete action space")
        self.policy = policy
        #: the policy's own stopping rule (applied by its get_distribution), and the one applied here
        self._own_rule = check_stop_within(getattr(policy, "stop_within", None))
        radii = [r for r in (check_stop_within(stop_within), self._own_rule) if r is not None]
        self.stop_within = min(radii) if radii else None
        policy.set_training_mode(False)
        self.device = policy.device
        self.trace = bool(trace) and self.device.type == "cpu"
        self.keys = policy_input_keys(policy)
        if self._own_rule is not None and "pointgoal" not in self.keys:
            self.keys = (*self.keys, "pointgoal")  # the policy's rule reads it
        self._spaces = {k: policy.observation_space.spaces[k] for k in self.keys}
        zeros = th.zeros(policy.lstm_hidden_state_shape, device=self.device)
        self._zero_state = (zeros, zeros.clone())
        self._start = th.ones((1,), device=self.device)
        self._continue = th.zeros((1,), device=self.device)
        self._traced: Any = None
        self.reset()

    def reset(self) -> None:
        """Start a new episode (the LSTM state is zeroed at the next :meth:`act`)."""
        self._states = self._zero_state
        self._first = True

    def _obs_tensors(self, obs: Mapping[str, Any]) -> list[th.Tensor]:
        try:
            return [
                th.as_tensor(np.asarray(obs[k]), device=self.device).reshape((1, *space.shape))
                for k, space in self._spaces.items()
            ]
        except KeyError as err:
            raise KeyError(f"the policy reads observation key {err.args[0]!r}, missing here") from None

    @staticmethod
    def _call(traced: Any, args: tuple[th.Tensor, ...]) -> tuple[th.Tensor, th.Tensor, th.Tensor]:
        """Run the traced step with oneDNN off (its batch-1 LSTM is slow), then restore it."""
        with onednn_off():
            return traced(*args)

    def _make_trace(self, args: tuple[th.Tensor, ...], eager_logits: th.Tensor, own_rule_forbids: bool) -> None:
        def agrees(out: tuple[th.Tensor, th.Tensor, th.Tensor]) -> bool:
            # get_distribution's logits are normalised (log-softmax), STOP masked by the policy's
            # own rule; the traced step's are neither: compare like with like
            logits = forbid_stop(out[0]) if own_rule_forbids else out[0]
            logits = logits - th.logsumexp(logits, dim=-1, keepdim=True)
            return th.allclose(logits, eager_logits, rtol=1e-4, atol=1e-5)

        traced = freeze_trace(_Step(self.policy, self.keys).eval(), args, "policy", "step", "acting eagerly",
                              agrees=agrees, call=self._call, stacklevel=3)
        if traced is None:
            self.trace = False
            return
        self._traced = traced

    def act(self, obs: Mapping[str, Any], deterministic: bool = False) -> int:
        """The action for observation ``obs`` (a dict of arrays of one env); advances the LSTM.

        Sampling draws from torch's global generator as ``policy.predict`` does.
        """
        starts = self._start if self._first else self._continue
        distance = None if self.stop_within is None else _goal_distance(obs)  # read once, if a rule reads it
        with th.no_grad():
            obs_t = self._obs_tensors(obs)
            if self.trace and self._traced is not None:
                logits, h, c = self._call(self._traced, (*obs_t, *self._states, starts))
                states = (h, c)
                dist = self.policy.action_dist.proba_distribution(action_logits=logits)
            else:
                args = (*obs_t, self._states[0], self._states[1], starts)
                dist, states = self.policy.get_distribution(dict(zip(self.keys, obs_t)), self._states, starts)
                if self.trace and self._traced is None:
                    own = self._own_rule is not None and distance > self._own_rule
                    self._make_trace(args, dist.distribution.logits, own)
            if distance is not None and distance > self.stop_within:
                dist = self.policy.action_dist.proba_distribution(action_logits=forbid_stop(dist.distribution.logits))
            action = dist.get_actions(deterministic=deterministic)
        self._states = states
        self._first = False
        return int(action.reshape(-1)[0])
