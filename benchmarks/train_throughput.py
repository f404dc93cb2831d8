"""Training throughput: stock RecurrentPPO vs this package's fast path vs plain PPO.

All three train the same network (EgoNavExtractor; an LSTM for the recurrent two) on the same
envs with the same PPO settings (the paper's: n_steps 128, 4 epochs, 2 minibatches), and the
script prints environment steps per second overall and the time spent in the rollout phase
(acting) and in the train() phase (PPO updates) separately, with ratios against stock. The fast
path collects rollouts with oneDNN off (``FastRecurrentPPO.rollouts_without_onednn``); a fourth
row collects them with oneDNN on, for comparison::

    python benchmarks/train_throughput.py --timesteps 2048 --width 64 --height 64

``--vec-env batched`` runs the envs in :class:`~sb3_egonav.envs.batched.BatchedVecEnv` workers;
``benchmarks/vec_env_throughput.py`` compares the vector envs and prints the compute bound.

Use ``--fake`` to run on a synthetic env with the same observation space (no simulator).
"""

from __future__ import annotations

import argparse
import time
from collections.abc import Callable
from typing import Any

import torch as th
from sb3_contrib import RecurrentPPO
from stable_baselines3 import PPO
from stable_baselines3.common.vec_env import DummyVecEnv, VecEnv

from sb3_egonav.policies import EgoNavExtractor, EgoNavLstmPolicy, FastRecurrentPPO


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


def _onednn_rollouts(model: FastRecurrentPPO) -> FastRecurrentPPO:
    """The fast path with rollouts collected with oneDNN on (as before it was switched off)."""
    model.rollouts_without_onednn = False
    return model


def _make_envs(args: argparse.Namespace) -> Callable[[], VecEnv]:
    if args.fake:
        import pathlib
        import sys

        sys.path.insert(0, str(pathlib.Path(__file__).resolve().parents[1]))
        from tests.policies.fakes import FakePointNavEnv

        def fake() -> VecEnv:
            return DummyVecEnv(
                [lambda: FakePointNavEnv(args.width, args.height, max_steps=60)] * args.n_envs
            )

        return fake

    def real() -> VecEnv:
        from sb3_egonav.make import make_vec_env

        extra = {"workers": args.workers} if args.vec_env == "batched" else {}
        return make_vec_env(
            args.n_envs, args.preset, args.split, seed=0, vec_env_cls=args.vec_env,
            width=args.width, height=args.height, **extra,
        )

    return real


def main() -> None:
    """Run the benchmark and print the table."""
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--timesteps", type=int, default=2048)
    p.add_argument("--n-envs", type=int, default=2)
    p.add_argument("--n-steps", type=int, default=128)
    p.add_argument("--width", type=int, default=64)
    p.add_argument("--height", type=int, default=64)
    p.add_argument("--preset", default="habitat2019")
    p.add_argument("--split", default="train")
    p.add_argument("--vec-env", default="dummy", choices=("dummy", "subproc", "batched"))
    p.add_argument("--workers", type=int, default=None, help="with --vec-env batched (default: the cores)")
    p.add_argument("--lstm-hidden", type=int, default=256)
    p.add_argument("--threads", type=int, default=1)
    p.add_argument("--device", default="cpu")
    p.add_argument("--fake", action="store_true", help="synthetic env with the same spaces")
    args = p.parse_args()
    th.set_num_threads(args.threads)
    make = _make_envs(args)
    common = dict(
        n_steps=args.n_steps, batch_size=args.n_steps * args.n_envs // 2, n_epochs=4,
        learning_rate=2.5e-4, seed=0, device=args.device, ent_coef=0.01,
    )
    lstm = dict(lstm_hidden_size=args.lstm_hidden)
    variants: list[tuple[str, Callable[[VecEnv], Any]]] = [
        ("RecurrentPPO (sb3-contrib, stock)", lambda env: RecurrentPPO(
            EgoNavLstmPolicy, env, policy_kwargs=dict(fast_lstm=False, **lstm), **common)),
        ("FastRecurrentPPO (fast path)", lambda env: FastRecurrentPPO(
            EgoNavLstmPolicy, env, policy_kwargs=dict(fast_lstm=True, **lstm), **common)),
        ("FastRecurrentPPO, oneDNN in rollouts", lambda env: _onednn_rollouts(FastRecurrentPPO(
            EgoNavLstmPolicy, env, policy_kwargs=dict(fast_lstm=True, **lstm), **common))),
        ("PPO (no LSTM, reference)", lambda env: PPO(
            "MultiInputPolicy", env, policy_kwargs=dict(
                features_extractor_class=EgoNavExtractor, normalize_images=False, net_arch=[]),
            **common)),
    ]
    print(f"env: {'fake' if args.fake else args.preset + '/' + args.split} {args.width}x{args.height}, "
          f"{args.n_envs} envs ({args.vec_env}), n_steps {args.n_steps}, 4 epochs, 2 minibatches, "
          f"{args.timesteps} steps, torch threads {args.threads}, device {args.device}")
    rows = []
    for name, build in variants:
        env = make()
        model = build(env)
        times = _timed(model)
        t = time.perf_counter()
        model.learn(args.timesteps)
        total = time.perf_counter() - t
        env.close()
        steps = model.num_timesteps
        rows.append((name, steps / total, times["rollout"], times["train"], steps))
    stock = rows[0]
    print(f"{'variant':36s} {'steps/s':>8s} {'rollout s':>10s} {'train s':>8s} "
          f"{'x stock (all)':>13s} {'x stock (rollout)':>17s} {'x stock (train)':>15s}")
    for name, sps, roll, train, _ in rows:
        print(f"{name:36s} {sps:8.1f} {roll:10.2f} {train:8.2f} {sps / stock[1]:13.2f} "
              f"{stock[2] / max(roll, 1e-9):17.2f} {stock[3] / max(train, 1e-9):15.2f}")


if __name__ == "__main__":
    main()
