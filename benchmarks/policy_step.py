"""A recurrent policy's acting step: the traced step evaluation uses against the eager one.

Measures, on one CPU thread, with the bundled ``gt_policy`` (64x64 depth, LSTM) on observations
recorded in a ``val`` house:

* ``model.predict`` (SB3's conversions, numpy LSTM states): ms per step;
* the eager acting step (:class:`~sb3_egonav.policies.traced.TracedPolicyStep` with
  ``trace=False``: ``get_distribution`` on tensors);
* the frozen TorchScript trace of the acting step (``trace=True``, what ``evaluate`` uses);

interleaved over ``--rounds`` rounds, best round each, printed with the ratios traced / eager
and traced / predict, and whether the three chose the same actions.

Run: ``python benchmarks/policy_step.py [--steps 400] [--rounds 5]``.
"""

from __future__ import annotations

import argparse
import time

import numpy as np
import torch

import sb3_egonav
from sb3_egonav.policies.traced import TracedPolicyStep


def main() -> None:
    """Run the benchmark and print the figures."""
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--steps", type=int, default=400)
    p.add_argument("--rounds", type=int, default=5)
    args = p.parse_args()
    torch.set_num_threads(1)
    model = sb3_egonav.load_pretrained("gt_policy")
    env = sb3_egonav.make_env("habitat2019", "val", seed=0, localization="gt")
    rng = np.random.default_rng(0)
    obs, _ = env.reset(seed=0)
    observations = []
    for _ in range(args.steps):
        observations.append(obs)
        obs, _r, term, trunc, _ = env.step(int(rng.integers(1, 4)))
        if term or trunc:
            obs, _ = env.reset()
    env.close()

    def run_predict() -> tuple[float, list[int]]:
        state, start, acts = None, np.ones((1,), dtype=bool), []
        torch.manual_seed(0)
        t = time.perf_counter()
        for o in observations:
            a, state = model.predict(o, state, start, deterministic=False)
            start = np.zeros((1,), dtype=bool)
            acts.append(int(a))
        return (time.perf_counter() - t) / len(observations), acts

    def run_step(step: TracedPolicyStep) -> tuple[float, list[int]]:
        step.reset()
        torch.manual_seed(0)
        t = time.perf_counter()
        acts = [step.act(o) for o in observations]
        return (time.perf_counter() - t) / len(observations), acts

    traced, eager = TracedPolicyStep(model.policy), TracedPolicyStep(model.policy, trace=False)
    run_step(traced), run_step(eager), run_predict()  # warm up (traces on the first call)
    best = {"predict": np.inf, "eager": np.inf, "traced": np.inf}
    actions = {}
    for _ in range(args.rounds):
        for name, fn in (("predict", run_predict), ("eager", lambda: run_step(eager)),
                         ("traced", lambda: run_step(traced))):
            dt, actions[name] = fn()
            best[name] = min(best[name], dt)
    for name, dt in best.items():
        print(f"{name:>8}: {dt * 1e3:.3f} ms/step")
    print(f"traced / eager   = {best['traced'] / best['eager']:.2f}")
    print(f"traced / predict = {best['traced'] / best['predict']:.2f}")
    same = actions["predict"] == actions["eager"] == actions["traced"]
    print(f"same actions: {same} ({len(observations)} steps, sampled)")


if __name__ == "__main__":
    main()
