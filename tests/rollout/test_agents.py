"""The agent protocol and the binding of agent forms (no env needed beyond an action space)."""

from __future__ import annotations

from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest

from sb3_egonav.agents import RandomAgent
from sb3_egonav.rollout.agents import (
    _ActRunner,
    _PredictRunner,
    default_agent_name,
    make_runner,
    reset_agent,
    resolve_agent,
)

ENV = SimpleNamespace(action_space=None)


class Seeded:
    def __init__(self) -> None:
        self.rng = np.random.default_rng(0)
        self.resets = 0

    def reset(self) -> None:
        self.resets += 1


class TakesSeed:
    def __init__(self) -> None:
        self.seeds: list = []

    def reset(self, seed=None) -> None:
        self.seeds.append(seed)


def test_reset_agent_reseeds_unless_told_not_to() -> None:
    a = Seeded()
    reset_agent(a, 5)
    assert a.resets == 1 and a.rng.random() == np.random.default_rng(5).random()
    b = Seeded()
    reset_agent(b, 5, reseed=False)  # behaviour cloning's experts keep their own stream
    assert b.resets == 1 and b.rng.random() == np.random.default_rng(0).random()
    c = TakesSeed()
    reset_agent(c, 3)
    reset_agent(c, None)
    assert c.seeds == [3, None]
    r = RandomAgent(seed=1)
    reset_agent(r, 8)  # no reset(): seed() is used
    assert r.act() == RandomAgent(seed=8).act()
    reset_agent(object(), 4)  # nothing to reset: nothing happens


def test_make_runner_binds_every_form() -> None:
    class Forward:
        def predict(self, obs, state, episode_start, deterministic):
            return np.array([1]), state

    class Privileged:
        def act(self):
            return 2

    class Looks:
        def act(self, obs):
            return int(obs)

    assert isinstance(make_runner(Forward(), ENV), _PredictRunner)
    assert make_runner(Forward(), ENV).act(None) == 1
    assert make_runner(Privileged(), ENV).act("ignored") == 2
    assert make_runner(lambda env: Looks(), ENV).act(3) == 3  # a factory
    random = make_runner("random", ENV)
    assert isinstance(random, _PredictRunner) and isinstance(random.model, RandomAgent)
    assert isinstance(make_runner(Privileged(), ENV), _ActRunner)
    random.reset(11)
    first = [random.act(None) for _ in range(5)]
    random.reset(11)
    assert [random.act(None) for _ in range(5)] == first  # reseeded per episode
    with pytest.raises(TypeError, match="neither predict"):
        make_runner(lambda env: object(), ENV)


def test_names(tmp_path: Path) -> None:
    zip_path = tmp_path / "policy.zip"
    zip_path.write_bytes(b"")
    assert resolve_agent("expert") == "expert"
    assert resolve_agent(str(tmp_path / "policy")) == str(zip_path)  # the suffix may be left out
    with pytest.raises(ValueError, match="unknown agent 'nobody'"):
        resolve_agent("nobody")
    assert default_agent_name("pretrained:gt_policy") == "gt_policy"
    assert default_agent_name(zip_path) == "policy"
    assert default_agent_name(RandomAgent) == "RandomAgent"


def test_a_model_for_another_camera_is_refused_naming_the_observation() -> None:
    """A policy trained on 16x16 depth, bound to a 32x32 env, fails at once with the shapes, not
    in a reshape inside its network; the env it was made for binds."""
    from sb3_contrib import RecurrentPPO

    import sb3_egonav

    small = sb3_egonav.make_env("habitat2019", "tiny", width=16, height=16)
    big = sb3_egonav.make_env("habitat2019", "tiny", width=32, height=32)
    model = RecurrentPPO("MultiInputLstmPolicy", small, n_steps=8, policy_kwargs=dict(lstm_hidden_size=8))
    make_runner(model, small)
    with pytest.raises(ValueError, match=r"'depth': the model reads \(1, 16, 16\) float32, the env gives \(1, 32, 32\)"):
        make_runner(model, big)
    small.close()
    big.close()
