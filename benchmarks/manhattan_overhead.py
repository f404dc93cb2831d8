"""Cost of the Manhattan-world correction per step, as a ratio to one env step in the same run.

Collects real frames along the shortest-path expert's episodes (exploring 20% of the time) in
the ``val`` houses (64x64 depth; the noiseless preset, so that dead reckoning is exact and every
frame with walls in view is corrected: the full cost), then times on one CPU thread:

* one env step (the same episodes);
* ``ManhattanOdometer`` around dead reckoning (so only the correction is timed: wall tangents,
  the heading bundle, the wall planes), with and without the planes;
* the bundled ``noiseless`` odometer's ``predict`` alone, the cost the correction adds to.

Run: ``python benchmarks/manhattan_overhead.py [--steps 400]``.
"""

from __future__ import annotations

import argparse
import time

import numpy as np
import torch

import sb3_egonav
from sb3_egonav.odometry.manhattan import ManhattanOdometer
from sb3_egonav.odometry.odometer import DeadReckoningOdometer


def main() -> None:
    """Run the benchmark and print the figures."""
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--steps", type=int, default=400)
    args = p.parse_args()
    torch.set_num_threads(1)
    from sb3_egonav.agents import ShortestPathExpert

    env = sb3_egonav.make_env("habitat2019", "val", width=64, height=64)
    expert = ShortestPathExpert(env, exploration=0.2, seed=0)
    pairs: list[tuple[dict, dict, int, bool]] = []  # (source, target, action, episode start)
    stepping = 0.0
    episode = 0
    while len(pairs) < args.steps:
        obs, _ = env.reset(seed=0 if episode == 0 else None, options={"episode_index": episode})
        obs = {k: np.array(v, copy=True) for k, v in obs.items()}
        episode += 1
        first = True
        while len(pairs) < args.steps:
            a = int(expert.act())
            if a == 0:
                break
            t = time.perf_counter()
            nobs, _r, term, trunc, _i = env.step(a)
            stepping += time.perf_counter() - t
            nobs = {k: np.array(v, copy=True) for k, v in nobs.items()}  # the env reuses its buffers
            pairs.append((obs, nobs, a, first))
            first = False
            obs = nobs
            if term or trunc:
                break
    step_ms = stepping / len(pairs) * 1e3
    contract = env.unwrapped.sensor_contract()
    env.close()

    def per_step(odo) -> float:
        """Best of 3 rounds, ms per step."""
        best = float("inf")
        for _ in range(3):
            reset = getattr(odo, "reset", None)
            t = time.perf_counter()
            for src, tgt, a, start in pairs:
                if start and callable(reset):
                    reset()
                odo.predict(src, tgt, a)
            best = min(best, (time.perf_counter() - t) / len(pairs) * 1e3)
        return best

    dr = DeadReckoningOdometer()
    base_ms = per_step(dr)
    walls = ManhattanOdometer(dr, sensor_contract=contract)
    walls_ms = per_step(walls) - base_ms
    heading_ms = per_step(ManhattanOdometer(dr, sensor_contract=contract, planes=False)) - base_ms
    vo_ms = per_step(sb3_egonav.load_pretrained("noiseless"))
    print(f"env step (64x64 depth, val houses, expert): {step_ms:.3f} ms ({episode} episodes)")
    print(f"Manhattan correction (heading + planes): {walls_ms:.3f} ms/step = {walls_ms / step_ms:.3f} env steps")
    print(f"  heading only: {heading_ms:.3f} ms/step = {heading_ms / step_ms:.3f} env steps")
    print(f"bundled noiseless odometer predict: {vo_ms:.3f} ms/step; correction / odometer: {walls_ms / vo_ms:.3f}")
    print(f"frames with a heading correction: {walls.stats['corrected']} of {3 * len(pairs)}")


if __name__ == "__main__":
    main()
