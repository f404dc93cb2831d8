"""Export a trained odometer for sharing: its inference defaults set, no machine-specific paths.

The checkpoint written by ``train-odometer`` records where its dataset lay on the training
machine and uses no test-time options. An exported copy holds the same weights and contract,
the dataset's folder name instead of its absolute path (and the file name of the checkpoint it
was fine-tuned from, ``--init-from``), and the inference defaults that
:meth:`~sb3_egonav.odometry.odometer.Odometer.load` applies (flip averaging, refinement passes
of a geometric-input model). The bundled odometers are exported this way.

Given several checkpoints, the copy is their ensemble (:mod:`sb3_egonav.odometry.ensemble`).

``sb3-egonav export-odometer SRC.pt [SRC.pt ...] DST.pt [--flip-average] [--refine-iterations N]``
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path, PureWindowsPath
from typing import Any

__all__ = ["export_odometer"]


def _file_name(path: object) -> object:
    """The last component of a path string (``pretrained:<name>`` and non-strings unchanged)."""
    if not isinstance(path, str) or not path or path.startswith("pretrained:"):
        return path
    return PureWindowsPath(path).name if "\\" in path else Path(path).name


def export_odometer(
    src: str | Path | Sequence[str | Path],
    dst: str | Path,
    flip_average: bool | None = None,
    refine_iterations: int | None = None,
) -> Path:
    """Write a copy of the odometer checkpoint ``src`` to ``dst`` with its inference defaults.

    Args:
        src: An odometer checkpoint, or a list of two or more: then ``dst`` is their ensemble.
        dst: Output path (parent folders are created).
        flip_average: Default test-time flip averaging of the copy (``None``: keep the first
            ``src``'s).
        refine_iterations: Default refinement passes of a geometric-input model (``None``: keep).

    Returns:
        The path written.

    Raises:
        FileNotFoundError: A ``src`` does not exist.
        ValueError: A ``src`` is not a readable odometer checkpoint, ``refine_iterations`` does
            not apply to it, or the sources cannot form an ensemble.
    """
    from sb3_egonav.odometry.odometer import Odometer

    sources = [src] if isinstance(src, (str, Path)) else list(src)
    if not sources:
        raise ValueError("export_odometer needs at least one source checkpoint")
    odometers = [
        _portable(Odometer.load(s, flip_average=flip_average, refine_iterations=refine_iterations))
        for s in sources
    ]
    odo = odometers[0]
    if len(odometers) > 1:
        from sb3_egonav.odometry.ensemble import ensemble_odometers

        odo = ensemble_odometers(odometers)
    dst = Path(dst)
    dst.parent.mkdir(parents=True, exist_ok=True)
    return odo.save(dst)


def _portable(odo: Any) -> Any:
    """``odo`` with the file names of its dataset and ``--init-from`` checkpoint, not their paths."""
    odo.trained_on = dict(odo.trained_on)
    if odo.trained_on.get("dataset"):
        odo.trained_on["dataset"] = _file_name(odo.trained_on["dataset"])
    hparams = (odo.train_info or {}).get("hparams")
    if isinstance(hparams, dict) and hparams.get("init_from"):
        odo.train_info = {**odo.train_info, "hparams": {**hparams, "init_from": _file_name(hparams["init_from"])}}
    return odo
