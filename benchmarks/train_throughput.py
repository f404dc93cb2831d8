"""Training throughput: stock RecurrentPPO against the fast path, GT and ego, and the compute bound.

Every row trains the same network (``EgoNavLstmPolicy``: the paper's CNN, a 256-unit LSTM) with
the same PPO hyper-parameters (the paper's: n_steps 128, 4 epochs, 2 minibatches) on the same
real env at the same number of envs, and the script prints env steps per second end to end, the
time in the rollout phase (acting and env steps) and in the PPO updates, and ratios against the
stock row:

* ``stock``: sb3-contrib's ``RecurrentPPO`` (its own LSTM loop) with SB3's ``SubprocVecEnv``;
* ``fast GT``: ``FastRecurrentPPO`` (packed LSTM over the real steps of each minibatch, the
  updates on ``--update-threads`` threads, pipelined rollouts: acting for one worker's envs
  while the other steps) with ``BatchedVecEnv`` workers, GT localization; ``--unpipelined``
  adds the same row with the pipelining off;
* ``fast ego``: the same with the bundled noisy odometer in the loop at the vector level
  (``VecLocalization``: one batched network call per vector step);
* ``fast ego, per env`` (``--per-env-ego``): the odometer inside each env worker instead
  (pipelined; the vector-level row is not: its odometer needs every env's frame).

It then measures, in the same run, the compute bound
``bound = workers / (t_env + t_act + E * t_upd)`` (``benchmarks/vec_env_throughput.py`` defines
its parts: one env step in this process, the plain policy's acting cost per env at ``--n-envs``,
one eager float32 forward + backward + Adam step per sample on one thread, E epochs) and prints
each row's share of it, with the machine's load before and after::

    python benchmarks/train_throughput.py --n-envs 16 --timesteps 8192 --warmup-rollouts 2
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import torch as th

sys.path.insert(0, str(Path(__file__).resolve().parent))
from vec_env_throughput import _load, _policy, measure_t_act, measure_t_env, measure_t_upd  # noqa: E402


def _timed(model: Any) -> dict[str, float]:
    """Wrap the model's rollout and train phases with timers; returns the accumulating dict."""
    times = {"rollout": 0.0, "train": 0.0}
    collect, train = model.collect_rollouts, model.train

    def timed_collect(*args: Any, **kwargs: Any) -> Any:
        t = time.perf_counter()
        out = collect(*args, **kwargs)
        times["rollout"] += time.perf_counter() - t
        return out

    def timed_train() -> None:
        t = time.perf_counter()
        train()
        times["train"] += time.perf_counter() - t

    model.collect_rollouts, model.train = timed_collect, timed_train
    return times


def _rows(args: argparse.Namespace) -> list[tuple[str, Callable[[], Any], Callable[[Any], Any]]]:
    """``(name, build the vec env, build the model)`` of each row."""
    from sb3_contrib import RecurrentPPO

    from sb3_egonav.make import make_vec_env
    from sb3_egonav.policies import EgoNavLstmPolicy, FastRecurrentPPO, paper_ppo_kwargs

    env = dict(n_envs=args.n_envs, preset=args.preset, split=args.split, seed=0, width=args.width,
               height=args.height)
    ego = dict(localization="ego", odometer=args.odometer)
    ppo = dict(seed=0, device=args.device, **paper_ppo_kwargs(args.n_envs, args.n_steps))
    lstm = dict(lstm_hidden_size=args.lstm_hidden)

    def stock(venv: Any) -> Any:
        return RecurrentPPO(EgoNavLstmPolicy, venv, policy_kwargs=dict(fast_lstm=False, **lstm), **ppo)

    def fast(venv: Any, pipelined: bool = True) -> Any:
        return FastRecurrentPPO(EgoNavLstmPolicy, venv, policy_kwargs=lstm, update_threads=args.update_threads,
                                pipelined_rollouts=pipelined, **ppo)

    batched = dict(vec_env_cls="batched", workers=args.workers)
    rows = [
        ("stock RecurrentPPO, SubprocVecEnv, GT", lambda: make_vec_env(vec_env_cls="subproc", **env), stock),
        ("fast, BatchedVecEnv, GT", lambda: make_vec_env(**batched, **env), fast),
        ("fast, BatchedVecEnv, ego (vector level)",
         lambda: _threaded(make_vec_env(**batched, **env, **ego, vec_localization=True), args.update_threads), fast),
    ]
    if args.unpipelined:
        rows.insert(2, ("fast, BatchedVecEnv, GT, not pipelined", lambda: make_vec_env(**batched, **env),
                        lambda venv: fast(venv, pipelined=False)))
    if args.per_env_ego:
        rows.append(("fast, BatchedVecEnv, ego (per env)", lambda: make_vec_env(**batched, **env, **ego), fast))
    if args.skip_stock:
        rows = rows[1:]
    return rows


