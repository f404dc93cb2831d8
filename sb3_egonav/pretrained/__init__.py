"""Bundled pretrained models: odometers and policies trained by the project's own commands.

A leaf registry of files: each model is listed in ``MODELS.json`` beside this file with its
file, kind, the exact command and seed that produced it and its measured metrics.
:func:`sb3_egonav.load_pretrained` loads one;
``make_env(..., localization="ego", odometer="pretrained:<name>")`` uses a bundled odometer.
"""

from __future__ import annotations

import json
from functools import lru_cache
from pathlib import Path
from typing import Any

from sb3_egonav._deprecated import moved_name

__all__ = [
    "available", "model_info", "pretrained_path", "resolve_spec", "PRETRAINED_DIR", "PREFIX",
]

PRETRAINED_DIR = Path(__file__).resolve().parent
_KINDS = ("odometer", "policy")
#: The prefix that names a bundled model wherever a file is expected (``"pretrained:<name>"``).
PREFIX = "pretrained:"
_PLURAL = {"odometer": "odometers", "policy": "policies"}


@lru_cache(maxsize=1)
def _manifest() -> dict[str, dict[str, Any]]:
    path = PRETRAINED_DIR / "MODELS.json"
    if not path.exists():
        return {}
    try:
        data = json.loads(path.read_text())
    except json.JSONDecodeError as exc:
        raise ValueError(f"corrupted pretrained model list {path}: {exc}") from exc
    if not isinstance(data, dict):
        raise ValueError(f"corrupted pretrained model list {path}: expected an object")
    return data


def available() -> list[str]:
    """Names of the bundled models whose files are present."""
    return sorted(n for n, info in _manifest().items() if (PRETRAINED_DIR / info["file"]).exists())


def model_info(name: str) -> dict[str, Any]:
    """Kind, file, command, seed and measured metrics of a bundled model.

    Raises:
        ValueError: no bundled model of that name (the message lists the available ones).
    """
    models = _manifest()
    if name not in models:
        raise ValueError(f"unknown pretrained model {name!r}; available: {available() or 'none'}")
    return dict(models[name])


def pretrained_path(name: str) -> Path:
    """Path of a bundled model's file.

    Raises:
        ValueError: unknown name. FileNotFoundError: the file is missing from the installation.
    """
    info = model_info(name)
    path = PRETRAINED_DIR / info["file"]
    if not path.exists():
        raise FileNotFoundError(f"pretrained model {name!r}: file {path} is missing")
    return path


def resolve_spec(spec: str | Path, kind: str | None = None) -> Path:
    """The file a model argument names: ``"pretrained:<name>"`` is a bundled model, anything else a path.

    Args:
        spec: ``"pretrained:<name>"`` or a file path.
        kind: ``"odometer"`` or ``"policy"`` to require a bundled model of that kind.

    Raises:
        ValueError: unknown bundled name, or a bundled model of another kind (the message lists
            the bundled models of the wanted kind). FileNotFoundError: its file is missing.
    """
    if kind is not None and kind not in _KINDS:
        raise ValueError(f"unknown model kind {kind!r}; expected one of {_KINDS}")
    text = str(spec)
    if not text.startswith(PREFIX):
        return Path(spec)
    name = text[len(PREFIX):]
    info = model_info(name)
    if kind is not None and info.get("kind") != kind:
        same = [n for n in available() if _manifest()[n].get("kind") == kind]
        raise ValueError(
            f"{text!r} is a bundled {info.get('kind')}, not a{'n' if kind == 'odometer' else ''} {kind}; "
            f"bundled {_PLURAL[kind]}: {', '.join(same) or 'none'}"
        )
    return pretrained_path(name)


def __getattr__(name: str) -> Any:
    if name == "load_pretrained":  # loading sits with its users; the registry only names files

        return moved_name(__name__, name, "sb3_egonav.rollout.models")
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
