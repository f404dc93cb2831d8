"""`make_env` with each localization source, and `make_vec_env`."""

from __future__ import annotations

import numpy as np
import pytest

import sb3_egonav
from sb3_egonav.actions import MOVE_FORWARD, TURN_LEFT


def _goal_after_moves(env, episode_index: int):
    obs, info = env.reset(seed=0, options={"episode_index": episode_index})
    first = obs["pointgoal"].copy()
    collided = False
    for a in (MOVE_FORWARD, TURN_LEFT, MOVE_FORWARD, MOVE_FORWARD):
        obs, _, _, _, info = env.step(a)
        collided |= info["collided"]
    return first, obs["pointgoal"], env.unwrapped.pointgoal(), collided


@pytest.fixture(scope="module")
def open_and_wall_episodes() -> tuple[int, int]:
    """Indices of a tiny episode whose test moves collide with nothing, and of one where they
    hit a wall (found by running the moves, not assumed)."""
    env = sb3_egonav.make_env("habitat2019", "tiny", width=16, height=16)
    try:
        found: dict[bool, int] = {}
        for i in range(len(env.unwrapped.episodes)):
            found.setdefault(_goal_after_moves(env, i)[3], i)
            if len(found) == 2:
                return found[False], found[True]
    finally:
        env.close()
    pytest.fail("no tiny episode with (and one without) a collision in the test moves")


@pytest.mark.parametrize(
    "localization, odometer", [("gt", None), ("none", None), ("dead_reckoning", None), ("ego", "oracle")]
)
def test_make_env_localizations(localization, odometer, open_and_wall_episodes):
    open_ep, wall_ep = open_and_wall_episodes
    env = sb3_egonav.make_env("habitat2019", "tiny", localization=localization, odometer=odometer,
                              width=16, height=16)
    try:
        assert env.observation_space.contains(env.reset(seed=0)[0])
        first, now, true_goal, collided = _goal_after_moves(env, open_ep)
        assert not collided
        assert now.shape == (2,) and now.dtype == np.float32
        if localization == "none":
            np.testing.assert_allclose(now, first)  # held fixed at the start's reading
            assert not np.allclose(now, true_goal, atol=1e-3)
        else:
            # GT, oracle VO and (noiseless, collision-free) dead reckoning track the goal
            np.testing.assert_allclose(now, true_goal, atol=1e-4)
        _, now, true_goal, collided = _goal_after_moves(env, wall_ep)
        assert collided
        if localization in ("gt", "ego"):
            np.testing.assert_allclose(now, true_goal, atol=1e-4)
        else:  # dead reckoning does not know about the collisions
            assert not np.allclose(now, true_goal, atol=1e-3)
    finally:
        env.close()


def test_make_env_errors():
    with pytest.raises(ValueError, match=r"unknown localization 'gps'.*dead_reckoning"):
        sb3_egonav.make_env("habitat2019", "tiny", localization="gps")
    with pytest.raises(ValueError, match=r"unknown preset 'habitat'.*habitat2019"):
        sb3_egonav.make_env("habitat", "tiny")
    with pytest.raises(ValueError, match=r"unknown split 'validation'.*val"):
        sb3_egonav.make_env("habitat2019", "validation")
    with pytest.raises(ValueError, match="only used with localization='ego'"):
        sb3_egonav.make_env("habitat2019", "tiny", localization="gt", odometer="oracle")
    with pytest.raises(ValueError, match="unknown env keyword"):
        sb3_egonav.make_env("habitat2019", "tiny", widht=16)


@pytest.mark.parametrize("vec_env_cls", ["dummy", "subproc"])
def test_make_vec_env(vec_env_cls):
    venv = sb3_egonav.make_vec_env(2, "habitat2019", "tiny", seed=3, vec_env_cls=vec_env_cls,
                                   width=16, height=16)
    try:
        assert venv.num_envs == 2
        obs = venv.reset()
        assert obs["depth"].shape == (2, 1, 16, 16)
        assert obs["pointgoal"].shape == (2, 2)
        for _ in range(3):
            obs, rewards, dones, infos = venv.step(np.array([MOVE_FORWARD, TURN_LEFT]))
        assert rewards.shape == (2,) and len(infos) == 2
        assert all("pose" in i for i in infos)
        # env i is seeded with seed + i: the two envs are not copies of each other
        assert not np.array_equal(infos[0]["pose"], infos[1]["pose"])
    finally:
        venv.close()


