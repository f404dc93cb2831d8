"""Faster recurrent PPO training, with the same losses and gradients as sb3-contrib's.

sb3-contrib's ``RecurrentActorCriticPolicy._process_sequence`` feeds the LSTM one time step at a
time in Python whenever any ``episode_starts`` flag is set, which in training is nearly always
(its rollout buffer cuts minibatch sequences at episode starts, so many sequences begin with a
start flag). :func:`fast_process_sequence` cuts the time axis only at the time steps where some
sequence starts an episode *after* ``t = 0``, zeroes the states of exactly those sequences there,
and runs the LSTM over each chunk in one call; on the buffer's minibatches that is a single call.

The rollout buffer also pads every sequence to the longest one, so a minibatch can carry several
times more (all-zero) observations than real ones. :class:`FastRecurrentPPO` keeps sb3-contrib's
``train`` and only swaps in a rollout buffer (:class:`MaskedRecurrentRolloutBuffer`,
:class:`MaskedRecurrentDictRolloutBuffer`) whose minibatch states, :class:`PaddedRNNStates`, also
carry the padding mask. The policy reads it in ``evaluate_actions`` and runs the feature
extractor on the real steps only (padded steps get zero features; they come after the real steps
of their sequence and are masked out of every loss, so the losses and gradients are unchanged).

Select it with ``policy_kwargs=dict(fast_lstm=True)`` (the default of this package's policies)
and :class:`FastRecurrentPPO` in place of ``RecurrentPPO``.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any, ClassVar, TypeVar

import numpy as np
import torch as th
from sb3_contrib import RecurrentPPO
from sb3_contrib.common.recurrent.buffers import RecurrentDictRolloutBuffer, RecurrentRolloutBuffer
from sb3_contrib.common.recurrent.policies import (
    RecurrentActorCriticCnnPolicy,
    RecurrentActorCriticPolicy,
    RecurrentMultiInputActorCriticPolicy,
)
from sb3_contrib.common.recurrent.type_aliases import (
    RecurrentDictRolloutBufferSamples,
    RecurrentRolloutBufferSamples,
    RNNStates,
)
from stable_baselines3.common.policies import BasePolicy
from stable_baselines3.common.vec_env import VecEnv, VecNormalize
from torch import nn

from sb3_egonav.policies.pipelined import collect_pipelined, supports_group_steps
from sb3_egonav.policies.traced import onednn_off

__all__ = [
    "fast_process_sequence",
    "packed_process_sequence",
    "channels_last_images",
    "FastLstmMixin",
    "FastMlpLstmPolicy",
    "FastCnnLstmPolicy",
    "FastMultiInputLstmPolicy",
    "FastRecurrentPPO",
    "PaddedRNNStates",
    "MaskedRecurrentRolloutBuffer",
    "MaskedRecurrentDictRolloutBuffer",
]


class PaddedRNNStates(RNNStates):
    """``RNNStates`` of a padded training minibatch that also carry its padding mask.

    To sb3-contrib it is a plain ``RNNStates`` (the two fields ``pi`` and ``vf``); the extra
    attribute ``valid_mask`` (``(batch,)`` bool, False on padded steps) is what
    :meth:`FastLstmMixin.evaluate_actions` reads when no mask is passed to it.
    """

    #: ``(batch,)`` bool mask of the real (not padded) steps, or None when unknown.
    valid_mask: th.Tensor | None = None

    def __new__(
        cls, pi: tuple[th.Tensor, ...], vf: tuple[th.Tensor, ...], valid_mask: th.Tensor | None = None
    ) -> PaddedRNNStates:
        states = super().__new__(cls, pi, vf)
        states.valid_mask = valid_mask
        return states


_Samples = TypeVar("_Samples", RecurrentRolloutBufferSamples, RecurrentDictRolloutBufferSamples)


def _with_padding_mask(samples: _Samples) -> _Samples:
    """The same samples, their ``lstm_states`` a :class:`PaddedRNNStates` holding the mask."""
    states = samples.lstm_states
    # the threshold sb3-contrib's RecurrentPPO.train applies to the buffer's float mask
    mask = samples.mask > 1e-8
    return samples._replace(lstm_states=PaddedRNNStates(states.pi, states.vf, mask))


class MaskedRecurrentRolloutBuffer(RecurrentRolloutBuffer):
    """sb3-contrib's ``RecurrentRolloutBuffer`` whose minibatch states carry the padding mask
    (:class:`PaddedRNNStates`); the samples are otherwise unchanged."""

    def _get_samples(  # type: ignore[override]
        self, batch_inds: np.ndarray, env_change: np.ndarray, env: VecNormalize | None = None
    ) -> RecurrentRolloutBufferSamples:
        return _with_padding_mask(super()._get_samples(batch_inds, env_change, env))


class MaskedRecurrentDictRolloutBuffer(RecurrentDictRolloutBuffer):
    """sb3-contrib's ``RecurrentDictRolloutBuffer`` whose minibatch states carry the padding
    mask (:class:`PaddedRNNStates`); the samples are otherwise unchanged."""

    def _get_samples(  # type: ignore[override]
        self, batch_inds: np.ndarray, env_change: np.ndarray, env: VecNormalize | None = None
    ) -> RecurrentDictRolloutBufferSamples:
        return _with_padding_mask(super()._get_samples(batch_inds, env_change, env))


def fast_process_sequence(
    features: th.Tensor,
    lstm_states: tuple[th.Tensor, th.Tensor],
    episode_starts: th.Tensor,
    lstm: nn.LSTM,
) -> tuple[th.Tensor, tuple[th.Tensor, th.Tensor]]:
    """Drop-in for ``RecurrentActorCriticPolicy._process_sequence``, one LSTM call per chunk.

    Args:
        features: ``(n_seq * T, features_dim)`` features, sequence-major (as sb3-contrib lays
            them out).
        lstm_states: ``(h, c)``, each ``(n_layers, n_seq, hidden)``, the states before ``t = 0``.
        episode_starts: ``(n_seq * T,)`` flags; where set the states are reset to zero before
            the step.
        lstm: The LSTM module.

    Returns:
        The LSTM output ``(n_seq * T, hidden)`` and the final ``(h, c)``.
    """
    n_seq = lstm_states[0].shape[1]
    x = features.reshape((n_seq, -1, lstm.input_size)).swapaxes(0, 1)
    starts = episode_starts.reshape((n_seq, -1)).swapaxes(0, 1)
    n_steps = x.shape[0]
    bounds = [0]
    if n_steps > 1:
        later = starts[1:] != 0
        if bool(later.any()):
            bounds += (th.nonzero(later.any(dim=1)).flatten() + 1).tolist()
    bounds.append(n_steps)
    h, c = lstm_states
    outputs = []
    for begin, end in zip(bounds[:-1], bounds[1:]):
        keep = (1.0 - starts[begin]).view(1, n_seq, 1)
        out, (h, c) = lstm(x[begin:end], (keep * h, keep * c))
        outputs.append(out)
    out = outputs[0] if len(outputs) == 1 else th.cat(outputs)
    return th.flatten(out.transpose(0, 1), start_dim=0, end_dim=1), (h, c)


def packed_process_sequence(
    features: th.Tensor,
    lstm_states: tuple[th.Tensor, th.Tensor],
    episode_starts: th.Tensor,
    lstm: nn.LSTM,
    valid_mask: th.Tensor,
) -> tuple[th.Tensor, tuple[th.Tensor, th.Tensor]] | None:
    """The LSTM over a padded minibatch's real steps only, as one packed call.

    sb3-contrib's rollout buffer cuts sequences at episode starts and pads each to the longest
    one, so the LSTM would run over several times more steps than there are samples (4-6x on
    early-training minibatches, whose episodes are short). When every sequence's real steps
    come first and no real step after ``t = 0`` starts an episode (the buffer's layout), the
    sequences are packed (:func:`torch.nn.utils.rnn.pack_padded_sequence`) and the LSTM computes
    exactly the real steps. Real steps get the same outputs as :func:`fast_process_sequence`
    (padded steps get zeros; every loss masks them out).

    Args:
        features: ``(n_seq * T, features_dim)`` features, sequence-major.
        lstm_states: ``(h, c)``, each ``(n_layers, n_seq, hidden)``, the states before ``t = 0``.
        episode_starts: ``(n_seq * T,)`` episode-start flags.
        lstm: The LSTM module.
        valid_mask: ``(n_seq * T,)`` bool, False on padded steps.

    Returns:
        The output ``(n_seq * T, hidden)`` and the final ``(h, c)`` of each sequence, or None
        when the layout is not the buffer's (the caller then runs the unpacked path).
    """
    n_seq = lstm_states[0].shape[1]
    valid = valid_mask.reshape((n_seq, -1))
    n_steps = valid.shape[1]
    lengths = valid.sum(dim=1)
    prefix = th.arange(n_steps, device=valid.device).unsqueeze(0) < lengths.unsqueeze(1)
    starts = episode_starts.reshape((n_seq, -1))
    if bool((lengths == 0).any()) or not bool(th.equal(prefix, valid)) or bool((starts[:, 1:].bool() & valid[:, 1:]).any()):
        return None
    keep = (1.0 - starts[:, 0]).view(1, n_seq, 1)
    h, c = lstm_states
    x = features.reshape((n_seq, n_steps, lstm.input_size))
    packed = nn.utils.rnn.pack_padded_sequence(x, lengths.cpu(), batch_first=True, enforce_sorted=False)
    out, (h, c) = lstm(packed, (keep * h, keep * c))
    padded, _ = nn.utils.rnn.pad_packed_sequence(out, batch_first=True, total_length=n_steps)
    return th.flatten(padded, start_dim=0, end_dim=1), (h, c)


def channels_last_images(obs: th.Tensor | dict[str, th.Tensor]) -> th.Tensor | dict[str, th.Tensor]:
    """``obs`` with its CPU image batches (4-D tensors) in channels-last memory layout.

    The convolutions then run oneDNN's channels-last kernels, forward and backward, whose
    backward is many times faster on the CPU for these shapes (the paper CNN's first layer, one
    depth channel, 8x8 stride 4: about 15x in ``benchmarks/train_throughput.py``'s shapes). The
    values are the same; only float rounding differs.
    """

    def convert(t: th.Tensor) -> th.Tensor:
        if t.dim() == 4 and t.device.type == "cpu":
            return t.to(memory_format=th.channels_last)  # restrides even one channel (contiguous() would not)
        return t

    if isinstance(obs, dict):
        return {k: convert(v) for k, v in obs.items()}
    return convert(obs)


class FastLstmMixin:
    """Mixin for a ``RecurrentActorCriticPolicy`` subclass: fast sequences and masked features.

    The class using it must set ``self.fast_lstm`` (bool). With ``fast_lstm=False`` everything
    runs sb3-contrib's stock code. ``evaluate_actions`` takes the padding mask (``(batch,)``
    bool, False on padding) as ``valid_mask`` or from :class:`PaddedRNNStates` and then runs the
    feature extractor on real steps only. Subclasses may override :meth:`_extra_training_terms`
    to attach auxiliary losses; one that sets ``last_aux_loss`` has it logged as
    ``train/aux_loss`` by :class:`FastRecurrentPPO`.
    """

    fast_lstm: bool = True
    #: Set by :meth:`FastRecurrentPPO.train` for its duration: ``evaluate_actions`` appends the
    #: policy's ``last_aux_loss`` (when it has one) here after every call.
    _aux_loss_log: list[float] | None = None

    #: Set by :meth:`FastRecurrentPPO.collect_rollouts` for its duration: the LSTM runs with
    #: oneDNN off (ATen's kernels are faster for a batch of a few envs), the convolutions keep it.
    _lstm_without_onednn: bool = False

    def _process_sequence(  # type: ignore[override]
        self,
        features: th.Tensor,
        lstm_states: tuple[th.Tensor, th.Tensor],
        episode_starts: th.Tensor,
        lstm: nn.LSTM,
    ) -> tuple[th.Tensor, tuple[th.Tensor, th.Tensor]]:
        if self._lstm_without_onednn:
            with onednn_off():
                return self._sequence(features, lstm_states, episode_starts, lstm)
        return self._sequence(features, lstm_states, episode_starts, lstm)

    def _sequence(
        self,
        features: th.Tensor,
        lstm_states: tuple[th.Tensor, th.Tensor],
        episode_starts: th.Tensor,
        lstm: nn.LSTM,
    ) -> tuple[th.Tensor, tuple[th.Tensor, th.Tensor]]:
        if self.fast_lstm:
            return fast_process_sequence(features, lstm_states, episode_starts, lstm)
        return RecurrentActorCriticPolicy._process_sequence(features, lstm_states, episode_starts, lstm)

    def _training_sequence(
        self,
        features: th.Tensor,
        lstm_states: tuple[th.Tensor, th.Tensor],
        episode_starts: th.Tensor,
        lstm: nn.LSTM,
        valid_mask: th.Tensor | None,
    ) -> th.Tensor:
        """The LSTM output of a training minibatch: packed on its real steps when the mask
        allows (:func:`packed_process_sequence`), else :meth:`_process_sequence`."""
        if self.fast_lstm and valid_mask is not None:
            packed = packed_process_sequence(features, lstm_states, episode_starts, lstm, valid_mask.reshape(-1).bool())
            if packed is not None:
                return packed[0]
        return self._process_sequence(features, lstm_states, episode_starts, lstm)[0]

    def _masked_features(
        self, obs: th.Tensor | dict[str, th.Tensor], valid_mask: th.Tensor | None
    ) -> th.Tensor | tuple[th.Tensor, th.Tensor]:
        """Features of ``obs``, computed on the ``valid_mask`` rows only (zeros elsewhere), the
        images in channels-last layout on the CPU (:func:`channels_last_images`)."""
        if valid_mask is None or not self.fast_lstm:
            return self.extract_features(obs)  # type: ignore[attr-defined]
        valid_mask = valid_mask.reshape(-1).bool()
        n = valid_mask.shape[0]
        if bool(valid_mask.all()):
            return self.extract_features(channels_last_images(obs))  # type: ignore[attr-defined]
        idx = th.nonzero(valid_mask).flatten()
        if isinstance(obs, dict):
            sub: th.Tensor | dict[str, th.Tensor] = {k: v[idx] for k, v in obs.items()}
        else:
            sub = obs[idx]
        feats = self.extract_features(channels_last_images(sub))  # type: ignore[attr-defined]

        def scatter(f: th.Tensor) -> th.Tensor:
            return f.new_zeros((n, f.shape[1])).index_copy(0, idx, f)

        if isinstance(feats, tuple):
            return scatter(feats[0]), scatter(feats[1])
        return scatter(feats)

    def _extra_training_terms(
        self,
        obs: th.Tensor | dict[str, th.Tensor],
        latent_lstm_pi: th.Tensor,
        values: th.Tensor,
        valid_mask: th.Tensor | None,
    ) -> th.Tensor:
        """Hook: return ``values``, possibly carrying extra loss gradients (default: unchanged)."""
        return values

    def evaluate_actions(  # type: ignore[override]
        self,
        obs: th.Tensor | dict[str, th.Tensor],
        actions: th.Tensor,
        lstm_states: RNNStates,
        episode_starts: th.Tensor,
        valid_mask: th.Tensor | None = None,
    ) -> tuple[th.Tensor, th.Tensor, th.Tensor | None]:
        """Values, log-probabilities and entropies of ``actions`` (as sb3-contrib's).

        Args:
            obs: Padded minibatch observations.
            actions: Actions taken.
            lstm_states: States at the start of each sequence (a :class:`PaddedRNNStates`
                supplies the mask when ``valid_mask`` is None).
            episode_starts: Episode-start flags.
            valid_mask: Optional bool mask of real (not padded) steps.

        Returns:
            ``(values, log_prob, entropy)``.
        """
        if valid_mask is None:
            valid_mask = getattr(lstm_states, "valid_mask", None)
        features = self._masked_features(obs, valid_mask)
        if self.share_features_extractor:  # type: ignore[attr-defined]
            pi_features = vf_features = features
        else:
            pi_features, vf_features = features  # type: ignore[misc]
        latent_lstm_pi = self._training_sequence(
            pi_features, lstm_states.pi, episode_starts, self.lstm_actor, valid_mask  # type: ignore[attr-defined]
        )
        if self.lstm_critic is not None:  # type: ignore[attr-defined]
            latent_vf = self._training_sequence(
                vf_features, lstm_states.vf, episode_starts, self.lstm_critic, valid_mask  # type: ignore[attr-defined]
            )
        elif self.shared_lstm:  # type: ignore[attr-defined]
            latent_vf = latent_lstm_pi.detach()
        else:
            latent_vf = self.critic(vf_features)  # type: ignore[attr-defined]
        latent_pi = self.mlp_extractor.forward_actor(latent_lstm_pi)  # type: ignore[attr-defined]
        latent_vf = self.mlp_extractor.forward_critic(latent_vf)  # type: ignore[attr-defined]
        distribution = self._get_action_dist_from_latent(latent_pi)  # type: ignore[attr-defined]
        log_prob = distribution.log_prob(actions)
        values = self.value_net(latent_vf)  # type: ignore[attr-defined]
        values = self._extra_training_terms(obs, latent_lstm_pi, values, valid_mask)
        if self._aux_loss_log is not None:
            aux = getattr(self, "last_aux_loss", None)
            if aux is not None:
                self._aux_loss_log.append(float(aux))
        return values, log_prob, distribution.entropy()


class FastMlpLstmPolicy(FastLstmMixin, RecurrentActorCriticPolicy):
    """sb3-contrib's ``MlpLstmPolicy`` with the fast sequence path (``fast_lstm``, default True)."""

    def __init__(self, *args: Any, fast_lstm: bool = True, **kwargs: Any) -> None:
        self.fast_lstm = fast_lstm
        super().__init__(*args, **kwargs)

    def _get_constructor_parameters(self) -> dict[str, Any]:
        return {**super()._get_constructor_parameters(), "fast_lstm": self.fast_lstm}


class FastCnnLstmPolicy(FastLstmMixin, RecurrentActorCriticCnnPolicy):
    """sb3-contrib's ``CnnLstmPolicy`` with the fast sequence path (``fast_lstm``, default True)."""

    def __init__(self, *args: Any, fast_lstm: bool = True, **kwargs: Any) -> None:
        self.fast_lstm = fast_lstm
        super().__init__(*args, **kwargs)

    def _get_constructor_parameters(self) -> dict[str, Any]:
        return {**super()._get_constructor_parameters(), "fast_lstm": self.fast_lstm}


class FastMultiInputLstmPolicy(FastLstmMixin, RecurrentMultiInputActorCriticPolicy):
    """sb3-contrib's ``MultiInputLstmPolicy`` with the fast path (``fast_lstm``, default True)."""

    def __init__(self, *args: Any, fast_lstm: bool = True, **kwargs: Any) -> None:
        self.fast_lstm = fast_lstm
        super().__init__(*args, **kwargs)

    def _get_constructor_parameters(self) -> dict[str, Any]:
        return {**super()._get_constructor_parameters(), "fast_lstm": self.fast_lstm}


class FastRecurrentPPO(RecurrentPPO):
    """``RecurrentPPO`` whose rollout buffer hands the padding mask to the policy.

    Same algorithm, same losses and gradients as sb3-contrib's ``RecurrentPPO``, whose ``train``
    it runs unchanged; faster with a policy using :class:`FastLstmMixin` (the stock policy names
    map to such policies here, and this package's policies register their names on import of
    ``sb3_egonav.policies``). The only changes are hooks: the rollout buffer
    (:class:`MaskedRecurrentRolloutBuffer` or :class:`MaskedRecurrentDictRolloutBuffer`, set in
    :meth:`_setup_model`), the policy's ``evaluate_actions``, and ``train/aux_loss`` logged
    after ``train`` when the policy reports an auxiliary loss. With a policy lacking the mixin
    it trains exactly like ``RecurrentPPO``.
    """

    policy_aliases: ClassVar[dict[str, type[BasePolicy]]] = {
        "MlpLstmPolicy": FastMlpLstmPolicy,
        "CnnLstmPolicy": FastCnnLstmPolicy,
        "MultiInputLstmPolicy": FastMultiInputLstmPolicy,
    }

    #: Collect rollouts with the LSTM on ATen's kernels (oneDNN, ``torch.backends.mkldnn``, off
    #: for the LSTM only) on the CPU: oneDNN's LSTM steps a batch of a few envs slower, while its
    #: convolutions are 2-3x faster than ATen's at these batch sizes, so they keep it. The PPO
    #: updates run as the process is set. With a policy lacking :class:`FastLstmMixin` oneDNN is
    #: off for the whole rollout. Set to ``False`` on a model to collect with the process's own
    #: setting.
    rollouts_without_onednn: bool = True

    def __init__(self, *args: Any, update_threads: int | None = None, pipelined_rollouts: bool = True,
                 **kwargs: Any) -> None:
        """sb3-contrib's ``RecurrentPPO`` arguments, and:

        Args:
            update_threads: torch threads for the PPO updates (``train``) on the CPU, restored
                afterwards (None: the process's setting). The vector env's workers wait while
                the update runs, so the update may use every core while rollouts act on one.
            pipelined_rollouts: with a vector env that steps its envs in groups (a
                :class:`~sb3_egonav.envs.batched.BatchedVecEnv` of 2+ workers), act for one group
                while the others step (:func:`~sb3_egonav.policies.pipelined.collect_pipelined`:
                the same transitions as the stock collection). Ignored for other envs and with
                gSDE.
        """
        if update_threads is not None and int(update_threads) < 1:
            raise ValueError(f"update_threads must be >= 1 or None, got {update_threads}")
        self.update_threads = None if update_threads is None else int(update_threads)
        if not isinstance(pipelined_rollouts, bool):
            raise ValueError(f"pipelined_rollouts must be True or False, got {pipelined_rollouts!r}")
        self.pipelined_rollouts = pipelined_rollouts
        super().__init__(*args, **kwargs)

    def _collector(self, env: VecEnv) -> Callable[..., bool]:
        """The rollout collection for ``env``: pipelined over its step groups when it has them."""
        if getattr(self, "pipelined_rollouts", False) and not self.use_sde and supports_group_steps(env):
            return lambda *args, **kwargs: collect_pipelined(self, *args, **kwargs)
        return super().collect_rollouts

    def collect_rollouts(self, env: VecEnv, *args: Any, **kwargs: Any) -> bool:
        """sb3-contrib's rollout collection (pipelined over the env's step groups, see
        ``pipelined_rollouts``), the LSTM with oneDNN off on the CPU (see
        :attr:`rollouts_without_onednn`)."""
        collect = self._collector(env)
        if not getattr(self, "rollouts_without_onednn", True) or self.device.type != "cpu":
            return collect(env, *args, **kwargs)
        policy = self.policy
        if not isinstance(policy, FastLstmMixin):
            with onednn_off():
                return collect(env, *args, **kwargs)
        policy._lstm_without_onednn = True
        try:
            return collect(env, *args, **kwargs)
        finally:
            policy._lstm_without_onednn = False

    def _setup_model(self) -> None:
        """sb3-contrib's setup, then its rollout buffer replaced by the mask-carrying subclass."""
        super()._setup_model()
        buf = self.rollout_buffer
        cls: type[RecurrentRolloutBuffer | RecurrentDictRolloutBuffer] = (
            MaskedRecurrentDictRolloutBuffer
            if isinstance(buf, RecurrentDictRolloutBuffer)
            else MaskedRecurrentRolloutBuffer
        )
        args = (buf.buffer_size, buf.observation_space, buf.action_space, buf.hidden_state_shape, buf.device)
        kwargs = dict(gamma=buf.gamma, gae_lambda=buf.gae_lambda, n_envs=buf.n_envs)
        del buf
        self.rollout_buffer = None  # type: ignore[assignment]  # free it before allocating the new one
        self.rollout_buffer = cls(*args, **kwargs)  # type: ignore[arg-type]

    def train(self) -> None:
        """sb3-contrib's ``RecurrentPPO.train`` (on ``update_threads`` threads, if set), then
        ``train/aux_loss`` logged: the mean over the minibatches of the policy's ``last_aux_loss``,
        when it reports one."""
        policy = self.policy
        aux_losses: list[float] = []
        if isinstance(policy, FastLstmMixin):
            policy._aux_loss_log = aux_losses
        threads = getattr(self, "update_threads", None) if self.device.type == "cpu" else None
        previous = th.get_num_threads()
        if threads is not None:
            th.set_num_threads(threads)
        try:
            super().train()
        finally:
            th.set_num_threads(previous)
            if isinstance(policy, FastLstmMixin):
                policy._aux_loss_log = None
        if aux_losses:
            self.logger.record("train/aux_loss", np.mean(aux_losses))
