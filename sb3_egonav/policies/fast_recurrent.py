"""Faster recurrent PPO training, with the same losses and gradients as sb3-contrib's.

sb3-contrib's ``RecurrentActorCriticPolicy._process_sequence`` feeds the LSTM one time step at a
time in Python whenever any ``episode_starts`` flag is set, which in training is nearly always
(its rollout buffer cuts minibatch sequences at episode starts, so many sequences begin with a
start flag). :func:`fast_process_sequence` cuts the time axis only at the time steps where some
sequence starts an episode *after* ``t = 0``, zeroes the states of exactly those sequences there,
and runs the LSTM over each chunk in one call; on the buffer's minibatches that is a single call.

The rollout buffer also pads every sequence to the longest one, so a minibatch can carry several
times more (all-zero) observations than real ones. :class:`FastRecurrentPPO` passes the padding
mask to the policy, which runs the feature extractor on the real steps only (padded steps get
zero features; they come after the real steps of their sequence and are masked out of every loss,
so the losses and gradients are unchanged).

Select it with ``policy_kwargs=dict(fast_lstm=True)`` (the default of this package's policies)
and :class:`FastRecurrentPPO` in place of ``RecurrentPPO``.
"""

from __future__ import annotations

from typing import Any, ClassVar

import numpy as np
import torch as th
from gymnasium import spaces
from sb3_contrib import RecurrentPPO
from sb3_contrib.common.recurrent.policies import (
    RecurrentActorCriticCnnPolicy,
    RecurrentActorCriticPolicy,
    RecurrentMultiInputActorCriticPolicy,
)
from sb3_contrib.common.recurrent.type_aliases import RNNStates
from stable_baselines3.common.policies import BasePolicy
from stable_baselines3.common.utils import explained_variance
from torch import nn

from sb3_egonav.policies.traced import onednn_off

__all__ = [
    "fast_process_sequence",
    "FastLstmMixin",
    "FastMlpLstmPolicy",
    "FastCnnLstmPolicy",
    "FastMultiInputLstmPolicy",
    "FastRecurrentPPO",
]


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