def test_make_vec_env_errors():
    with pytest.raises(ValueError, match="n_envs"):
        sb3_egonav.make_vec_env(0, "habitat2019", "tiny")
    with pytest.raises(ValueError, match="vec_env_cls"):
        sb3_egonav.make_vec_env(2, "habitat2019", "tiny", vec_env_cls="mpi")
    with pytest.raises(ValueError, match="unknown env keyword"):
        sb3_egonav.make_vec_env(2, "habitat2019", "tiny", vec_env_cls="dummy", fov=90)


def test_egl_devices_are_checked_and_set_in_each_worker() -> None:
    for bad, match in (([], "non-empty"), ([-1], ">= 0"), ([0.5], "indices")):
        with pytest.raises(ValueError, match=match):
            sb3_egonav.make_vec_env(2, "habitat2019", "tiny", vec_env_cls="subproc", renderer="egl", egl_devices=bad)
    with pytest.raises(ValueError, match="renderer='egl'"):
        sb3_egonav.make_vec_env(2, "habitat2019", "tiny", vec_env_cls="subproc", egl_devices=[0])
    with pytest.raises(ValueError, match="one EGL device"):
        sb3_egonav.make_vec_env(2, "habitat2019", "tiny", vec_env_cls="dummy", renderer="egl", egl_devices=[0, 1])
    try:  # where EGL renders (a GPU driver or Mesa's software EGL), the workers render through it
        probe = sb3_egonav.make_env("habitat2019", "tiny", renderer="egl", width=16, height=16)
        probe.reset(seed=0)
        probe.close()
    except RuntimeError as exc:
        pytest.skip(f"no EGL here: {exc}")
    venv = sb3_egonav.make_vec_env(4, "habitat2019", "tiny", vec_env_cls="batched", workers=2, renderer="egl",
                                   egl_devices=[0], width=16, height=16)
    try:
        obs = venv.reset()
        assert float(obs["depth"].std()) > 0  # not blank
    finally:
        venv.close()


def test_make_env_builds_a_refined_bundled_odometer() -> None:
    pytest.importorskip("small_gicp")
    from sb3_egonav.agents.classic import GeometricOdometer
    from sb3_egonav.odometry.odometer import Odometer
    from sb3_egonav.pretrained import available

    if "noisy" not in available():
        pytest.skip("the noisy odometer is not bundled")
    env = sb3_egonav.make_env("noisy", "tiny", localization="ego", odometer="pretrained:noisy+gicp")
    try:
        assert isinstance(env.odometer, GeometricOdometer) and isinstance(env.odometer.initial, Odometer)
        env.reset(seed=0)
        env.step(1)
    finally:
        env.close()


def test_with_odometer_camera_gives_a_checkpoint_its_own_size_only_when_needed() -> None:
    from sb3_egonav.make import with_odometer_camera

    need = with_odometer_camera("noisy", "ego", "pretrained:noisy+manhattan", {"width": 32, "height": 32})
    assert need == {"width": 32, "height": 32, "odometer_width": 64, "odometer_height": 64}
    assert with_odometer_camera("noisy", "ego", "pretrained:noisy", {}) == {}  # the policy's size already
    assert with_odometer_camera("noisy", "ego", "oracle", {"width": 32, "height": 32}) == {"width": 32, "height": 32}
    assert with_odometer_camera("noisy", "gt", None, {"width": 32, "height": 32}) == {"width": 32, "height": 32}
    given = {"width": 32, "height": 32, "odometer_width": 48, "odometer_height": 48}
    assert with_odometer_camera("noisy", "ego", "pretrained:noisy", given) is given  # the user's choice
    with pytest.raises(FileNotFoundError):
        with_odometer_camera("noisy", "ego", "/no/such/odometer.pt", {})


def test_with_odometer_camera_gives_an_rgbd_checkpoint_rgb_only_when_needed() -> None:
    from sb3_egonav.make import with_odometer_camera

    class _RGBD:
        contract = {"width": 32, "height": 32, "channels": "rgbd"}

    assert with_odometer_camera("noisy", "ego", _RGBD(), {"width": 32, "height": 32}) == {
        "width": 32, "height": 32, "odometer_rgb": True}
    assert with_odometer_camera("noisy", "ego", _RGBD(), {"width": 64, "height": 64, "rgb": True}) == {
        "width": 64, "height": 64, "rgb": True, "odometer_width": 32, "odometer_height": 32}
    given = {"width": 32, "height": 32, "odometer_rgb": False}
    assert with_odometer_camera("noisy", "ego", _RGBD(), given) is given  # the user's choice
