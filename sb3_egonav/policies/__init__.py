"""SB3 policies for PointNav: feature extractors, recurrent policies, aux-loss PPO, warm start.

Importing this package imports torch and registers the policy names ``"EgoNavLstmPolicy"`` and
``"EgoNavResNetLstmPolicy"`` with ``RecurrentPPO`` (so ``RecurrentPPO("EgoNavLstmPolicy", env)``
works); zoo yaml files use the dotted path ``sb3_egonav.policies.EgoNavLstmPolicy``.
Training (:func:`~sb3_egonav.pipelines.train_policy.train_policy`, behaviour cloning) is in
:mod:`sb3_egonav.pipelines`.
"""

from __future__ import annotations

from typing import Any

from sb3_egonav._deprecated import moved_name
from sb3_egonav.policies.aux_ppo import AuxLossRecurrentPPO
from sb3_egonav.policies.extractors import EgoNavExtractor, ResNetEncoder, SimpleCNN
from sb3_egonav.policies.fast_recurrent import (
    FastCnnLstmPolicy,
    FastMlpLstmPolicy,
    FastMultiInputLstmPolicy,
    FastRecurrentPPO,
    fast_process_sequence,
)
from sb3_egonav.policies.hyperparams import paper_ppo_kwargs
from sb3_egonav.policies.policies import EgoNavLstmPolicy, EgoNavResNetLstmPolicy
from sb3_egonav.policies.traced import TracedPolicyStep

__all__ = [
    "EgoNavExtractor",
    "SimpleCNN",
    "ResNetEncoder",
    "EgoNavLstmPolicy",
    "EgoNavResNetLstmPolicy",
    "FastRecurrentPPO",
    "FastMlpLstmPolicy",
    "FastCnnLstmPolicy",
    "FastMultiInputLstmPolicy",
    "fast_process_sequence",
    "AuxLossRecurrentPPO",
    "TracedPolicyStep",
    "paper_ppo_kwargs",
]

_MOVED = {
    "behaviour_cloning": "sb3_egonav.pipelines.bc",
    "BCResult": "sb3_egonav.pipelines.bc",
    "train_policy": "sb3_egonav.pipelines.train_policy",
}


def __getattr__(name: str) -> Any:
    if name in _MOVED:
        return moved_name(__name__, name, _MOVED[name])
    raise AttributeError(f"module 'sb3_egonav.policies' has no attribute {name!r}")


def __dir__() -> list[str]:
    return sorted(globals())
