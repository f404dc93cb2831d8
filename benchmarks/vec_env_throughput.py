"""Vector-env throughput: BatchedVecEnv against SubprocVecEnv, and the training compute bound.

Part 1 steps the real PointNav env with random actions through ``make_vec_env`` with
``vec_env_cls="subproc"`` (one process per env) and ``"batched"`` (``--workers`` processes,
``n_envs / workers`` envs each, shared-memory observations) at the same ``n_envs``, alternating
the two ``--repeats`` times (the best of each is kept, so a burst of load elsewhere hurts both
alike), and prints env steps/s, the CPU time per env step of the main process and the workers
together (what the vector env costs the cores; other load changes it far less than steps/s), and
the ratios.

Part 2 measures, in the same run, the compute bound of issue 25:
``bound = workers / (t_env + t_act + E * t_upd)``, with ``t_env`` one env step in this process,
``t_act`` the plain policy's acting cost per env at the largest ``n_envs`` (``EgoNavLstmPolicy``'s
eager ``forward`` under ``no_grad`` with torch's default settings, the observations converted as
the rollout loop converts them), ``t_upd`` one eager forward +
backward + gradient clipping + Adam step per sample (float32, this process's torch threads, a
synthetic minibatch of the training shapes: ``n_envs`` sequences of ``n_steps / 2`` steps, the
paper's 2 minibatches) and ``E`` the PPO epochs.

``--fake`` compares the two on a synthetic env with the same spaces instead, whose step is nearly
free, so what is left is the vector env's own cost. With ``--train-timesteps N`` it also trains ``FastRecurrentPPO`` (paper PPO settings) for N steps on
each backend and prints training steps/s and their share of the bound::

    python benchmarks/vec_env_throughput.py --n-envs 2 8 --steps 200 --train-timesteps 1024
"""

from __future__ import annotations

import argparse
import os
import time
from typing import Any

import numpy as np
import torch as th


def _load() -> str:
    try:
        return "load average " + " ".join(f"{x:.2f}" for x in os.getloadavg())
    except OSError:
        return "load average unknown"


def _cpu_s(pids: list[int]) -> float:
    """CPU seconds (user + system) used so far by this process and the processes ``pids``
    (Linux ``/proc``; NaN elsewhere)."""
    total = time.process_time()
    tick = os.sysconf("SC_CLK_TCK") if hasattr(os, "sysconf") else 100
    for pid in pids:
        try:
            with open(f"/proc/{pid}/stat") as f:
                fields = f.read().rsplit(")", 1)[1].split()
        except OSError:
            return float("nan")
        total += (int(fields[11]) + int(fields[12])) / tick  # utime, stime
    return total


def env_steps_per_s(venv: Any, steps: int, seed: int = 0, warmup: int = 10) -> tuple[float, float]:
    """Env steps per second of ``venv`` over ``steps`` vector steps of uniform random actions, and
    the CPU seconds per env step of this process and the vec env's workers together (the share of
    the cores it needs, which other load on the machine does not change much)."""
    rng = np.random.default_rng(seed)
    pids = [p.pid for p in getattr(venv, "processes", [])]
    venv.reset()
    for _ in range(warmup):
        venv.step(rng.integers(0, 4, venv.num_envs))
    cpu, t = _cpu_s(pids), time.perf_counter()
    for _ in range(steps):
        venv.step(rng.integers(0, 4, venv.num_envs))
    wall, cpu = time.perf_counter() - t, _cpu_s(pids) - cpu
    n = steps * venv.num_envs
    return n / wall, cpu / n


def measure_t_env(env_kwargs: dict[str, Any], steps: int, seed: int = 0) -> float:
    """Seconds per step of one env in this process (random actions, resets included)."""
    from sb3_egonav.make import make_env

    env = make_env(seed=seed, **env_kwargs)
    rng = np.random.default_rng(seed)
    env.reset()
    t = 0.0
    for i in range(steps + 10):
        if i == 10:  # after a warm-up
            t = time.perf_counter()
        _, _, terminated, truncated, _ = env.step(int(rng.integers(0, 4)))
        if terminated or truncated:
            env.reset()
    dt = (time.perf_counter() - t) / steps
    env.close()
    return dt


def _fake_vec_env(kind: str, n: int, width: int, height: int, **kwargs: Any) -> Any:
    """``n`` synthetic envs with PointNav's spaces (nearly free steps: the vec env's own cost)."""
    import pathlib
    import sys

    from stable_baselines3.common.vec_env import SubprocVecEnv

    from sb3_egonav.envs.batched import BatchedVecEnv

    sys.path.insert(0, str(pathlib.Path(__file__).resolve().parents[1]))
    from tests.policies.fakes import FakePointNavEnv

    fns = [lambda: FakePointNavEnv(width, height, max_steps=60)] * n
    return BatchedVecEnv(fns, **kwargs) if kind == "batched" else SubprocVecEnv(fns, start_method="forkserver")


