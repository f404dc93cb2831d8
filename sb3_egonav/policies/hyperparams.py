"""The paper's PPO hyper-parameters, for ``RecurrentPPO`` and its subclasses."""

from __future__ import annotations

from typing import Any

from stable_baselines3.common.utils import LinearSchedule

__all__ = ["paper_ppo_kwargs"]


def paper_ppo_kwargs(n_envs: int = 2, n_steps: int = 128) -> dict[str, Any]:
    """The paper's PPO hyper-parameters (supplement; as habitat-baselines) for ``RecurrentPPO``.

    gamma 0.99, GAE 0.95, clip 0.2 linearly decayed, Adam 2.5e-4 linearly decayed, gradient
    norm clip 0.5, ``n_steps`` 128, 4 epochs, 2 minibatches per epoch, entropy 0.01, value 0.5.
    """
    return dict(
        learning_rate=LinearSchedule(2.5e-4, 0.0, 1.0),
        clip_range=LinearSchedule(0.2, 0.0, 1.0),
        gamma=0.99,
        gae_lambda=0.95,
        max_grad_norm=0.5,
        n_steps=n_steps,
        n_epochs=4,
        batch_size=max(1, n_steps * n_envs // 2),
        ent_coef=0.01,
        vf_coef=0.5,
    )
