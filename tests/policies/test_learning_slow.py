"""Longer learning tests (``pytest -m slow``): BC + DAgger on the tiny houses, aux head learning."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch as th
from stable_baselines3.common.env_util import make_vec_env

from sb3_egonav.pipelines.train_policy import train_policy
from sb3_egonav.policies import AuxLossRecurrentPPO
from sb3_egonav.wrappers.privileged import PrivilegedTargets
from tests.policies.fakes import FakePointNavEnv

pytestmark = pytest.mark.slow
th.set_num_threads(1)
EK = dict(width=32, height=32)


def test_bc_dagger_reaches_spl_on_tiny(tmp_path) -> None:
    """Behaviour cloning + DAgger rounds (no PPO) on the tiny houses: SPL above 0.4."""
    from sb3_egonav.evaluation import evaluate

    path = train_policy("gt", total_timesteps=0, warm_start_bc_episodes=120, out_dir=tmp_path,
                        eval_freq=0, checkpoint_freq=0, env_kwargs=EK, split="tiny",
                        eval_split="tiny", progress=False, vec_env_cls="dummy", n_envs=1,
                        bc_kwargs=dict(epochs=10, dagger_iters=3, dagger_episodes=60,
                                       dagger_epochs=4, dagger_max_steps=200, n_workers=2,
                                       batch_episodes=8))
    bc = json.loads((tmp_path / "bc.json").read_text())
    assert len(bc["mixed_success"]) == 3
    res = evaluate(str(path), split="tiny", n_episodes=30, progress=False, env_kwargs=EK,
                   record_shortest_path=False, n_boot=1)
    assert res.mean("spl") > 0.4 and res.mean("softspl") > 0.6, (res.mean("spl"), res.mean("softspl"))


def test_aux_head_learns_the_goal() -> None:
    env = make_vec_env(lambda: PrivilegedTargets(FakePointNavEnv(16, 16, max_steps=20), "goal"),
                       n_envs=4, seed=0)
    model = AuxLossRecurrentPPO("EgoNavLstmPolicy", env, aux="goal", aux_coef=1.0, n_steps=64,
                                batch_size=128, seed=0, learning_rate=1e-3)
    losses = []
    for _ in range(6):
        model.learn(512, reset_num_timesteps=False)
        losses.append(float(model.policy.last_aux_loss))
    assert np.mean(losses[-2:]) < 0.7 * losses[0], losses
