"""Export a trained model for sharing: the same model without its optimizer state.

PPO's Adam state is twice the size of the network; a model exported without it is a third of
the size, loads, predicts and evaluates exactly like the original, and fine-tunes from its
weights with a fresh optimizer. The bundled policies are exported this way.

``sb3-egonav export-policy SRC.zip DST.zip``
"""

from __future__ import annotations

from pathlib import Path

from sb3_egonav.policies.aux_ppo import AuxLossRecurrentPPO
from sb3_egonav.policies.fast_recurrent import FastRecurrentPPO

__all__ = ["export_policy"]


def export_policy(src: str | Path, dst: str | Path) -> Path:
    """Save the model in ``src`` to ``dst`` with a fresh (empty) optimizer state.

    Args:
        src: A model saved by SB3 (``FastRecurrentPPO``, ``RecurrentPPO`` or the aux-loss variant).
        dst: Output ``.zip`` path (parent folders are created).

    Returns:
        The path written.

    Raises:
        FileNotFoundError: ``src`` does not exist.
        ValueError: ``src`` is not a readable SB3 model of this package's algorithms.
    """

    src, dst = Path(src), Path(dst)
    if not src.is_file():
        raise FileNotFoundError(f"no saved model at {src}")
    model = None
    errors = []
    for algo in (FastRecurrentPPO, AuxLossRecurrentPPO):
        try:
            model = algo.load(src, device="cpu")
            break
        except Exception as exc:  # noqa: BLE001 - report every loader's reason together
            errors.append(f"{algo.__name__}: {exc}")
    if model is None:
        raise ValueError(f"{src} is not a readable model: " + "; ".join(errors))
    policy = model.policy
    policy.optimizer = policy.optimizer_class(
        policy.parameters(), lr=model.lr_schedule(1.0), **policy.optimizer_kwargs
    )
    dst.parent.mkdir(parents=True, exist_ok=True)
    model.save(dst)
    return dst if dst.suffix == ".zip" else dst.with_suffix(dst.suffix + ".zip")