def _policy(observation_space: Any, action_space: Any, lstm_hidden: int) -> Any:
    from sb3_egonav.policies import EgoNavLstmPolicy

    th.manual_seed(0)
    return EgoNavLstmPolicy(observation_space, action_space, lambda _: 2.5e-4, lstm_hidden_size=lstm_hidden)


def _batch_obs(space: Any, n: int, rng: np.random.Generator) -> dict[str, np.ndarray]:
    out = {}
    for key, sub in space.spaces.items():
        if hasattr(sub, "n"):
            out[key] = rng.integers(0, sub.n, n)
        else:
            low = np.maximum(sub.low, -10.0)
            high = np.minimum(sub.high, 10.0)
            out[key] = rng.uniform(low, high, (n, *sub.shape)).astype(sub.dtype)
    return out


def measure_t_act(policy: Any, n_envs: int, reps: int = 100) -> float:
    """Seconds of acting per env: one batched ``policy.forward`` for ``n_envs`` envs, divided by them."""
    from stable_baselines3.common.utils import obs_as_tensor

    rng = np.random.default_rng(0)
    obs = _batch_obs(policy.observation_space, n_envs, rng)
    shape = (policy.lstm_actor.num_layers, n_envs, policy.lstm_actor.hidden_size)
    from sb3_contrib.common.recurrent.type_aliases import RNNStates

    states = RNNStates((th.zeros(shape), th.zeros(shape)), (th.zeros(shape), th.zeros(shape)))
    starts_np = np.zeros(n_envs, dtype=bool)
    policy.set_training_mode(False)
    with th.no_grad():
        for i in range(reps + 5):
            if i == 5:
                t = time.perf_counter()
            obs_t = obs_as_tensor(obs, policy.device)
            starts = th.tensor(starts_np, dtype=th.float32)
            actions, _values, _log_probs, states = policy(obs_t, states, starts)
            actions.cpu().numpy()
    return (time.perf_counter() - t) / reps / n_envs


