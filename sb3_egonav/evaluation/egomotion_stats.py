"""Per-action distributions of the true egomotion of an env (the paper's supplementary figure).

:func:`collect_egomotion_stats` drives an env with random actions and records the true
egomotion ``(dx, dy, dyaw)`` of every step (``info["egomotion"]``, agent frame: x forward, y left,
yaw counter-clockwise) and its collision flag, per action; :func:`plot_egomotion_stats` draws
their histograms, several settings (e.g. noiseless vs noisy actuation) overlaid.

Example:
    >>> clean = collect_egomotion_stats("habitat2019", n_steps=2000)  # doctest: +SKIP
    >>> noisy = collect_egomotion_stats("noisy", n_steps=2000)  # doctest: +SKIP
    >>> plot_egomotion_stats([("noiseless", clean), ("noisy", noisy)], "egomotion.png")  # doctest: +SKIP
"""

from __future__ import annotations

import math
import operator
import os
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure

from sb3_egonav.actions import MOVE_FORWARD, TURN_LEFT, TURN_RIGHT
from sb3_egonav.make import make_env

__all__ = ["ACTION_KEYS", "collect_egomotion_stats", "plot_egomotion_stats"]

#: Key of each moving action in the stats dict; ``f"{key}_collided"`` holds its collision flags.
ACTION_KEYS = {MOVE_FORWARD: "move_forward", TURN_LEFT: "turn_left", TURN_RIGHT: "turn_right"}
_COMPONENTS = (("dx", "m"), ("dy", "m"), ("dyaw", "deg"))


def collect_egomotion_stats(
    preset: str,
    n_steps: int = 2000,
    split: str = "tiny",
    seed: int = 0,
    *,
    action_probs: Sequence[float] = (0.6, 0.2, 0.2),
    **overrides: Any,
) -> dict[str, np.ndarray]:
    """Run random actions in an env and collect the true egomotion of every step, per action.

    STOP is never taken; episodes end at the step limit and the env is then reset. The camera
    resolution does not change the motion, so it defaults to 16x16 here (override ``width`` /
    ``height`` if you want to).

    Args:
        preset: Env preset (e.g. "habitat2019", "noisy").
        n_steps: Number of steps to record (>= 1).
        split: Episode split.
        seed: Seeds the env and the action choice; the same seed gives the same stats.
        action_probs: Probabilities of MOVE_FORWARD, TURN_LEFT, TURN_RIGHT (forward-heavy by
            default, as a navigating agent).
        **overrides: Env configuration overrides passed to :func:`sb3_egonav.make_env`.

    Returns:
        For each key of :data:`ACTION_KEYS`: a float64 ``(N, 3)`` array of ``(dx, dy, dyaw)``
        (metres, metres, radians), and under ``"<key>_collided"`` a bool ``(N,)`` array.

    Raises:
        ValueError: ``n_steps`` < 1 or invalid ``action_probs``.
    """
    n_steps = operator.index(n_steps)
    if n_steps < 1:
        raise ValueError(f"n_steps must be >= 1, got {n_steps}")
    probs = np.asarray(action_probs, dtype=np.float64)
    if probs.shape != (3,) or not np.all(np.isfinite(probs)) or np.any(probs < 0):
        raise ValueError(
            "action_probs must be 3 finite non-negative numbers (forward, left, right), "
            f"got {action_probs!r}"
        )
    if probs.sum() <= 0:
        raise ValueError("action_probs must not all be zero")
    probs = probs / probs.sum()

    overrides.setdefault("width", 16)
    overrides.setdefault("height", 16)
    env = make_env(preset=preset, split=split, seed=seed, **overrides)
    rng = np.random.default_rng(seed)
    actions = np.array(list(ACTION_KEYS), dtype=np.int64)
    motions: dict[int, list[tuple[float, float, float]]] = {a: [] for a in ACTION_KEYS}
    collided: dict[int, list[bool]] = {a: [] for a in ACTION_KEYS}
    try:
        env.reset(seed=seed)
        for action in rng.choice(actions, size=n_steps, p=probs):
            a = int(action)
            _, _, terminated, truncated, info = env.step(a)
            ego = np.asarray(info["egomotion"], dtype=np.float64)
            motions[a].append((float(ego[0]), float(ego[1]), float(ego[3])))
            collided[a].append(bool(info["collided"]))
            if terminated or truncated:
                env.reset()
    finally:
        env.close()
    stats: dict[str, np.ndarray] = {}
    for a, key in ACTION_KEYS.items():
        stats[key] = np.asarray(motions[a], dtype=np.float64).reshape(-1, 3)
        stats[f"{key}_collided"] = np.asarray(collided[a], dtype=bool)
    return stats


