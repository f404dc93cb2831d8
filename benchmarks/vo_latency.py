"""Visual-odometry inference latency, as a ratio to one env step measured in the same run.

Measures, on one CPU thread:

* ``PaperVO`` at 64x64 (action-conditioned, as trained by default), batch 1, through
  ``Odometer.predict`` (the call ``EgoLocalization`` makes every step): ms per pair;
* one env step (random motion actions in a ``val`` house, 64x64 depth): ms per step;
* batch throughput: pairs per second at batch 64 (``Odometer.predict_batch``);
* the geometric-input ``PaperVO`` (``train-odometer --geometric-inputs``: the nominal-motion warp
  and ``--iterations`` refinement passes, flip-averaged, as bundled), batch 1 and 64;
* batch 1 through the frozen TorchScript trace ``Odometer.predict`` uses by default against the
  eager network (``trace=False``), interleaved, as a ratio.

Run: ``python benchmarks/vo_latency.py [--pairs 2000] [--steps 500] [--iterations 6]``.
"""

from __future__ import annotations

import argparse
import time

import numpy as np
import torch

import sb3_egonav
from sb3_egonav.odometry.models import build_model, default_model_config
from sb3_egonav.odometry.odometer import Odometer


def _odometer(size: int, iterations: int = 0, flip_average: bool = False) -> Odometer:
    extra = {}
    if iterations:
        extra = {"iterations": iterations, "geometry": {
            "hfov": 90.0, "camera_height": 1.25, "camera_tilt": 0.0, "min_depth": 0.0,
            "max_depth": 10.0, "forward_step": 0.25, "turn_angle": 10.0}}
    cfg = default_model_config("paper", size, size, action_conditioning=True, **extra)
    contract = {"width": size, "height": size, "hfov": 90.0, "camera_height": 1.25,
                "camera_tilt": 0.0, "min_depth": 0.0, "max_depth": 10.0, "channels": "depth",
                "action_conditioning": True}
    return Odometer(build_model(cfg), cfg, contract, [0.1, 0.01, 1e-4, 0.1], flip_average=flip_average)


def main() -> None:
    """Run the benchmark and print the figures."""
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--pairs", type=int, default=2000)
    p.add_argument("--steps", type=int, default=500)
    p.add_argument("--size", type=int, default=64)
    p.add_argument("--iterations", type=int, default=6, help="passes of the geometric-input model")
    args = p.parse_args()
    torch.set_num_threads(1)
    rng = np.random.default_rng(0)
    a = rng.random((1, args.size, args.size), dtype=np.float32)
    b = rng.random((1, args.size, args.size), dtype=np.float32)

    def latency(odo: Odometer, pairs: int) -> float:
        """ms per pair of ``odo.predict`` at batch 1."""
        for _ in range(50):
            odo.predict(a, b, 1)
        t = time.perf_counter()
        for i in range(pairs):
            odo.predict(a, b, 1 + i % 3)
        return (time.perf_counter() - t) / pairs * 1e3

    odo = _odometer(args.size)
    geo = _odometer(args.size, args.iterations, flip_average=True)  # as bundled
    vo_ms = latency(odo, args.pairs)
    geo_ms = latency(geo, max(args.pairs // 4, 50))
    # traced (default) against eager, same weights, alternating rounds; best round of each
    eager_odo, eager_geo = _odometer(args.size), _odometer(args.size, args.iterations, flip_average=True)
    eager_odo.model.load_state_dict(odo.model.state_dict())
    eager_geo.model.load_state_dict(geo.model.state_dict())
    eager_odo.trace = eager_geo.trace = False
    rounds: dict[str, list[float]] = {"odo": [], "eager_odo": [], "geo": [], "eager_geo": []}
    for _ in range(5):
        rounds["odo"].append(latency(odo, args.pairs // 5))
        rounds["eager_odo"].append(latency(eager_odo, args.pairs // 5))
        rounds["geo"].append(latency(geo, max(args.pairs // 20, 20)))
        rounds["eager_geo"].append(latency(eager_geo, max(args.pairs // 20, 20)))
    best = {k: min(v) for k, v in rounds.items()}

    env = sb3_egonav.make_env("habitat2019", "val", width=args.size, height=args.size)
    env.reset(seed=0)
    env.action_space.seed(0)
    for _ in range(20):
        env.step(int(rng.integers(1, 4)))
    t = time.perf_counter()
    n = 0
    while n < args.steps:
        _o, _r, term, trunc, _i = env.step(int(rng.integers(1, 4)))
        n += 1
        if term or trunc:
            env.reset()
    step_ms = (time.perf_counter() - t) / n * 1e3
    env.close()

    bs = 64
    da = rng.random((bs, 1, args.size, args.size), dtype=np.float32)
    db = rng.random((bs, 1, args.size, args.size), dtype=np.float32)
    acts = rng.integers(1, 4, bs)

    def throughput(odo: Odometer, reps: int) -> float:
        odo.predict_batch(da, db, acts)
        t = time.perf_counter()
        for _ in range(reps):
            odo.predict_batch(da, db, acts)
        return reps * bs / (time.perf_counter() - t)

    pairs_per_s = throughput(odo, 30)
    geo_pairs_per_s = throughput(geo, 8)

    print(f"PaperVO {args.size}x{args.size}, 1 thread, batch 1: {vo_ms:.3f} ms/pair")
    print(f"env step ({args.size}x{args.size} depth, val house, random actions): {step_ms:.3f} ms")
    print(f"VO / env step: {vo_ms / step_ms:.3f}")
    print(f"batch {bs} throughput: {pairs_per_s:.0f} pairs/s")
    print(
        f"geometric-input PaperVO, {args.iterations} passes, flip-averaged, batch 1: {geo_ms:.3f} ms/pair "
        f"({geo_ms / step_ms:.3f} env steps); batch {bs}: {geo_pairs_per_s:.0f} pairs/s"
    )
    print(
        f"batch 1, traced / eager (best of 5 alternating rounds): PaperVO {best['odo']:.3f} / "
        f"{best['eager_odo']:.3f} ms = {best['odo'] / best['eager_odo']:.2f}; geometric "
        f"{best['geo']:.3f} / {best['eager_geo']:.3f} ms = {best['geo'] / best['eager_geo']:.2f}"
    )


if __name__ == "__main__":
    main()
