"""The rollout engine's episode loop on a counting env: reset, hooks, step limit, stop action."""

from __future__ import annotations

from types import SimpleNamespace

import pytest

from sb3_egonav.rollout.loop import FALLBACK_STEP_LIMIT, Step, play_episode, run_steps, step_limit


class CountingEnv:
    """Observation = steps taken; the episode terminates when action 0 is stepped and is
    truncated at ``limit`` steps (``limit=None``: never)."""

    def __init__(self, limit: int | None = None, spec_limit: int | None = None) -> None:
        self.limit = limit
        self.spec = SimpleNamespace(max_episode_steps=spec_limit)
        self.unwrapped = SimpleNamespace(config=SimpleNamespace(max_episode_steps=limit))
        self.calls: list[tuple] = []

    def reset(self, seed=None, options=None):
        self.t = 0
        self.calls.append(("reset", seed, options))
        return self.t, {"reset": True}

    def step(self, action):
        self.calls.append(("step", action))
        self.t += 1
        terminated = action == 0
        truncated = not terminated and self.limit is not None and self.t >= self.limit
        return self.t, float(self.t), terminated, truncated, {"t": self.t}


class Script:
    """Plays a fixed list of actions (then 1 forever) and records its resets and observations."""

    def __init__(self, actions):
        self.actions, self.log, self.i = list(actions), [], 0

    def reset(self, seed):
        self.log.append(("reset", seed))
        self.i = 0

    def act(self, obs):
        self.log.append(("act", obs))
        a = self.actions[self.i] if self.i < len(self.actions) else 1
        self.i += 1
        return a


def test_play_episode_order_and_hooks() -> None:
    env, agent, seen = CountingEnv(limit=50), Script([1, 2, 0]), []
    end = play_episode(env, agent, seed=5, options={"episode_index": 3}, agent_seed=9,
                       on_reset=lambda obs, info: seen.append(("start", obs, info)),
                       on_step=seen.append)
    assert env.calls == [("reset", 5, {"episode_index": 3}), ("step", 1), ("step", 2), ("step", 0)]
    assert agent.log == [("reset", 9), ("act", 0), ("act", 1), ("act", 2)]
    assert seen[0] == ("start", 0, {"reset": True})
    assert seen[1:] == [Step(t, t, a, t + 1, float(t + 1), a == 0, False, {"t": t + 1})
                        for t, a in enumerate([1, 2, 0])]
    assert (end.steps, end.obs, end.terminated, end.truncated, end.stopped) == (3, 3, True, False, False)
    assert end.done and not end.cut and end.info == {"t": 3}


def test_truncation_cut_and_stop_action() -> None:
    end = play_episode(CountingEnv(limit=4), Script([]))
    assert (end.steps, end.truncated, end.cut) == (4, True, False)
    end = play_episode(CountingEnv(limit=40), Script([]), max_steps=6)
    assert (end.steps, end.done, end.cut) == (6, False, True)
    env = CountingEnv(limit=40)
    end = play_episode(env, Script([1, 1, 0]), stop_action=0, on_step=lambda s: None)
    assert (end.steps, end.stopped, end.done, end.cut) == (2, True, False, False)
    assert ("step", 0) not in env.calls  # the stop action is not stepped
    stopped_at_once = play_episode(CountingEnv(), Script([0]), stop_action=0)
    assert stopped_at_once.steps == 0 and stopped_at_once.info == {"reset": True}


def test_run_steps_goes_on_from_an_observation() -> None:
    env = CountingEnv(limit=10)
    obs, info = env.reset(seed=1)
    env.step(1)
    end = run_steps(env, Script([2, 0]), 1, info, max_steps=5)
    assert end.steps == 2 and end.terminated and end.obs == 3


def test_step_limit() -> None:
    assert step_limit(CountingEnv(limit=30)) == 30
    assert step_limit(CountingEnv(limit=30, spec_limit=60)) == 60  # the larger one
    assert step_limit(CountingEnv()) == FALLBACK_STEP_LIMIT
    with pytest.raises(AttributeError):
        step_limit(object())
