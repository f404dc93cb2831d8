"""Training throughput on a GPU machine: steps/s against worker processes and envs, GT and ego.

For each ``(workers, n_envs)`` of the grid it trains ``FastRecurrentPPO`` (the paper's PPO
settings and network) for ``--timesteps`` env steps with the learner on ``--device`` and the envs
in ``BatchedVecEnv`` workers, rendering with ``--renderer`` (``egl``: pybullet's hardware
renderer, one client per process, ``EGL_VISIBLE_DEVICES`` spread over ``--egl-devices``), once
with GT localization and once with the bundled noisy odometer in the loop at the vector level
(one batched call per vector step, on the GPU). It also steps the bare vector env with random
actions, so the table says how much of the simulator's speed training keeps. The machine (CPU
count, GPU name) and the figures are printed and written as JSON::

    python benchmarks/gpu_scaling.py --out benchmarks/results/gpu_scaling.json
    python benchmarks/gpu_scaling.py --device cpu --renderer tiny --grid 2x4 --timesteps 1024  # a CPU check
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import sys
import time
from pathlib import Path
from typing import Any

import torch as th

sys.path.insert(0, str(Path(__file__).resolve().parent))
from vec_env_throughput import _load, env_steps_per_s  # noqa: E402


def _grid(text: str) -> list[tuple[int, int]]:
    """``"8x32,16x64"`` -> ``[(8, 32), (16, 64)]`` (workers x n_envs)."""
    out = []
    for item in text.split(","):
        workers, n_envs = (int(v) for v in item.lower().split("x"))
        if workers < 1 or n_envs % workers:
            raise SystemExit(f"--grid {item!r}: n_envs must be a multiple of workers >= 1")
        out.append((workers, n_envs))
    return out


def _machine(device: str) -> dict[str, Any]:
    gpu = th.cuda.get_device_name(0) if device.startswith("cuda") and th.cuda.is_available() else None
    return {"cpus": os.cpu_count(), "platform": platform.platform(), "gpu": gpu, "torch": th.__version__}


def _train(venv: Any, args: argparse.Namespace, n_envs: int) -> float:
    from sb3_egonav.policies import EgoNavLstmPolicy, FastRecurrentPPO, paper_ppo_kwargs

    model = FastRecurrentPPO(EgoNavLstmPolicy, venv, seed=0, device=args.device,
                             update_threads=args.update_threads, **paper_ppo_kwargs(n_envs, args.n_steps))
    model.learn(args.n_steps * n_envs)  # warm-up: one rollout and update (kernels, allocations)
    start, t = model.num_timesteps, time.perf_counter()
    model.learn(args.timesteps, reset_num_timesteps=False)
    return (model.num_timesteps - start) / (time.perf_counter() - t)


def _row(args: argparse.Namespace, workers: int, n_envs: int) -> dict[str, Any]:
    from sb3_egonav.make import make_vec_env

    env = dict(preset=args.preset, split=args.split, seed=0, width=args.width, height=args.height,
               renderer=args.renderer, vec_env_cls="batched", workers=workers)
    if args.renderer == "egl" and args.egl_devices:
        env["egl_devices"] = args.egl_devices
    row: dict[str, Any] = {"workers": workers, "n_envs": n_envs}
    venv = make_vec_env(n_envs, **env)
    try:
        row["env_steps_per_s"] = env_steps_per_s(venv, args.env_steps)[0]
        row["gt_steps_per_s"] = _train(venv, args, n_envs)
    finally:
        venv.close()
    from sb3_egonav.odometry.spec import resolve_odometer

    # the vector-level odometer runs in this process: loaded here, on the learner's device
    odometer = resolve_odometer(args.odometer, device=args.device)
    venv = make_vec_env(n_envs, **env, localization="ego", odometer=odometer, vec_localization=True)
    try:
        row["ego_steps_per_s"] = _train(venv, args, n_envs)
    finally:
        venv.close()
    row["ego_of_gt"] = row["ego_steps_per_s"] / row["gt_steps_per_s"]
    return row


def main() -> None:
    """Run the grid and print (and optionally write) the table."""
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--grid", type=_grid, default=_grid("4x16,8x32,16x64"), help="workers x n_envs, comma-separated")
    p.add_argument("--timesteps", type=int, default=8192, help="timed training steps per row (after a warm-up)")
    p.add_argument("--env-steps", type=int, default=200, help="vector steps of the bare env measurement")
    p.add_argument("--n-steps", type=int, default=128)
    p.add_argument("--width", type=int, default=64)
    p.add_argument("--height", type=int, default=64)
    p.add_argument("--preset", default="noisy")
    p.add_argument("--split", default="train")
    p.add_argument("--odometer", default="pretrained:noisy")
    p.add_argument("--device", default="cuda")
    p.add_argument("--renderer", default="egl", choices=("egl", "tiny"))
    p.add_argument("--egl-devices", type=int, nargs="*", default=None, help="EGL device indices for the workers")
    p.add_argument("--update-threads", type=int, default=None, help="CPU threads of the updates (CPU device)")
    p.add_argument("--out", type=Path, default=None, help="write the results as JSON here")
    args = p.parse_args()
    from sb3_egonav.networks import resolve_device

    resolve_device(args.device)
    th.set_num_threads(1)
    machine = _machine(args.device)
    print(f"machine: {machine}\n{args.preset}/{args.split} {args.width}x{args.height}, renderer {args.renderer}, "
          f"device {args.device}, {args.timesteps} timed steps per row, {_load()}")
    print(f"{'workers':>7s} {'n_envs':>6s} {'env steps/s':>11s} {'GT train':>9s} {'ego train':>9s} "
          f"{'ego/GT':>6s} {'GT/env':>6s}")
    rows = []
    for workers, n_envs in args.grid:
        row = _row(args, workers, n_envs)
        rows.append(row)
        print(f"{workers:7d} {n_envs:6d} {row['env_steps_per_s']:11.0f} {row['gt_steps_per_s']:9.0f} "
              f"{row['ego_steps_per_s']:9.0f} {row['ego_of_gt']:6.0%} "
              f"{row['gt_steps_per_s'] / row['env_steps_per_s']:6.0%}", flush=True)
    print(_load())
    if args.out is not None:
        args.out.parent.mkdir(parents=True, exist_ok=True)
        args.out.write_text(json.dumps({"machine": machine, "args": {k: str(v) for k, v in vars(args).items()},
                                        "rows": rows, "load": _load()}, indent=2, default=float))
        print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