def _threaded(venv: Any, threads: int) -> Any:
    """The vector-level odometer on ``threads`` threads (it runs while the workers wait)."""
    venv.threads = threads
    return venv


def _bound(args: argparse.Namespace, workers: int) -> tuple[float, dict[str, float]]:
    """The compute bound of this run's shapes and its parts (seconds)."""
    from sb3_egonav.make import make_env

    env_kwargs = dict(preset=args.preset, split=args.split, width=args.width, height=args.height)
    probe = make_env(**env_kwargs)
    policy = _policy(probe.observation_space, probe.action_space, args.lstm_hidden)
    probe.close()
    threads = th.get_num_threads()
    th.set_num_threads(1)
    try:
        parts = {"t_env": measure_t_env(env_kwargs, steps=400), "t_act": measure_t_act(policy, args.n_envs),
                 "t_upd": measure_t_upd(policy, args.n_envs, args.n_steps)}
    finally:
        th.set_num_threads(threads)
    return workers / (parts["t_env"] + parts["t_act"] + 4 * parts["t_upd"]), parts


def main() -> None:
    """Run the benchmark and print the table."""
    from sb3_egonav.envs.batched import check_workers, usable_cores

    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--timesteps", type=int, default=4096)
    p.add_argument("--n-envs", type=int, default=8)
    p.add_argument("--n-steps", type=int, default=128)
    p.add_argument("--width", type=int, default=64)
    p.add_argument("--height", type=int, default=64)
    p.add_argument("--preset", default="noisy")
    p.add_argument("--split", default="train")
    p.add_argument("--odometer", default="pretrained:noisy", help="the ego rows' odometer")
    p.add_argument("--workers", type=int, default=None, help="BatchedVecEnv workers (default: the cores)")
    p.add_argument("--update-threads", type=int, default=None, help="PPO update threads (default: the cores)")
    p.add_argument("--lstm-hidden", type=int, default=256)
    p.add_argument("--device", default="cpu")
    p.add_argument("--per-env-ego", action="store_true", help="also the odometer inside each env worker")
    p.add_argument("--unpipelined", action="store_true",
                   help="also the GT row with pipelined rollouts off (acting waits for every worker)")
    p.add_argument("--skip-stock", action="store_true", help="leave out the (slow) stock row")
    p.add_argument("--warmup-rollouts", type=int, default=0,
                   help="rollouts (and updates) of each row before the timed steps: a new env process builds "
                   "each house's navigation geometry the first time it meets it (about 40 ms a house)")
    args = p.parse_args()
    cores = usable_cores()
    args.workers = check_workers(args.n_envs, args.workers or min(cores, args.n_envs))
    args.update_threads = args.update_threads or cores
    th.set_num_threads(1)
    print(f"env {args.preset}/{args.split} {args.width}x{args.height}, {args.n_envs} envs, {args.workers} "
          f"workers, {cores} usable cores, n_steps {args.n_steps}, 4 epochs, 2 minibatches, "
          f"{args.timesteps} timed steps after {args.warmup_rollouts} warm-up rollouts, update threads "
          f"{args.update_threads}, device {args.device}")
    print(_load())
    results = []
    for name, make, build in _rows(args):
        venv = make()
        try:
            model = build(venv)
            if args.warmup_rollouts:  # not timed: the workers' scene caches, the kernels' first calls
                model.learn(args.warmup_rollouts * args.n_steps * args.n_envs)
            times = _timed(model)
            start, t = model.num_timesteps, time.perf_counter()
            model.learn(args.timesteps, reset_num_timesteps=False)
            total = time.perf_counter() - t
        finally:
            venv.close()
        results.append((name, (model.num_timesteps - start) / total, times["rollout"], times["train"]))
        print(f"  {name}: {results[-1][1]:.1f} steps/s ({_load()})", flush=True)
    bound, parts = _bound(args, args.workers)
    print(f"\ncompute bound {bound:.0f} steps/s = {args.workers} / (t_env {parts['t_env'] * 1e3:.2f} + t_act "
          f"{parts['t_act'] * 1e3:.2f} + 4 x t_upd {parts['t_upd'] * 1e3:.3f}) ms")
    ref = results[0]
    print(f"\n{'variant':42s} {'steps/s':>8s} {'rollout s':>10s} {'update s':>9s} {'x first':>8s} "
          f"{'of bound':>8s}")
    for name, sps, roll, train in results:
        print(f"{name:42s} {sps:8.1f} {roll:10.2f} {train:9.2f} {sps / ref[1]:8.2f} {sps / bound:8.0%}")
    gt = [r for r in results if r[0].endswith("GT") and r[0].startswith("fast")]
    for name, sps, *_ in results:
        if "ego" in name and gt:
            print(f"{name}: {sps / gt[0][1]:.0%} of the fast GT row's steps/s")
    print(f"\n{_load()}, pid {os.getpid()}")


if __name__ == "__main__":
    main()
