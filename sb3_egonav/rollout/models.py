"""Loading SB3 models to act, and sending in-memory models to worker processes.

torch, SB3 and sb3-contrib are imported by the functions that need them, so importing this
module stays light.
"""

from __future__ import annotations

import importlib
import os
import sys
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from sb3_egonav.pretrained import model_info, pretrained_path

__all__ = ["load_sb3_model", "load_pretrained", "SavedModel", "is_sb3_model", "portable_agent"]


def is_sb3_model(obj: Any) -> bool:
    """Whether ``obj`` is a stable-baselines3 algorithm (without importing SB3 needlessly)."""
    if "stable_baselines3" not in sys.modules:
        return False
    from stable_baselines3.common.base_class import BaseAlgorithm

    return isinstance(obj, BaseAlgorithm)


class _ActingOnlyOptimizer:
    """Stands in for the optimizer of a model loaded only to act. Building a torch optimizer
    imports ``torch._dynamo`` (seconds in every worker process), and acting never uses it; a saved optimizer state is kept as it is."""

    def __init__(self, *args: Any, **kwargs: Any) -> None:
        self.state: Any = {}
        self.param_groups: list[dict[str, Any]] = []

    def load_state_dict(self, state: Any, *args: Any, **kwargs: Any) -> None:
        self.state = state

    def state_dict(self) -> Any:
        return self.state

    def zero_grad(self, *args: Any, **kwargs: Any) -> None:
        raise RuntimeError(
            "this model was loaded to act only (load_sb3_model(..., acting_only=True)): "
            "load it without acting_only to train it"
        )

    step = zero_grad


def _acting_only_objects(path: Path) -> dict[str, Any] | None:
    """``custom_objects`` loading ``path`` without building its optimizer (``None`` where the
    saved policy arguments cannot be read: the model is then loaded as usual)."""
    import json
    import zipfile

    from stable_baselines3.common.save_util import json_to_data

    try:
        with zipfile.ZipFile(path) as archive:
            saved = json.loads(archive.read("data").decode())
        data = json_to_data(json.dumps({"policy_kwargs": saved["policy_kwargs"]}))
    except Exception:  # noqa: BLE001 - any failure: load the usual way
        return None
    kwargs = data.get("policy_kwargs")
    if not isinstance(kwargs, dict):
        return None
    return {"policy_kwargs": {**kwargs, "optimizer_class": _ActingOnlyOptimizer}}


def load_sb3_model(
    path: str | os.PathLike[str], device: str = "auto", *, acting_only: bool = False
) -> Any:
    """Load an SB3 ``.zip``: :class:`sb3_contrib.RecurrentPPO`, else :class:`stable_baselines3.PPO`.

    Args:
        path: the ``.zip``.
        device: torch device.
        acting_only: skip building the optimizer (the model can act, not train; same weights and
            actions). Evaluation loads models this way: it saves ``torch._dynamo``'s import.

    Raises:
        FileNotFoundError: no such file.
        ValueError: neither class can load it (both errors are named).
    """
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"SB3 model file not found: {path}")
    from sb3_contrib import RecurrentPPO
    from stable_baselines3 import PPO

    custom = _acting_only_objects(path) if acting_only else None
    try:
        return RecurrentPPO.load(path, device=device, custom_objects=custom)
    except Exception as rec_err:  # noqa: BLE001 - any failure means "try the other class"
        try:
            return PPO.load(path, device=device, custom_objects=custom)
        except Exception as ppo_err:  # noqa: BLE001
            raise ValueError(
                f"{path} is neither a RecurrentPPO ({type(rec_err).__name__}: {rec_err}) nor a "
                f"PPO ({type(ppo_err).__name__}: {ppo_err}) model; load it yourself and pass "
                "the model object"
            ) from ppo_err


def load_pretrained(name: str, device: str = "cpu") -> Any:
    """Load a bundled model (see :mod:`sb3_egonav.pretrained`): an
    :class:`~sb3_egonav.odometry.Odometer` or an SB3 model, depending on its kind.

    Raises:
        ValueError: no bundled model of that name, or one of an unknown kind.
        FileNotFoundError: its file is missing from the installation.
    """
    from sb3_egonav.odometry.odometer import Odometer

    info = model_info(name)
    path = pretrained_path(name)
    kind = info.get("kind")
    if kind == "odometer":
        return Odometer.load(path, device=device)
    if kind == "policy":
        return load_sb3_model(path, device=device)
    raise ValueError(f"pretrained model {name!r} has unknown kind {kind!r}; expected odometer or policy")


@dataclass(frozen=True)
class SavedModel:
    """An SB3 model saved for worker processes: its ``.zip`` and ``"module:Class"``."""

    path: str
    cls: str

    def load(self, device: str) -> Any:
        """Load the model with its own class."""
        module, _, qualname = self.cls.partition(":")
        obj: Any = importlib.import_module(module)
        for part in qualname.split("."):
            obj = getattr(obj, part)
        return obj.load(self.path, device=device)


def portable_agent(agent: Any, directory: str | os.PathLike[str]) -> Any:
    """``agent`` in a form that can be sent to worker processes: an in-memory SB3 model is saved
    into ``directory`` (a :class:`SavedModel`; the directory must outlive the workers), a path
    becomes a string, anything else is returned unchanged (it must be picklable)."""
    if is_sb3_model(agent):
        path = os.path.join(os.fspath(directory), "model.zip")
        agent.save(path)
        cls = type(agent)
        return SavedModel(path=path, cls=f"{cls.__module__}:{cls.__qualname__}")
    if isinstance(agent, os.PathLike):
        return os.fspath(agent)
    return agent
