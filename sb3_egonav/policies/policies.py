"""Recurrent actor-critic policies for PointNav, usable by name from code and zoo yaml files.

* :class:`EgoNavLstmPolicy`: :class:`~sb3_egonav.policies.extractors.EgoNavExtractor` (paper's
  agent CNN on depth, goal encoding, previous-action embedding) -> LSTM -> linear actor and critic
  heads; the fast sequence path (``fast_lstm=True``) by default; float depth is never divided by
  255 (``normalize_images=False``; uint8 RGB is scaled inside the extractor).
* :class:`EgoNavResNetLstmPolicy`: the same with the small ResNet depth encoder.

Both take ``aux_coef`` (> 0 enables the auxiliary head of the aux-loss baselines): a small MLP on
the actor LSTM output, trained during PPO updates to regress the ``privileged`` observation key
written by :class:`sb3_egonav.wrappers.privileged.PrivilegedTargets`. The extractor never reads
that key, so it cannot leak into acting. The auxiliary loss is attached to the graph of the value
predictions returned by ``evaluate_actions`` (its gradient is exactly that of adding
``aux_coef * aux_loss`` to the PPO loss), so it trains under stock ``RecurrentPPO`` (e.g. from
the zoo) as well as under :class:`~sb3_egonav.policies.aux_ppo.AuxLossRecurrentPPO`.

In a zoo yaml: ``policy: sb3_egonav.policies.EgoNavLstmPolicy``. From code, ``RecurrentPPO`` and
``FastRecurrentPPO`` also accept the names ``"EgoNavLstmPolicy"`` and ``"EgoNavResNetLstmPolicy"``
once this module is imported.
"""

from __future__ import annotations

from collections.abc import Iterator
from contextlib import contextmanager
from typing import Any

import numpy as np
import torch as th
from gymnasium import spaces
from sb3_contrib import RecurrentPPO
from sb3_contrib.common.recurrent.policies import RecurrentActorCriticPolicy
from stable_baselines3.common.torch_layers import BaseFeaturesExtractor
from stable_baselines3.common.type_aliases import Schedule
from torch import nn

from sb3_egonav.actions import check_stop_within
from sb3_egonav.policies.extractors import EgoNavExtractor
from sb3_egonav.policies.fast_recurrent import FastLstmMixin, FastRecurrentPPO
from sb3_egonav.policies.traced import forbid_stop
from sb3_egonav.wrappers.privileged import PRIVILEGED_KEY

__all__ = [
    "EgoNavLstmPolicy",
    "EgoNavResNetLstmPolicy",
    "PRIVILEGED_KEY",
    "AUX_LOSSES",
    "register_policy_aliases",
]

#: Valid ``aux_loss`` names.
AUX_LOSSES = ("smooth_l1", "mse")


class _AttachLoss(th.autograd.Function):
    """Identity on ``carrier`` whose backward also sends gradient 1 into ``loss``."""

    @staticmethod
    def forward(ctx: Any, carrier: th.Tensor, loss: th.Tensor) -> th.Tensor:  # noqa: D102
        return carrier.clone()

    @staticmethod
    def backward(ctx: Any, grad: th.Tensor) -> tuple[th.Tensor, th.Tensor]:  # noqa: D102
        return grad, grad.new_ones(())


def attach_loss(carrier: th.Tensor, loss: th.Tensor) -> th.Tensor:
    """Return ``carrier`` unchanged; any backward pass through it also backpropagates ``loss``.

    Args:
        carrier: A tensor every training loss depends on (here the value predictions).
        loss: A scalar loss.

    Returns:
        A copy of ``carrier``.
    """
    return _AttachLoss.apply(carrier, loss)


