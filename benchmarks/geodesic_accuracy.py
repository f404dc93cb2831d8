"""Geodesic distances against an independent exact planner (the tests' shapely reference).

For every episode of the chosen splits: the stored geodesic distance of the current (version 2)
and the older (version 1) episode files against the reference shortest path of the disc, the
geodesic / euclidean ratio by the reference, and, along the expert's walk in a subset of
episodes, ``info["distance_to_goal"]`` at every step against the reference.

    python benchmarks/geodesic_accuracy.py --splits val test --steps-episodes 40
"""

from __future__ import annotations

import argparse
import math
import os
import sys
import time

import numpy as np

sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), ".."))

import sb3_egonav  # noqa: E402
from sb3_egonav.agents.expert import ShortestPathExpert  # noqa: E402
from sb3_egonav.scenes import get_scene  # noqa: E402
from sb3_egonav.tasks.splits import split_episodes  # noqa: E402
from tests.sim.reference_planner import ReferencePlanner  # noqa: E402


def _pct(x: np.ndarray) -> str:
    x = 100.0 * np.asarray(x)
    return (f"median {np.median(x):+.3f} %, p95 {np.percentile(x, 95):+.3f} %, "
            f"max {x.max():+.3f} %, min {x.min():+.3f} %")


def _split_report(split: str, steps_episodes: int, stored: bool = True) -> None:
    t0 = time.time()
    eps = split_episodes(split)
    old = {e.episode_id: e for e in split_episodes(split, version=1)}
    refs: dict[str, ReferencePlanner] = {}
    err_new, err_old, ratio = [], [], []
    for e in eps if stored else ():
        ref = refs.get(e.scene_id) or refs.setdefault(e.scene_id, ReferencePlanner(get_scene(e.scene_id), 0.1))
        d = ref.distance(e.start, e.goal)
        err_new.append(e.geodesic_distance / d - 1.0)
        ratio.append(d / e.euclidean_distance)
        o = old.get(e.episode_id)
        if o is not None:
            d_old = ref.distance(o.start, o.goal)
            if math.isfinite(d_old):
                err_old.append(o.geodesic_distance / d_old - 1.0)
    if stored:
        _stored_report(split, eps, refs, err_new, err_old, ratio, time.time() - t0)
    if steps_episodes > 0:
        _steps_report(split, eps, refs, steps_episodes)


def _stored_report(split, eps, refs, err_new, err_old, ratio, seconds) -> None:
    ratio = np.asarray(ratio)
    worst = np.argsort(err_new)[::-1][:3]
    print(f"{split}: {len(eps)} episodes, {len(refs)} scenes ({seconds:.0f} s)")
    print(f"  version 2 stored geodesic vs reference: {_pct(err_new)}; the longest: "
          + ", ".join(f"{eps[i].episode_id} {100 * err_new[i]:+.3f} %" for i in worst))
    print(f"  version 1 stored geodesic vs reference: {_pct(err_old)} ({len(err_old)} episodes)")
    print(f"  reference geodesic / euclidean < 1.1: {(ratio < 1.1).mean():.3f} of episodes "
          f"(min {ratio.min():.3f}); geodesic in [{min(e.geodesic_distance for e in eps):.2f}, "
          f"{max(e.geodesic_distance for e in eps):.2f}] m")


def _steps_report(split, eps, refs, steps_episodes: int) -> None:
    env = sb3_egonav.make_env("habitat2019", split, width=16, height=16)
    expert = ShortestPathExpert(env)
    errs, outside = [], 0
    stride = max(1, len(eps) // steps_episodes)
    for i in range(0, len(eps), stride)[:steps_episodes]:
        _, info = env.reset(options={"episode_index": i})
        sid = eps[i].scene_id
        ref = refs.get(sid) or refs.setdefault(sid, ReferencePlanner(get_scene(sid), 0.1))
        done = False
        while True:
            d_ref = ref.distance(info["pose"][:2], eps[i].goal)
            if not math.isfinite(d_ref):  # in contact: a hair outside the reference's polygon
                outside += 1
            elif d_ref > 0.05:
                errs.append(info["distance_to_goal"] / d_ref - 1.0)
            if done:
                break
            _, _, term, trunc, info = env.step(expert.act())
            done = term or trunc
    env.close()
    print(f"  distance_to_goal at every expert step ({len(errs)} steps, {steps_episodes} episodes) "
          f"vs reference: {_pct(errs)}; {outside} steps in contact outside the reference's "
          "free polygon (not compared)")


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--splits", nargs="+", default=["val", "test"])
    p.add_argument("--steps-episodes", type=int, default=40, help="episodes walked by the expert per split")
    p.add_argument("--steps-only", action="store_true", help="skip the stored distances")
    args = p.parse_args()
    for split in args.splits:
        _split_report(split, args.steps_episodes, stored=not args.steps_only)


if __name__ == "__main__":
    main()
