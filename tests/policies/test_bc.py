"""Behaviour cloning from the shortest-path expert: learns the expert, beats the random agent."""

from __future__ import annotations

import math

import pytest
import torch as th
from stable_baselines3.common.vec_env import DummyVecEnv

from sb3_egonav.actions import MOVE_FORWARD, STOP, TURN_LEFT, TURN_RIGHT
from sb3_egonav.geometry import world_to_agent
from sb3_egonav.policies import FastRecurrentPPO, behaviour_cloning
from sb3_egonav.policies.bc import collect_expert_episodes
from tests.policies.fakes import FakePointNavEnv

th.set_num_threads(1)
EK = dict(width=32, height=32)


class _GreedyExpert:
    """Expert of the fake env: turn towards the goal, walk, stop when close."""

    def __init__(self, env: FakePointNavEnv) -> None:
        self.env = env.unwrapped

    def act(self) -> int:
        gx, gy = world_to_agent(self.env.pose, self.env.goal)
        if math.hypot(gx, gy) < 0.3:
            return STOP
        ang = math.atan2(gy, gx)
        if abs(ang) > math.radians(20):
            return TURN_LEFT if ang > 0 else TURN_RIGHT
        return MOVE_FORWARD


def test_collect_labels_and_dagger_mixing() -> None:
    env = FakePointNavEnv(8, 8, max_steps=30)
    eps, success = collect_expert_episodes(env, _GreedyExpert(env), 4)
    assert len(eps) == 4 and success == [1.0] * 4
    assert all(ep.labels[-1] == STOP and len(ep.labels) == len(ep.returns) for ep in eps)
    assert eps[0].obs["depth"].shape == (len(eps[0].labels), 1, 8, 8)
    with pytest.raises(ValueError, match="learner"):
        collect_expert_episodes(env, _GreedyExpert(env), 2, beta=0.5)
    with pytest.raises(ValueError, match="beta"):
        collect_expert_episodes(env, _GreedyExpert(env), 2, beta=1.5)


def test_bc_fits_the_expert_on_the_fake_env() -> None:
    env = DummyVecEnv([lambda: FakePointNavEnv(16, 16, max_steps=30)])
    model = FastRecurrentPPO("EgoNavLstmPolicy", env, seed=0, policy_kwargs=dict(lstm_hidden_size=64))
    res = behaviour_cloning(model, lambda: FakePointNavEnv(16, 16, max_steps=30), n_episodes=24,
                            epochs=15, dagger_iters=1, dagger_episodes=8, expert_fn=_GreedyExpert)
    assert res.n_episodes == 32 and res.n_steps > 100
    assert res.losses[-1] < res.losses[0]
    assert res.accuracy > 0.8


def test_bc_rejects_mismatched_env() -> None:
    env = DummyVecEnv([lambda: FakePointNavEnv(16, 16)])
    model = FastRecurrentPPO("EgoNavLstmPolicy", env, seed=0)
    with pytest.raises(ValueError, match="observation space"):
        behaviour_cloning(model, lambda: FakePointNavEnv(8, 8), 2, expert_fn=_GreedyExpert)


def test_bc_policy_beats_random_on_tiny_house() -> None:
    """Short learning test (GT localization, tiny split): BC agent's SoftSPL beats random's."""
    from sb3_egonav.envs.factory import make_env
    from sb3_egonav.evaluation import evaluate

    env = DummyVecEnv([lambda: make_env(split="tiny", seed=0, **EK)])
    model = FastRecurrentPPO("EgoNavLstmPolicy", env, seed=0, policy_kwargs=dict(lstm_hidden_size=128))
    res = behaviour_cloning(model, lambda: make_env(split="tiny", seed=0, **EK), n_episodes=24)
    assert res.accuracy > 0.6
    kw = dict(split="tiny", n_episodes=10, progress=False, env_kwargs=dict(EK, max_episode_steps=100),
              record_shortest_path=False, n_boot=1)
    agent = evaluate(model, **kw).mean("softspl")
    rand = evaluate("random", **kw).mean("softspl")
    assert agent > rand + 0.2, (agent, rand)
    env.close()