def _labelled(
    stats: Mapping[str, np.ndarray] | Sequence[tuple[str, Mapping[str, np.ndarray]]],
) -> list[tuple[str, Mapping[str, np.ndarray]]]:
    items = [("egomotion", stats)] if isinstance(stats, Mapping) else list(stats)
    if not items:
        raise ValueError("no stats to plot")
    for item in items:
        if not (isinstance(item, tuple) and len(item) == 2 and isinstance(item[1], Mapping)):
            raise TypeError("stats must be a stats dict or a list of (label, stats dict) pairs")
        for key in ACTION_KEYS.values():
            arr = item[1].get(key)
            if arr is None or np.ndim(arr) != 2 or np.shape(arr)[1] != 3:
                raise ValueError(
                    f"stats {item[0]!r} lacks an (N, 3) array under {key!r}; "
                    "use collect_egomotion_stats"
                )
    return items


def plot_egomotion_stats(
    stats: Mapping[str, np.ndarray] | Sequence[tuple[str, Mapping[str, np.ndarray]]],
    path: str | os.PathLike,
    *,
    bins: int = 40,
    exclude_collisions: bool = False,
) -> Path:
    """Histograms of dx, dy (m) and dyaw (deg) per action, several settings overlaid.

    Args:
        stats: One dict from :func:`collect_egomotion_stats` or a list of ``(label, stats)``.
        path: Image file to write (format from the suffix, e.g. ``.png``, ``.pdf``); parent
            folders are created.
        bins: Number of histogram bins per panel (shared by all settings of a panel).
        exclude_collisions: Leave out the steps that collided.

    Returns:
        The path written.

    Raises:
        ValueError / TypeError: malformed stats or ``bins`` < 1.
    """
    items = _labelled(stats)
    bins = operator.index(bins)
    if bins < 1:
        raise ValueError(f"bins must be >= 1, got {bins}")
    fig = Figure(figsize=(11, 8.5), constrained_layout=True)
    FigureCanvasAgg(fig)
    axes = fig.subplots(len(ACTION_KEYS), len(_COMPONENTS), squeeze=False)
    for row, key in enumerate(ACTION_KEYS.values()):
        data = []
        for label, s in items:
            arr = np.asarray(s[key], dtype=np.float64).copy()
            flags = s.get(f"{key}_collided")
            if exclude_collisions and flags is not None and len(flags) == len(arr):
                arr = arr[~np.asarray(flags, dtype=bool)]
            arr[:, 2] = np.degrees(arr[:, 2])
            data.append((label, arr))
        for col, (name, unit) in enumerate(_COMPONENTS):
            ax = axes[row, col]
            values = [arr[:, col] for _, arr in data if len(arr)]
            if not values:
                ax.text(0.5, 0.5, "no samples", ha="center", va="center", transform=ax.transAxes)
            else:
                lo = min(float(v.min()) for v in values)
                hi = max(float(v.max()) for v in values)
                pad = max(1e-3 * max(abs(lo), abs(hi)), 1e-4) if math.isclose(lo, hi) else 0.0
                edges = np.linspace(lo - pad, hi + pad, bins + 1)
                for label, arr in data:
                    if len(arr):
                        weights = np.full(len(arr), 1.0 / len(arr))
                        ax.hist(arr[:, col], bins=edges, weights=weights, alpha=0.55,
                                label=f"{label} (n={len(arr)})", histtype="stepfilled")
            ax.set_xlabel(f"{name} [{unit}]")
            if col == 0:
                ax.set_ylabel(f"{key}\nfraction of steps")
            if row == 0 and col == 0 and values:
                ax.legend(fontsize="small")
    fig.suptitle("Per-action egomotion (agent frame: x forward, y left, yaw counter-clockwise)")
    out = Path(path)
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out)
    return out