def measure_t_upd(policy: Any, n_envs: int, n_steps: int, reps: int = 3) -> float:
    """Seconds per sample of one PPO update step (forward, backward, clip, Adam) on a synthetic
    minibatch of ``n_envs`` sequences of ``n_steps // 2`` steps."""
    from sb3_contrib.common.recurrent.type_aliases import RNNStates

    rng = np.random.default_rng(1)
    seq = max(1, n_steps // 2)
    batch = n_envs * seq
    obs = {k: th.as_tensor(v) for k, v in _batch_obs(policy.observation_space, batch, rng).items()}
    actions = th.as_tensor(rng.integers(0, policy.action_space.n, batch))
    starts = th.zeros(batch)
    starts[::seq] = 1.0  # each sequence starts an episode at t = 0
    shape = (policy.lstm_actor.num_layers, n_envs, policy.lstm_actor.hidden_size)
    states = RNNStates((th.zeros(shape), th.zeros(shape)), (th.zeros(shape), th.zeros(shape)))
    advantages, returns = th.randn(batch), th.randn(batch)
    policy.set_training_mode(True)
    times = []
    for i in range(reps + 1):
        t = time.perf_counter()
        values, log_prob, entropy = policy.evaluate_actions(obs, actions, states, starts)
        ratio = th.exp(log_prob - log_prob.detach())
        pg = -th.min(advantages * ratio, advantages * th.clamp(ratio, 0.8, 1.2)).mean()
        loss = pg + 0.5 * ((returns - values.flatten()) ** 2).mean() - 0.01 * entropy.mean()
        policy.optimizer.zero_grad()
        loss.backward()
        th.nn.utils.clip_grad_norm_(policy.parameters(), 0.5)
        policy.optimizer.step()
        if i:  # the first pass warms up
            times.append(time.perf_counter() - t)
    return float(np.median(times)) / batch


def _train_steps_per_s(venv: Any, n_envs: int, n_steps: int, timesteps: int, lstm_hidden: int) -> float:
    from sb3_egonav.policies import EgoNavLstmPolicy, FastRecurrentPPO, paper_ppo_kwargs

    model = FastRecurrentPPO(EgoNavLstmPolicy, venv, seed=0, device="cpu",
                             policy_kwargs=dict(lstm_hidden_size=lstm_hidden),
                             **paper_ppo_kwargs(n_envs, n_steps))
    t = time.perf_counter()
    model.learn(timesteps)
    return model.num_timesteps / (time.perf_counter() - t)


def main() -> None:
    """Run the benchmark and print its tables."""
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--n-envs", type=int, nargs="+", default=[2, 8])
    p.add_argument("--workers", type=int, default=None, help="batched workers (default: the cores)")
    p.add_argument("--steps", type=int, default=200, help="vector steps per measurement")
    p.add_argument("--repeats", type=int, default=2)
    p.add_argument("--width", type=int, default=64)
    p.add_argument("--height", type=int, default=64)
    p.add_argument("--preset", default="habitat2019")
    p.add_argument("--split", default="train")
    p.add_argument("--n-steps", type=int, default=128, help="PPO rollout length (training shapes)")
    p.add_argument("--epochs", type=int, default=4, help="PPO epochs E")
    p.add_argument("--lstm-hidden", type=int, default=256)
    p.add_argument("--threads", type=int, default=1, help="torch threads of this process")
    p.add_argument("--fake", action="store_true",
                   help="compare the vec envs on a synthetic env with the same spaces (their own overhead)")
    p.add_argument("--train-timesteps", type=int, default=0, help="also train FastRecurrentPPO this long")
    args = p.parse_args()
    th.set_num_threads(args.threads)
    from sb3_egonav.envs.batched import default_workers, usable_cores
    from sb3_egonav.make import make_vec_env

    cores = usable_cores()
    workers = args.workers or cores
    env_kwargs = dict(preset=args.preset, split=args.split, width=args.width, height=args.height)
    name = "synthetic (--fake)" if args.fake else f"{args.preset}/{args.split}"
    print(f"env {name} {args.width}x{args.height}, {cores} usable cores, "
          f"torch threads {args.threads}, {_load()}")

    def build(kind: str, n: int) -> Any:
        extra = {"workers": default_workers(n, cores=workers)} if kind == "batched" else {}
        if args.fake:
            return _fake_vec_env(kind, n, args.width, args.height, **extra)
        return make_vec_env(n, args.preset, args.split, seed=0, vec_env_cls=kind, width=args.width,
                            height=args.height, **extra)

    print(f"\n{'n_envs':>6s} {'workers':>7s} {'subproc steps/s':>15s} {'batched steps/s':>15s} {'ratio':>6s}"
          f" {'subproc CPU ms/step':>19s} {'batched CPU ms/step':>19s} {'ratio':>6s}")
    for n in args.n_envs:
        best = {"subproc": (0.0, np.inf), "batched": (0.0, np.inf)}
        for _ in range(args.repeats):
            for kind in best:
                venv = build(kind, n)
                try:
                    sps, cpu = env_steps_per_s(venv, args.steps)
                finally:
                    venv.close()
                best[kind] = (max(best[kind][0], sps), min(best[kind][1], cpu))
        (s_sps, s_cpu), (b_sps, b_cpu) = best["subproc"], best["batched"]
        print(f"{n:6d} {default_workers(n, cores=workers):7d} {s_sps:15.1f} {b_sps:15.1f} {b_sps / s_sps:6.2f}"
              f" {s_cpu * 1e3:19.2f} {b_cpu * 1e3:19.2f} {s_cpu / b_cpu:6.2f}")

    if args.fake:  # the bound is the real env's
        print(f"\n{_load()}")
        return
    t_env = measure_t_env(env_kwargs, steps=max(200, args.steps))
    from sb3_egonav.make import make_env

    probe = make_env(**env_kwargs)
    policy = _policy(probe.observation_space, probe.action_space, args.lstm_hidden)
    probe.close()
    print(f"\ncompute bound = workers / (t_env + t_act + E t_upd), {workers} workers, E = {args.epochs} "
          f"({_load()}):")
    print(f"  t_env {t_env * 1e3:.2f} ms per env step (one env, this process): the bare simulator gives "
          f"{workers / t_env:.0f} steps/s on {workers} cores")
    print(f"{'n_envs':>6s} {'t_act ms/env':>12s} {'t_act ms/vec step':>17s} {'t_upd ms/sample':>15s} "
          f"{'bound steps/s':>13s} {'of bare sim':>11s}")
    bounds = {}
    for n in args.n_envs:
        t_act = measure_t_act(policy, n)
        t_upd = measure_t_upd(policy, n, args.n_steps)
        bounds[n] = workers / (t_env + t_act + args.epochs * t_upd)
        print(f"{n:6d} {t_act * 1e3:12.3f} {t_act * n * 1e3:17.2f} {t_upd * 1e3:15.3f} {bounds[n]:13.0f} "
              f"{bounds[n] * t_env / workers:11.0%}")

    if args.train_timesteps > 0:
        print(f"\nFastRecurrentPPO, {args.train_timesteps} steps, paper PPO settings ({_load()}):")
        print(f"{'n_envs':>6s} {'backend':>8s} {'steps/s':>8s} {'of bound':>8s}")
        for n in args.n_envs:
            for kind in ("subproc", "batched"):
                venv = build(kind, n)
                try:
                    sps = _train_steps_per_s(venv, n, args.n_steps, args.train_timesteps, args.lstm_hidden)
                finally:
                    venv.close()
                print(f"{n:6d} {kind:>8s} {sps:8.1f} {sps / bounds[n]:8.0%}")
    print(f"\n{_load()}")


if __name__ == "__main__":
    main()
