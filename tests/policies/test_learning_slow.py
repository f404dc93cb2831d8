"""Longer learning tests (``pytest -m slow``): BC + DAgger on the tiny houses, aux head learning."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch as th
from stable_baselines3.common.callbacks import BaseCallback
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


class _TrainingSuccess(BaseCallback):
    """Success of the training episodes, as they end."""

    def __init__(self) -> None:
        super().__init__()
        self.success: list[float] = []

    def _on_step(self) -> bool:
        for info, done in zip(self.locals["infos"], self.locals["dones"]):
            if done:
                self.success.append(float(info["is_success"]))
        return True


def _short_tiny_episodes() -> list:
    """Episodes of 0.5-2 m in the tiny houses: PPO from scratch learns them in a few thousand steps."""
    from sb3_egonav.tasks.episodes import sample_episodes
    from sb3_egonav.tasks.splits import get_navgrid, split_episodes

    scenes = sorted({e.scene_id for e in split_episodes("tiny")})
    return [ep for k, sid in enumerate(scenes) for ep in sample_episodes(
        get_navgrid(sid, 0.1, 1.5), sid, 20, np.random.default_rng([7, k]), min_geodesic=0.5,
        max_geodesic=2.0, min_ratio=1.0)]


def _ppo_success(new_path: bool, steps: int = 16384) -> list[float]:
    import sb3_egonav.policies.fast_recurrent as fast_module
    from sb3_egonav.make import make_vec_env as make_pointnav_vec_env
    from sb3_egonav.policies import EgoNavLstmPolicy, FastRecurrentPPO, paper_ppo_kwargs

    env = dict(seed=0, width=16, height=16, episodes=_short_tiny_episodes(), success_distance=0.5,
               max_episode_steps=100, localization="ego", odometer="oracle")
    if new_path:  # batched workers, localization at the vector level, packed LSTM, 2 update threads
        venv = make_pointnav_vec_env(8, "habitat2019", "tiny", vec_env_cls="batched", workers=2,
                                     vec_localization=True, **env)
        extra = {"update_threads": 2}
    else:  # the path before: in-process envs, per-env localization, the LSTM over padded minibatches
        venv = make_pointnav_vec_env(8, "habitat2019", "tiny", vec_env_cls="dummy", **env)
        extra = {}
    ppo = {**paper_ppo_kwargs(8, 128), "learning_rate": 1e-3}
    success = _TrainingSuccess()
    with pytest.MonkeyPatch.context() as mp:
        if not new_path:
            mp.setattr(fast_module, "packed_process_sequence", lambda *args: None)
        try:
            model = FastRecurrentPPO(EgoNavLstmPolicy, venv, seed=0, device="cpu", **extra, **ppo)
            model.learn(steps, callback=success)
        finally:
            venv.close()
    return success.success


def test_the_fast_path_learns_as_the_path_before_it() -> None:
    """PPO from scratch on short tiny-house episodes: the new training path (batched workers,
    vector-level localization, packed LSTM, threaded updates) reaches the training success of the
    path before it in the same number of steps, both well above where they start."""
    before, new = _ppo_success(False), _ppo_success(True)
    first = np.mean(before[:200]), np.mean(new[:200])
    last = np.mean(before[-300:]), np.mean(new[-300:])
    print(f"training success, first 200 / last 300 episodes: before {first[0]:.3f} / {last[0]:.3f}, "
          f"new path {first[1]:.3f} / {last[1]:.3f}")
    assert max(first) < 0.1, first
    assert min(last) > 0.2, last
    assert abs(last[0] - last[1]) < 0.1, last
