"""The odometer grammar: the strings that name an odometer, and the objects they build.

A specification is an odometer object, checkpoint bytes, a checkpoint path, or a string::

    <base>[+gicp][+keyframe][+manhattan]      (suffixes apply from left to right)
    <base> := pretrained:<name> | <checkpoint path> | oracle | dead_reckoning | gicp

Each suffix wraps the odometer built from what comes before it:

* ``+gicp`` refines it by registering the depth frames
  (:class:`~sb3_egonav.odometry.geometric.GeometricOdometer`; ``gicp`` alone starts from the
  nominal motion);
* ``+keyframe`` registers each frame against a keyframe a few steps back with that
  geometric-input odometer (:class:`~sb3_egonav.odometry.keyframe.KeyframeOdometer`);
* ``+manhattan`` corrects its heading and position by the walls it sees
  (:class:`~sb3_egonav.odometry.manhattan.ManhattanOdometer`).

The suffixes and names are two small tables, :data:`SUFFIXES` and :data:`NAMES`.
"""

from __future__ import annotations

import os
from collections.abc import Callable, Mapping
from typing import Any

from sb3_egonav.odometry.base import DeadReckoningOdometer, OracleOdometer
from sb3_egonav.odometry.geometric import GeometricOdometer
from sb3_egonav.odometry.keyframe import KeyframeOdometer
from sb3_egonav.odometry.manhattan import ManhattanOdometer
from sb3_egonav.pretrained import resolve_spec

__all__ = ["resolve_odometer", "input_size", "input_contract", "split_suffixes", "nominal_motion", "SUFFIXES", "NAMES"]

_PRETRAINED = "pretrained:"


def nominal_motion(env: Any) -> tuple[float, float]:
    """``(forward_step [m], turn_angle [deg])`` of an env's configuration (paper values if unknown)."""
    base = env.unwrapped
    cfg = getattr(base, "config", None)
    forward = getattr(cfg, "forward_step", getattr(base, "forward_step", 0.25))
    turn = getattr(cfg, "turn_angle", getattr(base, "turn_angle", 10.0))
    return float(forward), float(turn)


def _gicp(inner: Any | None, env: Any | None, spec: str) -> Any:
    return GeometricOdometer.from_env(env, initial=inner)


def _keyframe(inner: Any, env: Any | None, spec: str) -> Any:
    return KeyframeOdometer(inner)


def _manhattan(inner: Any, env: Any | None, spec: str) -> Any:
    return ManhattanOdometer.from_env(env, inner) if env is not None else ManhattanOdometer(inner)


def _oracle(env: Any | None) -> Any:
    return OracleOdometer()


def _dead_reckoning(env: Any | None) -> Any:
    forward, turn = nominal_motion(env) if env is not None else (0.25, 10.0)
    return DeadReckoningOdometer(forward, turn)


#: Suffix -> ``(build(inner_odometer, env, spec), needs_env)``: wraps the odometer named before
#: the suffix; ``needs_env``: it reads the env's camera.
SUFFIXES: dict[str, tuple[Callable[[Any, Any, str], Any], bool]] = {
    "+gicp": (_gicp, True),
    "+keyframe": (_keyframe, False),
    "+manhattan": (_manhattan, False),
}
#: Name -> ``(build(env), needs_env)``: the odometers named by a word.
NAMES: dict[str, tuple[Callable[[Any], Any], bool]] = {
    "oracle": (_oracle, False),
    "dead_reckoning": (_dead_reckoning, False),
    "gicp": (lambda env: _gicp(None, env, "gicp"), True),
}


def _check_env(spec: str, needs_env: bool, env: Any | None) -> None:
    if needs_env and env is None:
        raise ValueError(f"odometer {spec!r} needs the env (its camera) to be built")


def split_suffixes(spec: str) -> tuple[str, list[str]]:
    """``spec`` as its base and its suffixes in the order they apply (left to right).

    Raises:
        ValueError: A suffix with no odometer before it.
    """
    suffixes: list[str] = []
    base = spec
    while (suffix := next((s for s in SUFFIXES if base.endswith(s)), None)) is not None:
        base = base[: -len(suffix)]
        suffixes.insert(0, suffix)
        if not base:
            raise ValueError(f"{suffix!r} needs an odometer before it, e.g. 'pretrained:noisy{suffix}'")
    return base, suffixes