class EgoNavLstmPolicy(FastLstmMixin, RecurrentActorCriticPolicy):
    """PointNav recurrent actor-critic policy (see the module docstring).

    Args:
        observation_space: The env's ``Dict`` observation space.
        action_space: The env's action space.
        lr_schedule: Learning-rate schedule.
        net_arch: MLP layers between the LSTM and the heads (default none: linear heads, as
            habitat-baselines).
        features_extractor_class: Features extractor (default :class:`EgoNavExtractor`).
        features_extractor_kwargs: Its keyword arguments (``cnn``, ``cnn_features_dim``, ...).
        normalize_images: SB3's division of uint8 images by 255 (default False; the extractor
            scales RGB itself, and float depth is never divided).
        lstm_hidden_size: LSTM width (the paper: 512).
        n_lstm_layers: LSTM depth (the paper: 2).
        fast_lstm: Use the fast sequence path (same results as sb3-contrib's loop).
        aux_coef: Weight of the auxiliary loss; > 0 builds the auxiliary head (needs the
            ``privileged`` observation key).
        aux_loss: ``"smooth_l1"`` (default) or ``"mse"``.
        aux_hidden: Hidden width of the auxiliary head.
        stop_within: The stopping rule (:func:`~sb3_egonav.actions.check_stop_within`) as part of
            the action distribution, in training and acting alike: STOP has probability 0 while
            the observed goal distance (``pointgoal[0]``) is above this many metres. ``None``:
            no rule (the distribution of stock ``RecurrentActorCriticPolicy``).
        **kwargs: Any other ``RecurrentActorCriticPolicy`` argument.

    Raises:
        ValueError: On an unknown ``aux_loss`` or ``aux_coef > 0`` without a privileged key.
    """

    def __init__(
        self,
        observation_space: spaces.Space,
        action_space: spaces.Space,
        lr_schedule: Schedule,
        net_arch: list[int] | dict[str, list[int]] | None = None,
        features_extractor_class: type[BaseFeaturesExtractor] = EgoNavExtractor,
        features_extractor_kwargs: dict[str, Any] | None = None,
        normalize_images: bool = False,
        lstm_hidden_size: int = 256,
        n_lstm_layers: int = 1,
        fast_lstm: bool = True,
        aux_coef: float = 0.0,
        aux_loss: str = "smooth_l1",
        aux_hidden: int = 128,
        stop_within: float | None = None,
        **kwargs: Any,
    ) -> None:
        self.stop_within = check_stop_within(stop_within)
        if self.stop_within is not None and "pointgoal" not in getattr(observation_space, "spaces", {}):
            raise ValueError("stop_within reads the 'pointgoal' observation key, which this observation space lacks")
        #: While an action distribution is built: which rows may not STOP (the rule), else None.
        self._stop_far: th.Tensor | None = None
        if aux_loss not in AUX_LOSSES:
            raise ValueError(f"unknown aux_loss {aux_loss!r}; valid choices: {', '.join(AUX_LOSSES)}")
        if aux_coef < 0:
            raise ValueError(f"aux_coef must be >= 0, got {aux_coef}")
        aux_dim = 0
        if aux_coef > 0:
            priv = getattr(observation_space, "spaces", {}).get(PRIVILEGED_KEY)
            if not isinstance(priv, spaces.Box) or len(priv.shape) != 1 or priv.shape[0] < 2:
                raise ValueError(
                    f"aux_coef > 0 needs a {PRIVILEGED_KEY!r} Box observation key of shape (D + 1,); "
                    "wrap the env with sb3_egonav.wrappers.privileged.PrivilegedTargets"
                )
            aux_dim = int(priv.shape[0]) - 1
        self.fast_lstm = fast_lstm
        self.aux_coef = float(aux_coef)
        self.aux_loss = aux_loss
        self.aux_hidden = int(aux_hidden)
        self.aux_dim = aux_dim
        #: Detached auxiliary loss of the last ``evaluate_actions`` call in training mode.
        self.last_aux_loss: th.Tensor | None = None
        fe_kwargs = dict(features_extractor_kwargs or {})
        if issubclass(features_extractor_class, EgoNavExtractor):
            fe_kwargs.setdefault("scale_uint8", not normalize_images)
        super().__init__(
            observation_space,
            action_space,
            lr_schedule,
            net_arch=[] if net_arch is None else net_arch,
            features_extractor_class=features_extractor_class,
            features_extractor_kwargs=fe_kwargs,
            normalize_images=normalize_images,
            lstm_hidden_size=lstm_hidden_size,
            n_lstm_layers=n_lstm_layers,
            **kwargs,
        )
        if aux_dim:
            self.aux_head = nn.Sequential(
                nn.Linear(lstm_hidden_size, self.aux_hidden), nn.ReLU(), nn.Linear(self.aux_hidden, aux_dim)
            ).to(self.device)
            # Rebuild the optimizer so it also holds the head's parameters.
            self.optimizer = self.optimizer_class(
                self.parameters(), lr=lr_schedule(1), **self.optimizer_kwargs
            )

    def _get_constructor_parameters(self) -> dict[str, Any]:
        data = super()._get_constructor_parameters()
        data.update(
            fast_lstm=self.fast_lstm,
            aux_coef=self.aux_coef,
            aux_loss=self.aux_loss,
            aux_hidden=self.aux_hidden,
            lstm_hidden_size=self.lstm_output_dim,
            n_lstm_layers=self.lstm_actor.num_layers,
            shared_lstm=self.shared_lstm,
            enable_critic_lstm=self.enable_critic_lstm,
            lstm_kwargs=self.lstm_kwargs,
            stop_within=self.stop_within,
        )
        return data

    @contextmanager
    def _stopping_rule(self, obs: Any) -> Iterator[None]:
        """Apply the stopping rule to the distributions built in the block, from ``obs``."""
        if self.stop_within is None:
            yield
            return
        self._stop_far = obs["pointgoal"][..., 0].reshape(-1) > self.stop_within
        try:
            yield
        finally:
            self._stop_far = None

    def _get_action_dist_from_latent(self, latent_pi: th.Tensor) -> Any:
        """SB3's distribution, STOP masked out where the stopping rule forbids it."""
        dist = super()._get_action_dist_from_latent(latent_pi)
        if self._stop_far is None:
            return dist
        return self.action_dist.proba_distribution(action_logits=forbid_stop(dist.distribution.logits, self._stop_far))

    def forward(self, obs: Any, lstm_states: Any, episode_starts: th.Tensor, deterministic: bool = False) -> Any:
        """sb3-contrib's ``forward`` (the rollout's actions) under the stopping rule."""
        with self._stopping_rule(obs):
            return super().forward(obs, lstm_states, episode_starts, deterministic)

    def get_distribution(self, obs: Any, lstm_states: Any, episode_starts: th.Tensor) -> Any:
        """sb3-contrib's ``get_distribution`` (``predict``) under the stopping rule."""
        with self._stopping_rule(obs):
            return super().get_distribution(obs, lstm_states, episode_starts)

    def evaluate_actions(self, obs: Any, actions: th.Tensor, lstm_states: Any, episode_starts: th.Tensor,
                         valid_mask: th.Tensor | None = None) -> Any:
        """The fast path's ``evaluate_actions`` (the PPO update) under the stopping rule."""
        with self._stopping_rule(obs):
            return super().evaluate_actions(obs, actions, lstm_states, episode_starts, valid_mask)

    def obs_to_tensor(
        self, observation: np.ndarray | dict[str, np.ndarray]
    ) -> tuple[th.Tensor | dict[str, th.Tensor], bool]:
        """SB3's conversion; a missing ``privileged`` key is filled with zeros.

        The features never read that key, so a policy trained with privileged targets can act in
        an env that has none (evaluation, ``rl_zoo3.enjoy``).
        """
        space = self.observation_space
        if (
            isinstance(observation, dict)
            and isinstance(space, spaces.Dict)
            and PRIVILEGED_KEY in space.spaces
            and PRIVILEGED_KEY not in observation
            and "depth" in observation
        ):
            depth = np.asarray(observation["depth"])
            lead = depth.shape[: depth.ndim - len(space["depth"].shape)]
            observation = {
                **observation,
                PRIVILEGED_KEY: np.zeros((*lead, *space[PRIVILEGED_KEY].shape), dtype=np.float32),
            }
        return super().obs_to_tensor(observation)

    def aux_prediction(self, latent_lstm_pi: th.Tensor) -> th.Tensor:
        """The auxiliary head's prediction from actor LSTM outputs ``(B, hidden)``.

        Raises:
            RuntimeError: If the policy was built without an auxiliary head.
        """
        if not self.aux_dim:
            raise RuntimeError("this policy has no auxiliary head (aux_coef is 0)")
        return self.aux_head(latent_lstm_pi)

    def compute_aux_loss(
        self,
        obs: dict[str, th.Tensor],
        latent_lstm_pi: th.Tensor,
        valid_mask: th.Tensor | None = None,
    ) -> th.Tensor:
        """Mean auxiliary loss over real steps (``valid_mask`` and the target's validity flag).

        Args:
            obs: Minibatch observations holding the privileged key.
            latent_lstm_pi: Actor LSTM outputs for those observations.
            valid_mask: Optional bool mask of real steps.

        Returns:
            A scalar tensor (0 when no step is valid).
        """
        priv = obs[PRIVILEGED_KEY].float().reshape(latent_lstm_pi.shape[0], -1)
        target, weight = priv[:, :-1], priv[:, -1]
        if valid_mask is not None:
            weight = weight * valid_mask.reshape(-1).float()
        pred = self.aux_prediction(latent_lstm_pi)
        if self.aux_loss == "mse":
            per_step = nn.functional.mse_loss(pred, target, reduction="none").mean(dim=1)
        else:
            per_step = nn.functional.smooth_l1_loss(pred, target, reduction="none").mean(dim=1)
        return (per_step * weight).sum() / weight.sum().clamp_min(1.0)

    def _extra_training_terms(
        self,
        obs: th.Tensor | dict[str, th.Tensor],
        latent_lstm_pi: th.Tensor,
        values: th.Tensor,
        valid_mask: th.Tensor | None,
    ) -> th.Tensor:
        if not (self.aux_dim and self.training and th.is_grad_enabled() and isinstance(obs, dict)):
            return values
        aux = self.compute_aux_loss(obs, latent_lstm_pi, valid_mask)
        self.last_aux_loss = aux.detach()
        return attach_loss(values, self.aux_coef * aux)


