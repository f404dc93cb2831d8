"""PrivilegedTargets: true goal / egomotion targets in the observation."""

from __future__ import annotations

import math

import numpy as np
import pytest

from sb3_egonav.actions import MOVE_FORWARD, TURN_LEFT
from sb3_egonav.geometry import world_to_agent
from sb3_egonav.wrappers.privileged import PrivilegedTargets
from tests.policies.fakes import FakePointNavEnv


def test_goal_target_is_true_goal_in_agent_frame() -> None:
    env = PrivilegedTargets(FakePointNavEnv(8, 8), kind="goal")
    assert env.observation_space["privileged"].shape == (3,)
    obs, info = env.reset(seed=0)
    assert env.observation_space.contains(obs)
    for a in (MOVE_FORWARD, TURN_LEFT, MOVE_FORWARD):
        obs, _, _, _, info = env.step(a)
        gx, gy = world_to_agent(info["pose"], info["goal"])
        np.testing.assert_allclose(obs["privileged"], [gx, gy, 1.0], atol=1e-6)
        # equals the GT pointgoal in cartesian form
        d, ang = obs["pointgoal"]
        np.testing.assert_allclose(obs["privileged"][:2], [d * math.cos(ang), d * math.sin(ang)], atol=1e-5)


def test_polar_and_ego_targets() -> None:
    env = PrivilegedTargets(FakePointNavEnv(8, 8), kind="goal", target="polar")
    obs, _ = env.reset(seed=1)
    np.testing.assert_allclose(obs["privileged"][:2], obs["pointgoal"], atol=1e-5)
    env = PrivilegedTargets(FakePointNavEnv(8, 8), kind="ego")
    obs, _ = env.reset(seed=1)
    np.testing.assert_array_equal(obs["privileged"], [0, 0, 0, 0, 1])
    obs, _, _, _, info = env.step(TURN_LEFT)
    np.testing.assert_allclose(obs["privileged"][:4], info["egomotion"], atol=1e-6)
    assert obs["privileged"][3] == pytest.approx(math.radians(30), abs=1e-6)
    zeros = PrivilegedTargets(FakePointNavEnv(8, 8), kind="ego", zeros=True)
    obs, _ = zeros.reset(seed=0)
    assert not obs["privileged"].any()


def test_real_env_goal_target() -> None:
    from sb3_egonav.make import make_env

    env = PrivilegedTargets(make_env(split="tiny", localization="none", width=16, height=16), "goal")
    obs, info = env.reset(seed=0)
    for _ in range(5):
        obs, _, term, trunc, info = env.step(MOVE_FORWARD)
        np.testing.assert_allclose(obs["privileged"][:2], world_to_agent(info["pose"], info["goal"]), atol=1e-5)
        if term or trunc:
            break
    env.close()


def test_bad_arguments() -> None:
    with pytest.raises(ValueError, match="goal, ego"):
        PrivilegedTargets(FakePointNavEnv(8, 8), kind="pose")
    with pytest.raises(ValueError, match="cartesian, polar"):
        PrivilegedTargets(FakePointNavEnv(8, 8), target="spherical")
    with pytest.raises(ValueError, match="already"):
        PrivilegedTargets(PrivilegedTargets(FakePointNavEnv(8, 8)))
