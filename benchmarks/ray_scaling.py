"""Evaluation on Ray actors against the local worker processes, in one run on one machine.

Times ``evaluate(gt_policy)`` on the first ``--episodes`` ``val`` episodes with the local backend
(2 processes) and the Ray backend (1 and 2 actors of a local Ray instance), checks that the
records are the same, and prints the ratios:

* Ray, 2 actors against Ray, 1 actor (the issue's target: >= 1.7x);
* Ray, 2 actors against the local 2-process backend (target: within 10 %).

With ``--train-timesteps N`` it also trains ``FastRecurrentPPO`` (the paper's PPO settings) for
``N`` steps on ``--n-envs`` envs in 2 workers, with the local ``BatchedVecEnv`` and with
``RayVecEnv``, and prints the training steps/s of each (target: Ray within 15 %)::

    python benchmarks/ray_scaling.py --episodes 200 --train-timesteps 2048

Ray's start-up (the local instance) is outside the timings; each actor's start-up (importing the
package and loading the policy) is inside, as it is for the local processes.
"""

from __future__ import annotations

import argparse
import time

from sb3_egonav.envs.ray_vec_env import connect
from sb3_egonav.evaluation import evaluate


def _timed(**kw: object) -> tuple[float, list]:
    t0 = time.perf_counter()
    res = evaluate("pretrained:gt_policy", split="val", progress=False, n_boot=1, **kw)
    return time.perf_counter() - t0, [r.to_dict() for r in res.records]


def _train_steps_per_s(vec_env_cls: str, n_envs: int, timesteps: int) -> float:
    from sb3_egonav import make_vec_env
    from sb3_egonav.policies import FastRecurrentPPO, paper_ppo_kwargs

    venv = make_vec_env(n_envs, "habitat2019", "train", seed=0, vec_env_cls=vec_env_cls, workers=2)
    try:
        n_steps = 128
        model = FastRecurrentPPO("EgoNavLstmPolicy", venv, seed=0, device="cpu", **paper_ppo_kwargs(n_envs, n_steps))
        model.learn(n_steps * n_envs)  # warm-up: the workers' first steps, torch's first calls
        t0 = time.perf_counter()
        model.learn(timesteps, reset_num_timesteps=False)
        return timesteps / (time.perf_counter() - t0)
    finally:
        venv.close()


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--episodes", type=int, default=200)
    ap.add_argument("--train-timesteps", type=int, default=0, help="also time training this many steps")
    ap.add_argument("--n-envs", type=int, default=4, help="envs of the training comparison")
    args = ap.parse_args()
    ray = connect(num_cpus=2)
    n = args.episodes
    local2, rec_local = _timed(n_episodes=n, n_workers=2)
    ray1, rec_ray1 = _timed(n_episodes=n, n_workers=1, backend="ray")
    ray2, rec_ray2 = _timed(n_episodes=n, n_workers=2, backend="ray")
    train = {k: _train_steps_per_s(k, args.n_envs, args.train_timesteps) for k in ("batched", "ray")} \
        if args.train_timesteps else {}
    ray.shutdown()
    assert rec_ray1 == rec_local and rec_ray2 == rec_local, "the backends disagree on the records"
    print(f"{n} val episodes, gt_policy: local 2 processes {local2:.1f} s, Ray 1 actor {ray1:.1f} s, "
          f"Ray 2 actors {ray2:.1f} s (same records)")
    print(f"Ray 2 actors vs 1: {ray1 / ray2:.2f}x (target >= 1.7x); "
          f"Ray 2 actors vs local 2 processes: {ray2 / local2:.2f} of its time (target <= 1.10)")
    if train:
        print(f"training, {args.n_envs} envs in 2 workers: BatchedVecEnv {train['batched']:.1f} steps/s, "
              f"RayVecEnv {train['ray']:.1f} steps/s: {train['ray'] / train['batched']:.2f}x (target >= 0.85)")


if __name__ == "__main__":
    main()
