"""Behaviour cloning from the shortest-path expert: learns the expert, beats the random agent."""

from __future__ import annotations

import math

import pytest
import torch as th
from stable_baselines3.common.vec_env import DummyVecEnv

from sb3_egonav.actions import MOVE_FORWARD, STOP, TURN_LEFT, TURN_RIGHT
from sb3_egonav.geometry import world_to_agent
from sb3_egonav.pipelines.bc import behaviour_cloning, collect_expert_episodes
from sb3_egonav.policies import FastRecurrentPPO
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
    from sb3_egonav.evaluation import evaluate
    from sb3_egonav.make import make_env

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


def test_parallel_collection_matches_one_process() -> None:
    """Two spawned workers collect exactly the episodes one process collects (same seeds)."""
    import functools

    import numpy as np

    from sb3_egonav.agents import ShortestPathExpert
    from sb3_egonav.make import make_env
    from sb3_egonav.pipelines.bc import _collect_parallel as collect_parallel

    env_fn = functools.partial(make_env, "habitat2019", "tiny", seed=0, **EK)
    par, par_succ = collect_parallel(env_fn, 3, n_workers=2, seed=5)
    env = env_fn()
    ser, ser_succ = collect_expert_episodes(env, ShortestPathExpert(env), 3, seed=5)
    env.close()
    assert len(par) == 3 and par_succ == ser_succ
    for a, b in zip(par, ser):
        np.testing.assert_array_equal(a.labels, b.labels)
        np.testing.assert_array_equal(a.obs["depth"], b.obs["depth"])
        assert a.obs["depth"].dtype == np.float16
    with pytest.raises(ValueError, match="n_workers"):
        collect_parallel(env_fn, 3, n_workers=0)


def test_bc_trains_the_aux_head() -> None:
    """An aux-loss policy's auxiliary head learns the privileged targets during cloning."""
    from sb3_egonav.pipelines.bc import _sequence_outputs
    from sb3_egonav.policies import AuxLossRecurrentPPO
    from sb3_egonav.wrappers.privileged import PrivilegedTargets

    def env_fn():
        return PrivilegedTargets(FakePointNavEnv(16, 16, max_steps=30), kind="goal")

    model = AuxLossRecurrentPPO("EgoNavLstmPolicy", DummyVecEnv([env_fn]), aux="goal", seed=0,
                                policy_kwargs=dict(lstm_hidden_size=64))
    env = env_fn()
    data, _ = collect_expert_episodes(env, _GreedyExpert(env), 12)
    with th.no_grad():
        before = float(_sequence_outputs(model.policy, data)[4])
    head = [p.detach().clone() for p in model.policy.aux_head.parameters()]
    behaviour_cloning(model, env_fn, n_episodes=12, epochs=15, expert_fn=_GreedyExpert)
    with th.no_grad():
        after = float(_sequence_outputs(model.policy, data)[4])
    assert any(not th.equal(a, b) for a, b in zip(head, model.policy.aux_head.parameters()))
    assert after < 0.5 * before, (before, after)


def test_dagger_learner_can_act_greedily() -> None:
    """With ``learner_deterministic`` the executed actions are the learner's argmax actions."""
    import numpy as np

    env = FakePointNavEnv(8, 8, max_steps=25)
    model = FastRecurrentPPO("EgoNavLstmPolicy", DummyVecEnv([lambda: FakePointNavEnv(8, 8, max_steps=25)]),
                             seed=0, policy_kwargs=dict(lstm_hidden_size=16))
    policy = model.policy

    def replay(i: int, deterministic: bool) -> np.ndarray:
        obs, _ = env.reset(seed=3 + i)
        state, start, seen = None, np.ones((1,), dtype=bool), []
        for _ in range(25):
            seen.append(np.array(obs["pointgoal"], copy=True))
            action, state = policy.predict(obs, state, start, deterministic=deterministic)
            start = np.zeros((1,), dtype=bool)
            obs, _, term, trunc, _ = env.step(int(np.asarray(action).reshape(-1)[0]))
            if term or trunc:
                break
        return np.stack(seen)

    th.manual_seed(0)
    greedy, _ = collect_expert_episodes(env, _GreedyExpert(env), 2, policy=policy, beta=1.0, seed=3,
                                        learner_deterministic=True)
    sampled, _ = collect_expert_episodes(env, _GreedyExpert(env), 2, policy=policy, beta=1.0, seed=3)
    for i in range(2):
        np.testing.assert_allclose(greedy[i].obs["pointgoal"], replay(i, True))
        assert greedy[i].labels.shape == (len(greedy[i].obs["pointgoal"]),)
    assert any(
        len(s.labels) != len(g.labels) or not np.allclose(s.obs["pointgoal"], g.obs["pointgoal"])
        for s, g in zip(sampled, greedy)
    )


def _dagger_weights(n_workers: int) -> dict[str, th.Tensor]:
    """The policy weights after cloning plus one DAgger round (sampled learner) on the tiny split."""
    import functools

    from sb3_egonav.make import make_env

    env_fn = functools.partial(make_env, "habitat2019", "tiny", seed=0, width=16, height=16)
    model = FastRecurrentPPO("EgoNavLstmPolicy", DummyVecEnv([env_fn]), seed=0,
                             policy_kwargs=dict(lstm_hidden_size=16))
    res = behaviour_cloning(model, env_fn, n_episodes=2, epochs=1, dagger_iters=1, dagger_episodes=3,
                            beta=0.8, dagger_max_steps=60, seed=0, n_workers=n_workers)
    assert res.n_episodes == 5 and len(res.mixed_success) == 1
    assert set(res.seconds) == {"expert", "dagger", "train"} and all(t > 0 for t in res.seconds.values())
    # the work behind those times: the episodes' steps, and one epoch on the expert's before
    # one on all of them
    expert, dagger = res.steps["expert"], res.steps["dagger"]
    assert expert + dagger == res.n_steps and 0 < dagger <= 3 * 60
    assert res.steps["train"] == expert + (expert + dagger)
    return {k: v.detach().clone() for k, v in model.policy.state_dict().items()}


def test_dagger_is_reproducible_and_independent_of_the_worker_count() -> None:
    """DAgger's episodes are seeded by index: two runs with 2 workers, and one with 1, give the
    same weights, bit for bit."""
    two, again, one = _dagger_weights(2), _dagger_weights(2), _dagger_weights(1)
    for name, value in two.items():
        assert th.equal(value, again[name]), name
        assert th.equal(value, one[name]), name
