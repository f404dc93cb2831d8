"""The reproduction at a tiny size, for the Ray stage tests: the size, the rows, and a command
that runs it (``python -m tests.pipelines.reproduce_tiny OUT RAY_ADDRESS TORCH_THREADS``) for a test to kill."""

from __future__ import annotations

import sys
from dataclasses import replace

from sb3_egonav.pipelines import reproduce as module

# the smoke size, smaller: one house of VO data, one cloned episode per policy (none started
# from another: without PPO there is nothing to train from one), no DAgger or PPO, 2 episodes
TINY = replace(module.SIZES["smoke"], pairs_per_scene=8, val_pairs_per_scene=4, bc_episodes=1, dagger_iters=0,
               ppo_timesteps=0, eval_episodes=2, resolution=40, vo_scenes=1, n_envs=1, warm_starts=())
# three rows: a policy without localization, one with the noiseless odometer (it waits for that
# odometer), one with GT localization
ROWS = {"noiseless": [r for r in module._ROWS["noiseless"]
                      if r[0] in ("no-localization", "ego-localization", "GT-localization")]}
KW = dict(size="tiny", tables=["noiseless"], n_workers=1, progress=False)


def patch(mp) -> None:
    """Make ``reproduce(size="tiny")`` the tiny reproduction (``mp``: a ``pytest.MonkeyPatch``)."""
    mp.setitem(module.SIZES, "tiny", TINY)
    mp.setattr(module, "_ROWS", ROWS)
    mp.setattr(module, "_figures", lambda *args: None)  # the figures are the driver's, as before


def main(out: str, address: str, threads: str) -> None:
    import pytest
    import torch

    # the stages train with the driver's torch thread count: the test's, so that a stage this
    # driver finishes gives the test's reference weights bit for bit
    torch.set_num_threads(int(threads))
    with pytest.MonkeyPatch.context() as mp:
        patch(mp)
        module.reproduce(out, backend="ray", ray_address=address, **KW)


if __name__ == "__main__":
    main(*sys.argv[1:4])