class FastLstmMixin:
    """Mixin for a ``RecurrentActorCriticPolicy`` subclass: fast sequences and masked features.

    The class using it must set ``self.fast_lstm`` (bool). With ``fast_lstm=False`` everything
    runs sb3-contrib's stock code. ``evaluate_actions`` accepts an optional ``valid_mask``
    (``(batch,)`` bool, False on padding) and then runs the feature extractor on real steps only.
    Subclasses may override :meth:`_extra_training_terms` to attach auxiliary losses.
    """

    fast_lstm: bool = True

    def _process_sequence(  # type: ignore[override]
        self,
        features: th.Tensor,
        lstm_states: tuple[th.Tensor, th.Tensor],
        episode_starts: th.Tensor,
        lstm: nn.LSTM,
    ) -> tuple[th.Tensor, tuple[th.Tensor, th.Tensor]]:
        if self.fast_lstm:
            return fast_process_sequence(features, lstm_states, episode_starts, lstm)
        return RecurrentActorCriticPolicy._process_sequence(features, lstm_states, episode_starts, lstm)

    def _masked_features(
        self, obs: th.Tensor | dict[str, th.Tensor], valid_mask: th.Tensor | None
    ) -> th.Tensor | tuple[th.Tensor, th.Tensor]:
        """Features of ``obs``, computed on the ``valid_mask`` rows only (zeros elsewhere)."""
        if valid_mask is None or not self.fast_lstm:
            return self.extract_features(obs)  # type: ignore[attr-defined]
        valid_mask = valid_mask.reshape(-1).bool()
        n = valid_mask.shape[0]
        if bool(valid_mask.all()):
            return self.extract_features(obs)  # type: ignore[attr-defined]
        idx = th.nonzero(valid_mask).flatten()
        if isinstance(obs, dict):
            sub: th.Tensor | dict[str, th.Tensor] = {k: v[idx] for k, v in obs.items()}
        else:
            sub = obs[idx]
        feats = self.extract_features(sub)  # type: ignore[attr-defined]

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
            lstm_states: States at the start of each sequence.
            episode_starts: Episode-start flags.
            valid_mask: Optional bool mask of real (not padded) steps.

        Returns:
            ``(values, log_prob, entropy)``.
        """
        features = self._masked_features(obs, valid_mask)
        if self.share_features_extractor:  # type: ignore[attr-defined]
            pi_features = vf_features = features
        else:
            pi_features, vf_features = features  # type: ignore[misc]
        latent_lstm_pi, _ = self._process_sequence(
            pi_features, lstm_states.pi, episode_starts, self.lstm_actor  # type: ignore[attr-defined]
        )
        if self.lstm_critic is not None:  # type: ignore[attr-defined]
            latent_vf, _ = self._process_sequence(
                vf_features, lstm_states.vf, episode_starts, self.lstm_critic  # type: ignore[attr-defined]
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
    """``RecurrentPPO`` whose training passes the padding mask to the policy.

    Same algorithm, same losses and gradients as sb3-contrib's ``RecurrentPPO``; faster with a
    policy using :class:`FastLstmMixin` (the stock policy names map to such policies here, and
    this package's policies register their names on import of ``sb3_egonav.policies``). With a
    policy lacking the mixin it behaves exactly like ``RecurrentPPO``. It also logs
    ``train/aux_loss`` when the policy reports an auxiliary loss.
    """

    policy_aliases: ClassVar[dict[str, type[BasePolicy]]] = {
        "MlpLstmPolicy": FastMlpLstmPolicy,
        "CnnLstmPolicy": FastCnnLstmPolicy,
        "MultiInputLstmPolicy": FastMultiInputLstmPolicy,
    }

    #: Collect rollouts with oneDNN (``torch.backends.mkldnn``) off on the CPU: its LSTM steps a
    #: batch of a few envs slower than ATen's kernels (``benchmarks/train_throughput.py``
    #: compares the two). The setting is restored afterwards; the PPO updates keep it (oneDNN is
    #: faster on whole sequences there). Set to ``False`` on a model to collect with the
    #: process's own setting.
    rollouts_without_onednn: bool = True

    def collect_rollouts(self, *args: Any, **kwargs: Any) -> bool:
        """sb3-contrib's rollout collection, with oneDNN off on the CPU (see
        :attr:`rollouts_without_onednn`)."""
        if not getattr(self, "rollouts_without_onednn", True) or self.device.type != "cpu":
            return super().collect_rollouts(*args, **kwargs)
        with onednn_off():
            return super().collect_rollouts(*args, **kwargs)

    def train(self) -> None:
        """Update the policy from the rollout buffer (sb3-contrib's loop, with the mask passed)."""
        self.policy.set_training_mode(True)
        self._update_learning_rate(self.policy.optimizer)
        clip_range = self.clip_range(self._current_progress_remaining)  # type: ignore[operator]
        clip_range_vf = None
        if self.clip_range_vf is not None:
            clip_range_vf = self.clip_range_vf(self._current_progress_remaining)  # type: ignore[operator]
        takes_mask = isinstance(self.policy, FastLstmMixin)

        entropy_losses: list[float] = []
        pg_losses: list[float] = []
        value_losses: list[float] = []
        clip_fractions: list[float] = []
        aux_losses: list[float] = []
        approx_kl_divs: list[float] = []
        continue_training = True
        loss = th.zeros(())

        for epoch in range(self.n_epochs):
            approx_kl_divs = []
            for rollout_data in self.rollout_buffer.get(self.batch_size):
                actions = rollout_data.actions
                if isinstance(self.action_space, spaces.Discrete):
                    actions = rollout_data.actions.long().flatten()
                mask = rollout_data.mask > 1e-8
                extra = {"valid_mask": mask} if takes_mask else {}
                values, log_prob, entropy = self.policy.evaluate_actions(
                    rollout_data.observations,
                    actions,
                    rollout_data.lstm_states,
                    rollout_data.episode_starts,
                    **extra,
                )
                values = values.flatten()
                aux = getattr(self.policy, "last_aux_loss", None)
                if aux is not None:
                    aux_losses.append(float(aux))
                advantages = rollout_data.advantages
                if self.normalize_advantage:
                    advantages = (advantages - advantages[mask].mean()) / (
                        advantages[mask].std() + 1e-8
                    )
                ratio = th.exp(log_prob - rollout_data.old_log_prob)
                policy_loss_1 = advantages * ratio
                policy_loss_2 = advantages * th.clamp(ratio, 1 - clip_range, 1 + clip_range)
                policy_loss = -th.mean(th.min(policy_loss_1, policy_loss_2)[mask])
                pg_losses.append(policy_loss.item())
                clip_fractions.append(
                    th.mean((th.abs(ratio - 1) > clip_range).float()[mask]).item()
                )
                if clip_range_vf is None:
                    values_pred = values
                else:
                    values_pred = rollout_data.old_values + th.clamp(
                        values - rollout_data.old_values, -clip_range_vf, clip_range_vf
                    )
                value_loss = th.mean(((rollout_data.returns - values_pred) ** 2)[mask])
                value_losses.append(value_loss.item())
                if entropy is None:
                    entropy_loss = -th.mean(-log_prob[mask])
                else:
                    entropy_loss = -th.mean(entropy[mask])
                entropy_losses.append(entropy_loss.item())
                loss = policy_loss + self.ent_coef * entropy_loss + self.vf_coef * value_loss

                with th.no_grad():
                    log_ratio = log_prob - rollout_data.old_log_prob
                    approx_kl_div = th.mean(((th.exp(log_ratio) - 1) - log_ratio)[mask]).item()
                    approx_kl_divs.append(approx_kl_div)
                if self.target_kl is not None and approx_kl_div > 1.5 * self.target_kl:
                    continue_training = False
                    if self.verbose >= 1:
                        print(f"Early stopping at step {epoch} due to reaching max kl: {approx_kl_div:.2f}")
                    break

                self.policy.optimizer.zero_grad()
                loss.backward()
                th.nn.utils.clip_grad_norm_(self.policy.parameters(), self.max_grad_norm)
                self.policy.optimizer.step()

            self._n_updates += 1
            if not continue_training:
                break

        explained_var = explained_variance(
            self.rollout_buffer.values.flatten(), self.rollout_buffer.returns.flatten()
        )
        self.logger.record("train/entropy_loss", np.mean(entropy_losses))
        self.logger.record("train/policy_gradient_loss", np.mean(pg_losses))
        self.logger.record("train/value_loss", np.mean(value_losses))
        self.logger.record("train/approx_kl", np.mean(approx_kl_divs))
        self.logger.record("train/clip_fraction", np.mean(clip_fractions))
        self.logger.record("train/loss", loss.item())
        self.logger.record("train/explained_variance", explained_var)
        if aux_losses:
            self.logger.record("train/aux_loss", np.mean(aux_losses))
        self.logger.record("train/n_updates", self._n_updates, exclude="tensorboard")
        self.logger.record("train/clip_range", clip_range)
        if clip_range_vf is not None:
            self.logger.record("train/clip_range_vf", clip_range_vf)
