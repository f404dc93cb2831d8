"""SB3 policies for PointNav: feature extractors, recurrent policies, aux-loss PPO, warm start.

Importing this package imports torch and registers the policy names ``"EgoNavLstmPolicy"`` and
``"EgoNavResNetLstmPolicy"`` with ``RecurrentPPO`` (so ``RecurrentPPO("EgoNavLstmPolicy", env)``
works); zoo yaml files use the dotted path ``sb3_egonav.policies.EgoNavLstmPolicy``.
:func:`train_policy` and :func:`behaviour_cloning` load on first use.
"""

from __future__ import annotations

from typing import Any

from sb3_egonav.policies.aux_ppo import AuxLossRecurrentPPO
from sb3_egonav.policies.extractors import EgoNavExtractor, ResNetEncoder, SimpleCNN
from sb3_egonav.policies.fast_recurrent import (
    FastCnnLstmPolicy,
    FastMlpLstmPolicy,
    FastMultiInputLstmPolicy,
    FastRecurrentPPO,
    fast_process_sequence,
)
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
    "behaviour_cloning",
    "BCResult",
    "train_policy",
    "paper_ppo_kwargs",
]

_LAZY = {
    "behaviour_cloning": ("sb3_egonav.policies.bc", "behaviour_cloning"),
    "BCResult": ("sb3_egonav.policies.bc", "BCResult"),
    "train_policy": ("sb3_egonav.policies.train", "train_policy"),
    "paper_ppo_kwargs": ("sb3_egonav.policies.train", "paper_ppo_kwargs"),
}


def __getattr__(name: str) -> Any:
    if name in _LAZY:
        import importlib

        module, attr = _LAZY[name]
        return getattr(importlib.import_module(module), attr)
    raise AttributeError(f"module 'sb3_egonav.policies' has no attribute {name!r}")


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(_LAZY))