class EgoNavResNetLstmPolicy(EgoNavLstmPolicy):
    """:class:`EgoNavLstmPolicy` with the small ResNet depth encoder (``cnn="resnet"``)."""

    def __init__(
        self,
        observation_space: spaces.Space,
        action_space: spaces.Space,
        lr_schedule: Schedule,
        features_extractor_kwargs: dict[str, Any] | None = None,
        **kwargs: Any,
    ) -> None:
        fe_kwargs = {"cnn": "resnet", **(features_extractor_kwargs or {})}
        super().__init__(
            observation_space, action_space, lr_schedule, features_extractor_kwargs=fe_kwargs, **kwargs
        )


def register_policy_aliases() -> None:
    """Make ``"EgoNavLstmPolicy"`` and ``"EgoNavResNetLstmPolicy"`` valid policy names.

    Registers them in ``RecurrentPPO.policy_aliases`` and ``FastRecurrentPPO.policy_aliases``
    (idempotent; called on import of this module).
    """
    names = {"EgoNavLstmPolicy": EgoNavLstmPolicy, "EgoNavResNetLstmPolicy": EgoNavResNetLstmPolicy}
    for algo in (RecurrentPPO, FastRecurrentPPO):
        if "policy_aliases" not in algo.__dict__:  # never mutate a parent's table
            algo.policy_aliases = dict(algo.policy_aliases)
        algo.policy_aliases.update(names)


register_policy_aliases()
