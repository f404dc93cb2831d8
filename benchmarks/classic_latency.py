"""Decision time of the classic baseline per step, and (optionally) its navigation metrics.

Latency: plays a few ``val`` episodes of the ``habitat2019`` preset (64x64 depth, ground-truth
localization) on one core and times each ``ClassicAgent.predict`` call (mapping + planning +
control) and, separately, the mapping alone; prints them together with the env step measured in
the same run and their ratio (target: at most 10 ms per decision at 64x64).

Metrics (``--evaluate``): success, SPL, SoftSPL and distance to goal on the first
``--episodes`` episodes of a split for each requested preset and localization source, run with
:func:`sb3_egonav.evaluation.evaluate`. ``geometric`` is ego-localization with the
:class:`~sb3_egonav.agents.classic.GeometricOdometer` (needs ``small_gicp``); ``ego`` needs
``--odometer`` (a checkpoint path).

Usage::

    python benchmarks/classic_latency.py                       # latency only
    python benchmarks/classic_latency.py --evaluate --episodes 200 \\
        --presets habitat2019 noisy --localizations gt dead_reckoning geometric
"""

from __future__ import annotations

import os

os.environ.setdefault("OMP_NUM_THREADS", "1")
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
os.environ.setdefault("MKL_NUM_THREADS", "1")

import argparse  # noqa: E402
import functools  # noqa: E402
import statistics  # noqa: E402
import time  # noqa: E402
from typing import Any  # noqa: E402

import numpy as np  # noqa: E402


def _pin_one_core() -> None:
    """Restrict this process to one CPU core where the OS allows it."""
    if hasattr(os, "sched_setaffinity"):
        try:
            os.sched_setaffinity(0, {min(os.sched_getaffinity(0))})
        except OSError:
            pass


def measure_latency(
    n_episodes: int, width: int, height: int, preset: str, seed: int
) -> dict[str, float]:
    """Per-step timings (milliseconds) of the agent's decision, its mapping and the env step."""
    import sb3_egonav
    from sb3_egonav.agents.classic import ClassicAgent, ObstacleMapper

    env = sb3_egonav.make_env(
        preset, "val", localization="gt", expose_pose=True, seed=seed, width=width, height=height
    )
    agent = ClassicAgent.from_env(env, seed=seed)
    shadow = ObstacleMapper(**agent.mapper_config)  # the mapping alone, on the same frames
    decide, mapping, env_step = [], [], []
    steps_total = 0
    for ep in range(n_episodes):
        obs, _ = env.reset(seed=seed + ep)
        shadow.reset()
        for t in range(500):
            t0 = time.perf_counter()
            action, _ = agent.predict(obs, episode_start=t == 0)
            t1 = time.perf_counter()
            shadow.update(obs["depth"], obs["pose_estimate"])
            t2 = time.perf_counter()
            obs, _, term, trunc, _ = env.step(int(action))
            t3 = time.perf_counter()
            decide.append(t1 - t0)
            mapping.append(t2 - t1)
            env_step.append(t3 - t2)
            steps_total += 1
            if term or trunc:
                break
    env.close()
    ms = 1e3
    return {
        "steps": float(steps_total),
        "decision_mean_ms": ms * statistics.fmean(decide),
        "decision_median_ms": ms * statistics.median(decide),
        "decision_p95_ms": ms * float(np.quantile(decide, 0.95)),
        "mapping_mean_ms": ms * statistics.fmean(mapping),
        "env_step_mean_ms": ms * statistics.fmean(env_step),
        "ratio_decision_to_env_step": statistics.fmean(decide) / statistics.fmean(env_step),
    }


def run_metrics(
    presets: list[str],
    localizations: list[str],
    n_episodes: int,
    split: str,
    odometer: str | None,
    n_workers: int,
) -> list[dict[str, Any]]:
    """Success / SPL / SoftSPL / distance to goal per preset and localization source."""
    from sb3_egonav.agents.classic import ClassicAgent, GeometricOdometer
    from sb3_egonav.evaluation import evaluate

    rows = []
    for preset in presets:
        for loc in localizations:
            kind, odo = loc, None
            if loc == "geometric":
                import sb3_egonav

                probe = sb3_egonav.make_env(preset, split, localization="gt")
                kind, odo = "ego", GeometricOdometer.from_env(probe)
                probe.close()
            elif loc == "ego":
                if odometer is None:
                    print(f"skipping {preset}/ego: pass --odometer CHECKPOINT")
                    continue
                odo = odometer
            t0 = time.perf_counter()
            res = evaluate(
                functools.partial(ClassicAgent.from_env),
                preset=preset,
                split=split,
                localization=kind,
                odometer=odo,
                n_episodes=n_episodes,
                n_workers=n_workers,
                progress=False,
                agent_name="classic",
                env_kwargs={"expose_pose": True},
                record_shortest_path=False,
            )
            agg = res.aggregate
            row = {"preset": preset, "localization": loc, "n": n_episodes,
                   "seconds": time.perf_counter() - t0}  # fmt: skip
            for key in ("success", "spl", "softspl", "distance_to_goal"):
                row[key] = agg[key]["mean"]
                row[key + "_ci"] = (agg[key]["low"], agg[key]["high"])
            rows.append(row)
            print(
                f"{preset:12s} {loc:15s} n={n_episodes:4d} success {row['success']:.3f} "
                f"SPL {row['spl']:.3f} SoftSPL {row['softspl']:.3f} "
                f"d_T {row['distance_to_goal']:.3f} m  ({row['seconds']:.0f} s)",
                flush=True,
            )
    return rows


def main() -> None:
    """Command line entry point."""
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--episodes", type=int, default=None,
                        help="episodes (latency default 5, --evaluate default 100)")  # fmt: skip
    parser.add_argument("--width", type=int, default=64)
    parser.add_argument("--height", type=int, default=64)
    parser.add_argument("--preset", default="habitat2019", help="preset of the latency run")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--evaluate", action="store_true", help="also measure navigation metrics")
    parser.add_argument("--presets", nargs="+", default=["habitat2019"])
    parser.add_argument("--localizations", nargs="+", default=["gt"],
                        choices=["gt", "none", "dead_reckoning", "ego", "geometric"])  # fmt: skip
    parser.add_argument("--split", default="val")
    parser.add_argument("--odometer", default=None, help="checkpoint for --localizations ego")
    parser.add_argument("--workers", type=int, default=1)
    parser.add_argument("--skip-latency", action="store_true")
    args = parser.parse_args()
    if not args.skip_latency:
        _pin_one_core()
        n = args.episodes if args.episodes is not None else 5
        res = measure_latency(n, args.width, args.height, args.preset, args.seed)
        print(f"classic agent, {args.preset} {args.width}x{args.height}, {int(res['steps'])} steps, one core")
        print(f"  decision (map+plan+control): mean {res['decision_mean_ms']:.2f} ms, "
              f"median {res['decision_median_ms']:.2f} ms, p95 {res['decision_p95_ms']:.2f} ms")  # fmt: skip
        print(f"  mapping alone:               mean {res['mapping_mean_ms']:.2f} ms")
        print(f"  env step (same run):         mean {res['env_step_mean_ms']:.2f} ms")
        print(f"  ratio decision / env step:   {res['ratio_decision_to_env_step']:.2f}")
        print(f"  target <= 10 ms: {'met' if res['decision_mean_ms'] <= 10.0 else 'NOT met'}")
    if args.evaluate:
        n = args.episodes if args.episodes is not None else 100
        run_metrics(args.presets, args.localizations, n, args.split, args.odometer, args.workers)


if __name__ == "__main__":
    main()
