"""The paper's aux-loss baselines: recurrent PPO with an auxiliary localization loss.

``aux-loss-goal``: the actor LSTM state also feeds a head regressing the true goal in the current
agent frame; ``aux-loss-ego``: the true egomotion of the last step. The policy itself sees no
localization (train it on a ``localization="none"`` env); the targets come from the
``privileged`` observation key added by :class:`~sb3_egonav.wrappers.privileged.PrivilegedTargets`,
which the policy's features ignore.

Example:
    >>> env = PrivilegedTargets(make_env(localization="none"), kind="goal")  # doctest: +SKIP
    >>> model = AuxLossRecurrentPPO("EgoNavLstmPolicy", env, aux="goal")  # doctest: +SKIP
"""

from __future__ import annotations

from typing import Any

from gymnasium import spaces
from sb3_contrib.common.recurrent.policies import RecurrentActorCriticPolicy
from stable_baselines3.common.type_aliases import GymEnv

from sb3_egonav.policies.fast_recurrent import FastRecurrentPPO
from sb3_egonav.policies.policies import AUX_LOSSES, EgoNavLstmPolicy, EgoNavResNetLstmPolicy
from sb3_egonav.wrappers.privileged import PRIVILEGED_KEY, PRIVILEGED_KINDS

__all__ = ["AuxLossRecurrentPPO", "AUX_KINDS"]

#: Valid ``aux`` values.
AUX_KINDS = tuple(PRIVILEGED_KINDS)


class AuxLossRecurrentPPO(FastRecurrentPPO):
    """Recurrent PPO whose policy also minimises ``aux_coef`` x an auxiliary regression loss.

    Args:
        policy: An :class:`~sb3_egonav.policies.EgoNavLstmPolicy` (sub)class or its name.
        env: The training env; its observation must carry the ``privileged`` key of the right
            size (``PrivilegedTargets(env, kind=aux)``).
        aux: ``"goal"`` or ``"ego"``.
        aux_coef: Weight of the auxiliary loss.
        aux_loss: ``"smooth_l1"`` or ``"mse"``.
        policy_kwargs: Other policy keyword arguments.
        **kwargs: Any ``RecurrentPPO`` argument.

    Raises:
        ValueError: On an unknown ``aux``/``aux_loss``, a non-positive ``aux_coef``, or an env
            without a matching privileged key.
        TypeError: If the policy does not support an auxiliary head.
    """

    def __init__(
        self,
        policy: str | type[RecurrentActorCriticPolicy],
        env: GymEnv | str | None,
        aux: str = "goal",
        aux_coef: float = 0.5,
        aux_loss: str = "smooth_l1",
        policy_kwargs: dict[str, Any] | None = None,
        **kwargs: Any,
    ) -> None:
        if aux not in AUX_KINDS:
            raise ValueError(f"unknown aux {aux!r}; valid choices: {', '.join(AUX_KINDS)}")
        if aux_loss not in AUX_LOSSES:
            raise ValueError(f"unknown aux_loss {aux_loss!r}; valid choices: {', '.join(AUX_LOSSES)}")
        if not aux_coef > 0:
            raise ValueError(f"aux_coef must be > 0, got {aux_coef}")
        self.aux = aux
        policy_kwargs = dict(policy_kwargs or {})
        policy_kwargs.setdefault("aux_coef", float(aux_coef))
        policy_kwargs.setdefault("aux_loss", aux_loss)
        super().__init__(policy, env, policy_kwargs=policy_kwargs, **kwargs)

    def _setup_model(self) -> None:
        if not (isinstance(self.policy_class, type) and issubclass(self.policy_class, EgoNavLstmPolicy)):
            raise TypeError(
                "AuxLossRecurrentPPO needs an EgoNavLstmPolicy (sub)class, e.g. "
                f"{EgoNavLstmPolicy.__name__} or {EgoNavResNetLstmPolicy.__name__}; "
                f"got {self.policy_class}"
            )
        space = self.observation_space
        priv = space.spaces.get(PRIVILEGED_KEY) if isinstance(space, spaces.Dict) else None
        want = PRIVILEGED_KINDS[self.aux] + 1
        if priv is None or priv.shape != (want,):
            raise ValueError(
                f"aux={self.aux!r} needs observation key {PRIVILEGED_KEY!r} of shape ({want},); "
                f"wrap the env with PrivilegedTargets(env, kind={self.aux!r}) (got {priv})"
            )
        super()._setup_model()
