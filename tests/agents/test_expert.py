"""The shortest-path expert on every `tiny` episode, and the random agent for comparison."""

from __future__ import annotations

import numpy as np
import pytest

import sb3_egonav
from sb3_egonav.agents import RandomAgent, ShortestPathExpert


def _evaluate(env, agent_act) -> tuple[float, float, list[dict]]:
    metrics = []
    for i in range(len(env.unwrapped.episodes)):
        env.reset(options={"episode_index": i})
        while True:
            _, _, term, trunc, info = env.step(agent_act())
            if term or trunc:
                metrics.append(info["metrics"])
                break
    return float(np.mean([m["success"] for m in metrics])), float(np.mean([m["spl"] for m in metrics])), metrics


def test_expert_noiseless():
    env = sb3_egonav.make_env("habitat2019", "tiny", seed=0, width=8, height=8)
    success, spl, metrics = _evaluate(env, ShortestPathExpert(env).act)
    env.close()
    print(f"expert habitat2019 tiny: success {success:.3f} SPL {spl:.3f} over {len(metrics)} episodes")
    assert len(metrics) == 30
    assert success >= 0.95
    assert spl >= 0.85


def test_expert_noisy_and_random_is_worse():
    env = sb3_egonav.make_env("noisy", "tiny", seed=0, width=8, height=8)
    success, spl, _ = _evaluate(env, ShortestPathExpert(env).act)
    print(f"expert noisy tiny: success {success:.3f} SPL {spl:.3f}")
    assert success >= 0.9  # noise lengthens the path (lower SPL) but the expert still arrives
    assert spl >= 0.4
    rand = RandomAgent(env.action_space, allow_stop=True, seed=0)
    r_success, r_spl, _ = _evaluate(env, rand.act)
    env.close()
    print(f"random noisy tiny: success {r_success:.3f} SPL {r_spl:.3f}")
    assert r_success < success - 0.5
    assert r_spl < spl - 0.3


def test_expert_arguments_and_predict():
    env = sb3_egonav.make_env("habitat2019", "tiny", seed=0, width=8, height=8)
    with pytest.raises(ValueError, match="exploration"):
        ShortestPathExpert(env, exploration=1.5)
    with pytest.raises(ValueError, match="lookahead"):
        ShortestPathExpert(env, lookahead=0.0)
    with pytest.raises(TypeError, match="PointNavEnv"):
        import gymnasium

        ShortestPathExpert(gymnasium.make("CartPole-v1"))
    obs, _ = env.reset(seed=0)
    action, state = ShortestPathExpert(env).predict(obs)
    assert action.shape == () and 1 <= int(action) <= 3 and state is None
    # exploration=1 never calls STOP by chance and only draws movement actions
    explorer = ShortestPathExpert(env, exploration=1.0, seed=0)
    assert set(explorer.act() for _ in range(200)) == {1, 2, 3}
    env.close()


def test_random_agent():
    agent = RandomAgent(seed=0)
    assert set(agent.act() for _ in range(300)) == {1, 2, 3}
    stopper = RandomAgent(allow_stop=True, seed=1)
    assert set(stopper.act() for _ in range(300)) == {0, 1, 2, 3}
    batch, _ = agent.predict({"pointgoal": np.zeros((5, 2))})
    assert batch.shape == (5,)
    single, _ = agent.predict({"pointgoal": np.zeros(2)})
    assert single.shape == ()
    a, b = RandomAgent(seed=3), RandomAgent(seed=3)
    assert [a.act() for _ in range(20)] == [b.act() for _ in range(20)]
