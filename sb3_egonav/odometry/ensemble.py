"""Odometer ensembles: several trained odometers with one input, run as one that averages them.

Odometers trained from other random weights (or on other data) err partly independently, and
the error integrated over an episode is what decides where a navigating agent stops, so their
mean localizes it better than each of them. An ensemble is an ordinary
:class:`~sb3_egonav.odometry.odometer.Odometer` whose network is an
:class:`~sb3_egonav.odometry.models.EnsembleVO`: it saves, loads, flip-averages, refines,
batches and hot-swaps like any other, and the wrappers (``+manhattan``, ``+keyframe``) take it
as they take one network. Each prediction costs the members' together.

``sb3-egonav export-odometer A.pt B.pt [...] DST.pt`` writes one.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np

from sb3_egonav.odometry.models import EnsembleVO, ensemble_config
from sb3_egonav.odometry.odometer import Odometer

__all__ = ["ensemble_odometers"]

#: ``trained_on`` entries that must agree: members trained under other noise would make the
#: env check (:meth:`Odometer.check_compatible`) speak for one of them only.
_TRAINED_ON_KEYS = ("preset", "actuation_noise", "noise_multiplier", "depth_noise")


def _differences(first: Odometer, other: Odometer, index: int) -> list[str]:
    """What keeps ``other`` (member ``index``) from sharing ``first``'s input and motion."""
    problems = [
        f"member {index} {label} {key}={b!r}, member 0 {a!r}"
        for label, mine, theirs, keys in (
            ("contract", first.contract, other.contract, sorted(set(first.contract) | set(other.contract))),
            ("motion", first.motion, other.motion, sorted(set(first.motion) | set(other.motion))),
            ("trained_on", first.trained_on, other.trained_on, _TRAINED_ON_KEYS),
        )
        for key in keys
        if (a := mine.get(key)) != (b := theirs.get(key))
    ]
    if first.model_config.get("geometry") != other.model_config.get("geometry"):
        problems.append(f"member {index} warps through another camera or nominal motion (geometry)")
    return problems


def ensemble_odometers(
    odometers: Sequence[Odometer], flip_average: bool | None = None, refine_iterations: int | None = None
) -> Odometer:
    """One odometer that averages ``odometers`` (see the module docstring).

    Args:
        odometers: Two or more odometers with the same input contract, nominal motion, camera
            geometry and training noise.
        flip_average: Flip averaging of the ensemble (``None``: the first member's).
        refine_iterations: Refinement passes of every member of a geometric-input ensemble
            (``None``: the first member's).

    Raises:
        ValueError: Fewer than two odometers, an ensemble among them, or members that differ
            (the message names every difference).
    """
    members = list(odometers)
    if len(members) < 2:
        raise ValueError(f"an ensemble needs at least two odometers, got {len(members)}")
    for i, odo in enumerate(members):
        if isinstance(odo.model, EnsembleVO):
            raise ValueError(f"member {i} is an ensemble already: list its members instead")
    first = members[0]
    problems = [p for i, odo in enumerate(members[1:], 1) for p in _differences(first, odo, i)]
    if problems:
        raise ValueError("these odometers cannot form an ensemble: " + "; ".join(problems))
    std = np.asarray(first.std, dtype=np.float64)
    scales = [np.asarray(odo.std, dtype=np.float64) / std for odo in members]
    model = EnsembleVO([odo.model for odo in members], scales=np.stack(scales))
    return Odometer(
        model,
        ensemble_config([odo.model_config for odo in members]),
        first.contract,
        first.std,
        trained_on={**first.trained_on, "dataset": [odo.trained_on.get("dataset") for odo in members]},
        motion=first.motion,
        train_info={"ensemble": [_member_info(odo) for odo in members]},
        device=first.device,
        flip_average=first.flip_average if flip_average is None else flip_average,
        refine_iterations=first.refine_iterations if refine_iterations is None else refine_iterations,
    )


def _member_info(odo: Odometer) -> dict[str, Any]:
    """What the ensemble records of a member: its training record and dataset."""
    return {"train_info": dict(odo.train_info), "dataset": odo.trained_on.get("dataset")}
