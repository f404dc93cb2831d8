"""How well the wall correction sees the walls: per-frame wall-direction detection and accuracy.

``ManhattanOdometer`` corrects the heading in a frame only where the frame's wall tangents agree
on one direction (:meth:`~sb3_egonav.odometry.manhattan.ManhattanOdometer.wall_direction`).
This script renders the frames the shortest-path expert sees (10% random motions) in the
``val`` houses, whose walls lie on the world axes, and prints per camera setting the share of
frames with a wall direction and that direction's error against the truth, ``fold90(-yaw)``
(median and 95th percentile, degrees). Settings separate the challenge camera's parts: its
depth noise, its 20° tilt and its 64x36 image::

    python benchmarks/wall_detection.py --frames 1500
"""

from __future__ import annotations

import argparse
import math
from typing import Any

import numpy as np

import sb3_egonav
from sb3_egonav.agents import ShortestPathExpert
from sb3_egonav.odometry.base import DeadReckoningOdometer
from sb3_egonav.odometry.manhattan import ManhattanOdometer, fold90

SETTINGS: dict[str, tuple[str, dict[str, Any]]] = {
    "noisy (64x64, 90°, level, no depth noise)": ("noisy", {}),
    "challenge2020 without depth noise (64x36, 70°, level)": ("challenge2020", {"depth_noise": 0.0}),
    "challenge2020 (depth noise, level)": ("challenge2020", {}),
    "challenge2021 without depth noise (tilted 20°)": ("challenge2021", {"depth_noise": 0.0}),
    "challenge2021 (depth noise, tilted 20°)": ("challenge2021", {}),
}


def measure(preset: str, overrides: dict[str, Any], frames: int, seed: int, **wall_kwargs: Any) -> dict[str, float]:
    """Detection share and direction errors (degrees) over ``frames`` expert frames."""
    env = sb3_egonav.make_env(preset, "val", **overrides)
    walls = ManhattanOdometer.from_env(env, DeadReckoningOdometer(), **wall_kwargs)
    expert = ShortestPathExpert(env, exploration=0.1, seed=seed)
    errors, seen = [], 0
    obs, _ = env.reset(seed=seed)
    while seen < frames:
        direction = walls.wall_direction(obs["depth"])
        seen += 1
        if direction is not None:
            truth = fold90(-env.unwrapped.pose[2])
            errors.append(abs(math.degrees(fold90(direction - truth))))
        obs, _, term, trunc, _ = env.step(expert.act())
        if term or trunc:
            obs, _ = env.reset()
    env.close()
    e = np.asarray(errors) if errors else np.full(1, np.nan)
    return {"detected": len(errors) / seen, "median_deg": float(np.median(e)), "p95_deg": float(np.percentile(e, 95)),
            "wrong_share": float(np.mean(e > 5.0))}


def main() -> None:
    """Print one row per camera setting."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--frames", type=int, default=1500)
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()
    print(f"{'setting':58s} {'detected':>9s} {'median':>7s} {'p95':>6s} {'>5°':>6s}")
    for name, (preset, overrides) in SETTINGS.items():
        r = measure(preset, overrides, args.frames, args.seed)
        print(f"{name:58s} {r['detected']:9.1%} {r['median_deg']:6.2f}° {r['p95_deg']:5.2f}° {r['wrong_share']:6.1%}",
              flush=True)


if __name__ == "__main__":
    main()
