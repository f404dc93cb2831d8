"""Fingerprint of the package's behaviour, to show that a restructuring changed nothing.

It records, through the public API only (so that the same script runs on an older checkout):

- the episodes, actions, true and estimated poses and metrics of the expert, the bundled
  ``gt_policy`` (GT and dead-reckoning localization), ``ego_policy`` with the noiseless odometer
  and ``ego_policy_noisy`` with the noisy odometer, plain and ``+manhattan``, on fixed ``val``
  episodes, and of the classic agent on a few of them;
- the arrays of the egomotion dataset shards collected for a fixed seed;
- the behaviour-cloning losses for a fixed seed.

Each part is reduced to a SHA-256 of its exact values (floats by their bytes), kept with a few
readable figures. Compare two checkouts on one machine::

    PYTHONPATH=/path/to/old/checkout python benchmarks/behaviour_fingerprint.py --out before.json
    python benchmarks/behaviour_fingerprint.py --out after.json --compare before.json

The exit status is 1 when a part differs.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import sys
import tempfile
from pathlib import Path
from typing import Any

import numpy as np


def _digest(values: Any) -> str:
    """SHA-256 of nested lists / arrays / numbers, floats compared bit for bit."""
    h = hashlib.sha256()

    def feed(v: Any) -> None:
        if isinstance(v, dict):
            for k in sorted(v):
                h.update(str(k).encode())
                feed(v[k])
        elif isinstance(v, (list, tuple)):
            h.update(b"[")
            for x in v:
                feed(x)
            h.update(b"]")
        elif isinstance(v, np.ndarray):
            h.update(str(v.dtype).encode() + str(v.shape).encode())
            h.update(np.ascontiguousarray(v).tobytes())
        elif isinstance(v, (float, np.floating)):
            h.update(np.float64(v).tobytes())
        elif v is None or isinstance(v, (bool, int, str, np.integer)):
            h.update(repr(v).encode())
        else:
            raise TypeError(f"cannot fingerprint {type(v).__name__}")

    feed(values)
    return h.hexdigest()


RUNS = [
    # name, agent, preset, localization, odometer, episodes
    ("expert", "expert", "habitat2019", "gt", None, 30),
    ("gt_policy", "pretrained:gt_policy", "habitat2019", "gt", None, 30),
    ("gt_policy_dead_reckoning", "pretrained:gt_policy", "noisy", "dead_reckoning", None, 30),
    ("ego_policy_noiseless", "pretrained:ego_policy", "habitat2019", "ego", "pretrained:noiseless", 30),
    ("ego_policy_noisy", "pretrained:ego_policy_noisy", "noisy", "ego", "pretrained:noisy", 30),
    ("ego_policy_noisy_manhattan", "pretrained:ego_policy_noisy", "noisy", "ego",
     "pretrained:noisy+manhattan", 30),
    ("classic", "classic", "noisy", "ego", "pretrained:noisy", 8),
]


def episodes_part(workers: int) -> dict[str, Any]:
    """The evaluated episodes of every run in :data:`RUNS`."""
    from sb3_egonav import evaluate

    out = {}
    for name, agent, preset, localization, odometer, n in RUNS:
        res = evaluate(agent, preset=preset, split="val", localization=localization, odometer=odometer,
                       n_episodes=n, seed=0, n_workers=workers, progress=False, n_boot=1)
        recs = [
            dict(episode_id=r.episode_id, seed=r.seed, actions=r.actions, trajectory=r.trajectory,
                 estimated=r.estimated_trajectory, metrics=r.metrics)
            for r in res.records
        ]
        out[name] = dict(sha256=_digest(recs), episodes=len(recs), steps=sum(len(r["actions"]) for r in recs),
                         spl=float(np.mean([r["metrics"]["spl"] for r in recs])))
        print(f"{name}: {out[name]}", flush=True)
    return out


def egomotion_part() -> dict[str, Any]:
    """The arrays of an egomotion dataset collected for a fixed seed (one process and two)."""
    from sb3_egonav.odometry import collect_egomotion

    out = {}
    for workers in (1, 2):
        with tempfile.TemporaryDirectory() as tmp:
            root = collect_egomotion(tmp, preset="noisy", split="train", pairs_per_scene=40, n_workers=workers,
                                     seed=5, scenes=2, shard_size=25, progress=False)
            arrays = {}
            for shard in sorted(Path(root).rglob("*.npz")):
                with np.load(shard) as z:
                    arrays[str(shard.relative_to(root))] = {k: z[k] for k in sorted(z.files)}
            out[f"workers{workers}"] = dict(sha256=_digest(arrays), shards=len(arrays))
        print(f"egomotion workers={workers}: {out[f'workers{workers}']}", flush=True)
    return out


def bc_part() -> dict[str, Any]:
    """Behaviour-cloning losses for a fixed seed (tiny split, GT localization)."""
    from stable_baselines3.common.vec_env import DummyVecEnv

    from sb3_egonav import make_env
    from sb3_egonav.policies import FastRecurrentPPO, behaviour_cloning

    kw = dict(split="tiny", seed=0, height=32, width=32)
    env = DummyVecEnv([lambda: make_env(**kw)])
    model = FastRecurrentPPO("EgoNavLstmPolicy", env, seed=0, policy_kwargs=dict(lstm_hidden_size=32))
    res = behaviour_cloning(model, lambda: make_env(**kw), n_episodes=6, epochs=3, dagger_iters=1,
                            dagger_episodes=2, seed=0)
    env.close()
    params = {k: v.detach().cpu().numpy() for k, v in model.policy.state_dict().items()}
    out = dict(losses=[float(x) for x in res.losses], sha256=_digest([res.losses, res.n_steps, params]),
               n_steps=res.n_steps, accuracy=float(res.accuracy))
    print(f"bc: {out}", flush=True)
    return out


def compare(a: dict[str, Any], b: dict[str, Any]) -> list[str]:
    """The parts whose digests differ between two fingerprints."""
    diffs = []
    for section in sorted(set(a) | set(b)):
        for name in sorted(set(a.get(section, {})) | set(b.get(section, {}))):
            x, y = a.get(section, {}).get(name), b.get(section, {}).get(name)
            if section == "bc" and name != "sha256":
                continue
            dx = x.get("sha256") if isinstance(x, dict) else x
            dy = y.get("sha256") if isinstance(y, dict) else y
            if dx != dy:
                diffs.append(f"{section}/{name}: {x} != {y}")
    return diffs


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--out", required=True, help="where to write this checkout's fingerprint (JSON)")
    ap.add_argument("--compare", help="a fingerprint to compare with (exit status 1 where they differ)")
    ap.add_argument("--workers", type=int, default=2, help="evaluation worker processes")
    ap.add_argument("--parts", default="episodes,egomotion,bc", help="comma-separated parts to run")
    args = ap.parse_args()
    import sb3_egonav

    print(f"sb3_egonav from {Path(sb3_egonav.__file__).parent}", flush=True)
    parts = args.parts.split(",")
    fp: dict[str, Any] = {}
    if "episodes" in parts:
        fp["episodes"] = episodes_part(args.workers)
    if "egomotion" in parts:
        fp["egomotion"] = egomotion_part()
    if "bc" in parts:
        fp["bc"] = {"sha256": bc_part()["sha256"]}
    Path(args.out).write_text(json.dumps(fp, indent=1, sort_keys=True))
    if args.compare:
        other = json.loads(Path(args.compare).read_text())
        other = {k: v for k, v in other.items() if k in fp}
        diffs = compare(other, fp)
        print("\n".join(diffs) if diffs else "identical: every part has the same fingerprint")
        return 1 if diffs else 0
    return 0


if __name__ == "__main__":
    sys.exit(main())