def _checkpoint(base: str) -> str | None:
    """The checkpoint path a base specification names, or None for a named odometer."""
    if base in NAMES:
        return None
    return str(resolve_spec(base, kind="odometer")) if base.startswith(_PRETRAINED) else base


def _load(checkpoint: Any, device: str) -> Any:
    from sb3_egonav.odometry.odometer import Odometer  # torch

    return Odometer.load(checkpoint, device=device)


def _resolve_base(base: str, env: Any | None, device: str) -> Any:
    """The odometer a base specification (no suffixes) names."""
    checkpoint = _checkpoint(base)
    if checkpoint is not None:
        return _load(checkpoint, device)
    build_named, needs_env = NAMES[base]
    _check_env(base, needs_env, env)
    return build_named(env)


def resolve_odometer(odometer: Any, env: Any | None = None, device: str = "cpu") -> Any:
    """Turn an odometer specification (see the module docstring) into an odometer object.

    Args:
        odometer: An odometer object (anything with ``predict(src_obs, tgt_obs, action,
            info=...)``), checkpoint bytes, a checkpoint path or a specification string.
        env: The env (for the nominal motion of ``"dead_reckoning"``; the camera for ``gicp``
            and ``manhattan``).
        device: Device of a loaded checkpoint.

    Raises:
        ValueError: ``None`` or an unusable specification.
        FileNotFoundError: A checkpoint path that does not exist.
    """
    if odometer is None:
        raise ValueError(
            "localization='ego' needs an odometer: a checkpoint path, an Odometer, "
            "'oracle' or 'dead_reckoning'"
        )
    if isinstance(odometer, str):
        base, suffixes = split_suffixes(odometer)
        for suffix in suffixes:
            _check_env(odometer, SUFFIXES[suffix][1], env)
        built = _resolve_base(base, env, device)
        for i, suffix in enumerate(suffixes):
            built = SUFFIXES[suffix][0](built, env, base + "".join(suffixes[: i + 1]))
        return built
    if isinstance(odometer, (bytes, bytearray, os.PathLike)):
        return _load(odometer, device)
    if callable(getattr(odometer, "predict", None)):
        return odometer
    raise ValueError(
        f"cannot use {odometer!r} as an odometer: pass an Odometer, checkpoint bytes, or a "
        f"checkpoint path, pretrained:<name>, {', '.join(NAMES)}, each optionally followed by "
        f"{', '.join(SUFFIXES)}"
    )


def input_size(odometer: Any) -> tuple[int, int] | None:
    """``(width, height)`` of the depth a specification's checkpoint reads (the network under
    its suffixes), or None when it has none (``oracle``, ``dead_reckoning``, ``gicp``) or is an
    object without a ``contract``. Lets :func:`sb3_egonav.make_env` give the odometer a camera of
    its own.

    Raises:
        FileNotFoundError: A checkpoint path that does not exist.
        ValueError: An unknown pretrained name.
    """
    return _size(input_contract(odometer))


def input_contract(odometer: Any) -> Mapping[str, Any] | None:
    """The input contract of a specification's checkpoint (the network under its suffixes:
    camera, ``channels``, ...), or None as for :func:`input_size`.

    Raises:
        FileNotFoundError: A checkpoint path that does not exist.
        ValueError: An unknown pretrained name.
    """
    if isinstance(odometer, str):
        checkpoint = _checkpoint(split_suffixes(odometer)[0])
        if checkpoint is None:
            return None
        odometer = checkpoint
    if isinstance(odometer, (bytes, bytearray, str, os.PathLike)):
        from sb3_egonav.odometry.odometer import Odometer  # torch

        contract = Odometer.read_contract(odometer)
    else:
        contract = getattr(odometer, "contract", None)
    return contract if isinstance(contract, Mapping) else None


def _size(contract: Any) -> tuple[int, int] | None:
    if not isinstance(contract, Mapping) or "width" not in contract or "height" not in contract:
        return None
    return int(contract["width"]), int(contract["height"])
