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

__all__ = ["resolve_odometer", "input_size", "nominal_motion", "SUFFIXES", "NAMES"]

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
        for suffix, (build, needs_env) in SUFFIXES.items():
            if odometer.endswith(suffix):
                _check_env(odometer, needs_env, env)
                inner_spec = odometer[: -len(suffix)]
                if not inner_spec:
                    raise ValueError(
                        f"{suffix!r} needs an odometer before it, e.g. 'pretrained:noisy{suffix}'"
                    )
                return build(resolve_odometer(inner_spec, env, device=device), env, odometer)
        if odometer in NAMES:
            build_named, needs_env = NAMES[odometer]
            _check_env(odometer, needs_env, env)
            return build_named(env)
        if odometer.startswith(_PRETRAINED):
            odometer = str(resolve_spec(odometer, kind="odometer"))
    if isinstance(odometer, (bytes, bytearray, str, os.PathLike)):
        from sb3_egonav.odometry.odometer import Odometer

        return Odometer.load(odometer, device=device)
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
    if isinstance(odometer, str):
        for suffix in SUFFIXES:
            if odometer.endswith(suffix):
                return input_size(odometer[: -len(suffix)]) if len(odometer) > len(suffix) else None
        if odometer in NAMES:
            return None
        if odometer.startswith(_PRETRAINED):
            odometer = str(resolve_spec(odometer, kind="odometer"))
    if isinstance(odometer, (bytes, bytearray, str, os.PathLike)):
        from sb3_egonav.odometry.odometer import Odometer

        odometer = Odometer.load(odometer)
    contract = getattr(odometer, "contract", None)
    if not isinstance(contract, Mapping) or "width" not in contract or "height" not in contract:
        return None
    return int(contract["width"]), int(contract["height"])
