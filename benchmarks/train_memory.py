"""Odometer training steps with freed memory kept for reuse, as a ratio to glibc's default.

Each run is a fresh process doing ``--steps`` Adam steps of the geometric-input ``PaperVO`` (the
bundled challenge odometers' network) on random ``--width`` x ``--height`` depth pairs, batch
``--batch``, on ``--threads`` threads; once with
:func:`~sb3_egonav.pipelines.memory.keep_freed_memory` (as ``train-odometer`` does) and once
without, alternating ``--repeats`` times. Prints steps per second, minor page faults per step
and the ratio of the medians.

Run: ``python benchmarks/train_memory.py [--width 256 --height 144] [--steps 30] [--repeats 2]``.
"""

from __future__ import annotations

import argparse
import json
import statistics
import subprocess
import sys

_RUN = """
import json, resource, sys, time
import torch
from sb3_egonav.odometry.models import build_model, default_model_config
from sb3_egonav.pipelines.memory import keep_freed_memory
mode, w, h, batch, steps, threads = sys.argv[1], *map(int, sys.argv[2:7])
if mode == "keep":
    keep_freed_memory()
torch.manual_seed(0)
torch.set_num_threads(threads)
geometry = {"hfov": 70.0, "camera_height": 0.88, "camera_tilt": -20.0, "min_depth": 0.1, "max_depth": 10.0,
            "forward_step": 0.25, "turn_angle": 30.0}
net = build_model(default_model_config("paper", h, w, action_conditioning=True, geometry=geometry, iterations=6))
opt = torch.optim.Adam(net.parameters(), lr=1e-4)
x = torch.rand(batch, 2, h, w)
a = torch.randint(1, 4, (batch,))
y = torch.randn(batch, 4) * 0.1
def step():
    ref = net.sample_reference(y, a)
    loss = torch.nn.functional.smooth_l1_loss(net(x, a, reference=ref), y)
    opt.zero_grad()
    loss.backward()
    opt.step()
step()
f0, t0 = resource.getrusage(resource.RUSAGE_SELF).ru_minflt, time.perf_counter()
for _ in range(steps):
    step()
dt = time.perf_counter() - t0
print(json.dumps({"steps_per_s": steps / dt, "faults_per_step": (resource.getrusage(resource.RUSAGE_SELF).ru_minflt - f0) / steps}))
"""


def _run(mode: str, args: argparse.Namespace) -> dict[str, float]:
    out = subprocess.run([sys.executable, "-c", _RUN, mode, str(args.width), str(args.height), str(args.batch),
                          str(args.steps), str(args.threads)], capture_output=True, text=True, check=True)
    return json.loads(out.stdout.strip().splitlines()[-1])


def main() -> None:
    """Run the benchmark and print the figures."""
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--width", type=int, default=256)
    p.add_argument("--height", type=int, default=144)
    p.add_argument("--batch", type=int, default=128)
    p.add_argument("--steps", type=int, default=30)
    p.add_argument("--threads", type=int, default=2)
    p.add_argument("--repeats", type=int, default=2)
    args = p.parse_args()
    runs: dict[str, list[dict[str, float]]] = {"default": [], "keep": []}
    for _ in range(args.repeats):
        for mode in ("default", "keep"):
            runs[mode].append(_run(mode, args))
    med = {m: statistics.median(r["steps_per_s"] for r in rs) for m, rs in runs.items()}
    for m, rs in runs.items():
        faults = statistics.median(r["faults_per_step"] for r in rs)
        print(f"{m:8s} {med[m]:.3f} steps/s, {faults:,.0f} page faults a step")
    print(f"ratio kept / default: {med['keep'] / med['default']:.2f}x "
          f"({args.width}x{args.height}, batch {args.batch}, {args.threads} threads)")


if __name__ == "__main__":
    main()
