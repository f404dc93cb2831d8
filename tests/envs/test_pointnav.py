"""`PointNavEnv`: the env checkers on every registered id, the observation / info contract,
episode end, reward, determinism, reset options and bad inputs."""

from __future__ import annotations

import math
import warnings

import gymnasium
import numpy as np
import pytest

import sb3_egonav
from sb3_egonav import geometry
from sb3_egonav.actions import MOVE_FORWARD, NO_ACTION, STOP, TURN_LEFT, TURN_RIGHT
from sb3_egonav.agents import ShortestPathExpert
from sb3_egonav.envs.pointnav import PointNavEnv

INFO_KEYS = {"pose", "egomotion", "collided", "distance_to_goal", "scene_id", "episode_id", "goal", "start_pose"}
METRIC_KEYS = {"success", "spl", "softspl", "distance_to_goal", "path_length", "collisions", "geodesic_start"}


@pytest.mark.parametrize("env_id", sorted(sb3_egonav.ENV_IDS))
def test_gymnasium_check_env(env_id):
    from gymnasium.utils.env_checker import check_env

    env = gymnasium.make(env_id, split="tiny", width=32, height=32, render_mode="rgb_array")
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            check_env(env.unwrapped, skip_render_check=False)
            check_env(env, skip_render_check=False)
    finally:
        env.close()


@pytest.mark.parametrize("env_id", sorted(sb3_egonav.ENV_IDS))
def test_sb3_check_env(env_id):
    from stable_baselines3.common.env_checker import check_env

    env = gymnasium.make(env_id, split="tiny", width=32, height=32)
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            check_env(env, warn=True)
    finally:
        env.close()


def test_make_with_module_prefix():
    env = gymnasium.make("sb3_egonav:sb3_egonav/PointNav-v0", split="tiny", width=16, height=16)
    obs, _ = env.reset(seed=0)
    assert env.observation_space.contains(obs)
    assert env.spec.max_episode_steps == 500
    env.close()


def test_observation_contents(tiny_env_factory):
    env = tiny_env_factory(width=24, height=16, rgb=True)
    base = env.unwrapped
    obs, info = env.reset(seed=3)
    assert set(obs) == {"depth", "rgb", "pointgoal", "prev_action"}
    assert obs["depth"].shape == (1, 16, 24) and obs["depth"].dtype == np.float32
    assert obs["rgb"].shape == (3, 16, 24) and obs["rgb"].dtype == np.uint8
    assert obs["pointgoal"].shape == (2,) and obs["pointgoal"].dtype == np.float32
    assert obs["prev_action"] == NO_ACTION
    assert env.observation_space.contains(obs)
    for a in [MOVE_FORWARD, TURN_LEFT, TURN_RIGHT, MOVE_FORWARD, MOVE_FORWARD]:
        obs, _, _, _, info = env.step(a)
        assert obs["prev_action"] == a
        d = obs["depth"]
        assert 0.0 <= d.min() and d.max() <= 1.0
        assert d.std() > 0.0  # a house, not a blank image
        # depth is (clip(z, min, max) - min) / (max - min) of the rendered metres
        cfg = base.config
        expect = (np.clip(base._last_depth_m, cfg.min_depth, cfg.max_depth) - cfg.min_depth) / (
            cfg.max_depth - cfg.min_depth
        )
        np.testing.assert_allclose(d[0], expect, atol=1e-6)
        # GT point goal in the current agent frame, polar
        gx, gy = geometry.world_to_agent(info["pose"], info["goal"])
        assert obs["pointgoal"] == pytest.approx(geometry.cartesian_to_polar(gx, gy), abs=1e-5)
        assert env.observation_space.contains(obs)


def test_info_every_step_and_metrics_at_end(tiny_env_factory):
    env = tiny_env_factory()
    _, info = env.reset(seed=0, options={"episode_index": 2})
    assert INFO_KEYS <= set(info)
    assert "metrics" not in info  # nothing happened yet
    ep = env.unwrapped.episode
    assert info["episode_id"] == ep.episode_id and info["scene_id"] == ep.scene_id
    np.testing.assert_allclose(info["start_pose"], ep.start)
    np.testing.assert_allclose(info["pose"][:2], ep.start[:2])
    assert info["distance_to_goal"] == pytest.approx(ep.geodesic_distance, abs=0.05)
    prev = info["pose"]
    for a in [MOVE_FORWARD, TURN_LEFT, MOVE_FORWARD, TURN_RIGHT, MOVE_FORWARD]:
        _, _, term, trunc, info = env.step(a)
        assert INFO_KEYS <= set(info)
        # metrics so far, as if the episode ended now without STOP: never a success
        assert info["metrics"]["steps"] == env.unwrapped._steps and info["is_success"] == 0.0
        assert info["pose"].dtype == np.float64 and info["pose"].shape == (3,)
        assert info["egomotion"].dtype == np.float64 and info["egomotion"].shape == (4,)
        assert isinstance(info["collided"], bool)
        assert isinstance(info["distance_to_goal"], float)
        np.testing.assert_allclose(info["egomotion"], geometry.egomotion(prev, info["pose"]), atol=1e-12)
        # noiseless: turns are exactly 10 degrees in place, free forward moves exactly 0.25 m
        if a in (TURN_LEFT, TURN_RIGHT):
            sign = 1.0 if a == TURN_LEFT else -1.0
            np.testing.assert_allclose(info["egomotion"], [0, 0, 0, sign * math.radians(10)], atol=1e-12)
        elif not info["collided"]:
            np.testing.assert_allclose(info["egomotion"], [0.25, 0, 0, 0], atol=1e-9)
        prev = info["pose"]
        assert not (term or trunc)
    _, _, term, trunc, info = env.step(STOP)
    assert term and not trunc
    assert METRIC_KEYS <= set(info["metrics"])
    assert info["is_success"] in (0.0, 1.0)
    assert info["metrics"]["geodesic_start"] == pytest.approx(ep.geodesic_distance, abs=0.05)


def _run_expert(env, options=None):
    obs, info = env.reset(seed=0, options=options)
    expert = ShortestPathExpert(env)
    d0 = info["distance_to_goal"]
    rewards = []
    while True:
        obs, r, term, trunc, info = env.step(expert.act())
        rewards.append(r)
        if term or trunc:
            return d0, rewards, term, trunc, info


def test_stop_success_and_reward_sum(tiny_env_factory):
    env = tiny_env_factory()
    slack = env.unwrapped.config.slack_reward
    d0, rewards, term, trunc, info = _run_expert(env, {"episode_index": 0})
    assert term and not trunc
    assert info["distance_to_goal"] < env.unwrapped.config.success_distance
    assert info["is_success"] == 1.0 and info["metrics"]["success"] == 1.0
    assert sum(rewards) == pytest.approx((d0 - info["distance_to_goal"]) + slack * len(rewards) + 1.0, abs=1e-9)
    assert 0.0 < info["metrics"]["spl"] <= 1.0
    # STOP at the start: terminated, no success (episodes start >= 1 m away)
    _, info = env.reset(seed=0, options={"episode_index": 0})
    _, r, term, trunc, info = env.step(STOP)
    assert term and not trunc and info["is_success"] == 0.0 and info["metrics"]["spl"] == 0.0
    assert r == pytest.approx(slack)


def test_success_needs_the_success_distance(tiny_env_factory):
    """STOP short of the success radius (the expert told to stop below 0.45 m) is a failure;
    the same env with a 0.5 m success distance counts the same stop as a success."""
    for success_distance, expect in ((0.2, 0.0), (0.5, 1.0)):
        env = tiny_env_factory(success_distance=success_distance)
        env.reset(seed=0, options={"episode_index": 1})
        expert = ShortestPathExpert(env, stop_margin=success_distance - 0.45)
        while True:
            _, _, term, trunc, info = env.step(expert.act())
            if term or trunc:
                break
        assert term
        assert 0.2 <= info["distance_to_goal"] < 0.45
        assert info["is_success"] == expect
        assert info["metrics"]["success"] == expect


def test_a_smaller_reward_radius_pays_only_the_nearer_stop(tiny_env_factory):
    """With reward_success_distance 0.1 m, a STOP 0.12-0.2 m from the goal is still a success in
    the metrics but earns no success reward; a STOP within 0.1 m earns it."""
    for margin, paid in ((0.2 - 0.2, False), (0.2 - 0.1, True)):
        env = tiny_env_factory(reward_success_distance=0.1)
        _, info = env.reset(seed=0, options={"episode_index": 0})
        expert = ShortestPathExpert(env, stop_margin=margin)
        d_prev, rewards = info["distance_to_goal"], []
        while True:
            _, r, term, trunc, info = env.step(expert.act())
            step_shaping = d_prev - info["distance_to_goal"] + env.unwrapped.config.slack_reward
            rewards.append(r - step_shaping)
            d_prev = info["distance_to_goal"]
            if term or trunc:
                break
        assert term and info["is_success"] == 1.0
        assert (info["distance_to_goal"] < 0.1) == paid, info["distance_to_goal"]
        assert rewards[-1] == pytest.approx(1.0 if paid else 0.0, abs=1e-9)
        assert all(abs(x) < 1e-9 for x in rewards[:-1])


def test_truncation_with_metrics(tiny_env_factory):
    env = tiny_env_factory(max_episode_steps=7)
    _, info = env.reset(seed=0)
    d0 = info["distance_to_goal"]
    total = 0.0
    for i in range(7):
        _, r, term, trunc, info = env.step(TURN_LEFT if i % 2 else MOVE_FORWARD)
        total += r
        assert not term
        assert trunc == (i == 6)
    assert METRIC_KEYS <= set(info["metrics"])
    assert info["is_success"] == 0.0
    assert total == pytest.approx(d0 - info["distance_to_goal"] - 0.01 * 7, abs=1e-9)
    with pytest.raises(RuntimeError, match="reset"):
        env.step(MOVE_FORWARD)


def test_gymnasium_make_step_limit_keeps_metrics():
    env = gymnasium.make("sb3_egonav/PointNav-v0", split="tiny", width=16, height=16, max_episode_steps=5)
    env.reset(seed=0)
    for _ in range(5):
        _, _, term, trunc, info = env.step(TURN_LEFT)
    env.close()
    assert trunc
    assert "metrics" in info and "is_success" in info


def _rollout(env, seed: int, actions):
    obs, info = env.reset(seed=seed)
    out = [(obs, info["pose"])]
    for a in actions:
        obs, r, term, trunc, info = env.step(a)
        out.append((obs, info["pose"], r))
        if term or trunc:
            obs, info = env.reset()
            out.append((obs, info["pose"]))
    return out


@pytest.mark.parametrize("preset", ["habitat2019", "noisy", "challenge2020"])
def test_seeded_determinism(tiny_env_factory, preset):
    rgb = preset == "challenge2020"
    actions = np.random.default_rng(0).choice([1, 1, 2, 3], size=40).tolist()
    a = _rollout(tiny_env_factory(preset, rgb=rgb), 11, actions)
    b = _rollout(tiny_env_factory(preset, rgb=rgb), 11, actions)
    assert len(a) == len(b)
    for sa, sb in zip(a, b):
        for key in sa[0]:
            np.testing.assert_array_equal(sa[0][key], sb[0][key])
        np.testing.assert_array_equal(sa[1], sb[1])
        assert sa[2:] == sb[2:]
    c = _rollout(tiny_env_factory(preset, rgb=rgb), 12, actions)
    assert any(not np.array_equal(sa[1], sc[1]) for sa, sc in zip(a, c))
    if preset != "habitat2019":  # noise: same episode, different seed -> different trajectory
        env1, env2 = tiny_env_factory(preset), tiny_env_factory(preset)
        env1.reset(seed=1, options={"episode_index": 0})
        env2.reset(seed=2, options={"episode_index": 0})
        for _ in range(5):
            _, _, _, _, i1 = env1.step(MOVE_FORWARD)
            _, _, _, _, i2 = env2.step(MOVE_FORWARD)
        assert not np.array_equal(i1["pose"], i2["pose"])


def test_make_env_seed_is_reproducible():
    poses = []
    for _ in range(2):
        env = sb3_egonav.make_env("noisy", "tiny", seed=5, width=16, height=16)
        _, info = env.reset()
        for _ in range(5):
            _, _, _, _, info = env.step(MOVE_FORWARD)
        poses.append(info["pose"])
        env.close()
    np.testing.assert_array_equal(poses[0], poses[1])


def test_reset_options(tiny_env_factory):
    env = tiny_env_factory()
    base = env.unwrapped
    eps = base.episodes
    assert len(eps) == 30
    _, info = env.reset(options={"episode_index": 4})
    assert info["episode_id"] == eps[4].episode_id
    _, info = env.reset(options={"episode_id": eps[17].episode_id})
    assert info["episode_id"] == eps[17].episode_id
    _, info = env.reset(options={"episode": eps[9]})
    assert info["episode_id"] == eps[9].episode_id
    with pytest.raises(ValueError, match="out of range"):
        env.reset(options={"episode_index": 30})
    with pytest.raises(ValueError, match="out of range"):
        env.reset(options={"episode_index": -1})
    with pytest.raises(ValueError, match="unknown episode_id"):
        env.reset(options={"episode_id": "nope"})
    with pytest.raises(ValueError, match="unknown reset option"):
        env.reset(options={"episode_idx": 1})
    with pytest.raises(TypeError, match="Episode"):
        env.reset(options={"episode": {"episode_id": "x"}})
    # random episodes cover more than one scene
    scenes = {env.reset(seed=s)[1]["scene_id"] for s in range(12)}
    assert len(scenes) >= 2


def test_step_before_reset_and_bad_actions(tiny_env_factory):
    env = tiny_env_factory()
    with pytest.raises(RuntimeError, match="reset"):
        env.unwrapped.step(MOVE_FORWARD)
    env.reset(seed=0)
    for bad in (4, -1, 7):
        with pytest.raises(ValueError, match="action"):
            env.unwrapped.step(bad)
    for bad in (1.5, "forward", np.array([1, 2])):
        with pytest.raises(ValueError, match="action"):
            env.unwrapped.step(bad)
    # accepted forms: numpy integers and 1-element arrays
    env.unwrapped.step(np.int64(2))
    env.unwrapped.step(np.array([3]))
    _, _, term, _, _ = env.unwrapped.step(STOP)
    assert term
    with pytest.raises(RuntimeError, match="reset"):
        env.unwrapped.step(MOVE_FORWARD)


def test_non_finite_depth_or_pose_is_an_error_naming_the_episode(tiny_env_factory, monkeypatch):
    """A NaN depth pixel (np.clip keeps it) or pose never reaches the policy silently."""
    from sb3_egonav.envs import pointnav

    env = tiny_env_factory()
    base = env.unwrapped
    base.reset(seed=0)
    render = base.world.render

    def nan_render(x, y, yaw):
        depth, rgb = render(x, y, yaw)
        depth = depth.copy()
        depth[3, 5] = np.nan
        return depth, rgb

    monkeypatch.setattr(base.world, "render", nan_render)
    with pytest.raises(RuntimeError, match=r"1 depth pixels are not finite .*episode .*step 1"):
        base.step(TURN_LEFT)
    monkeypatch.setattr(base.world, "render", render)
    base.reset(seed=0)
    monkeypatch.setattr(pointnav, "move", lambda grid, pose, delta, sliding: ((math.nan, 0.0, 0.0), False))
    with pytest.raises(RuntimeError, match=r"non-finite pose .*scene"):
        base.step(MOVE_FORWARD)


def test_render(tiny_env_factory):
    env = tiny_env_factory(render_mode="rgb_array")
    env.reset(seed=0)
    env.step(MOVE_FORWARD)
    frame = env.render()
    assert frame.dtype == np.uint8 and frame.ndim == 3 and frame.shape[2] == 3
    assert frame.shape[0] == 256 and frame.shape[1] > 256
    assert len(np.unique(frame.reshape(-1, 3), axis=0)) > 5
    quiet = tiny_env_factory()
    quiet.reset(seed=0)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        assert quiet.unwrapped.render() is None


def test_constructor_errors():
    from sb3_egonav.envs.pointnav import PointNavEnv

    with pytest.raises(ValueError, match=r"unknown split 'dev'.*tiny"):
        PointNavEnv("habitat2019", "dev")
    with pytest.raises(ValueError, match="render_mode"):
        PointNavEnv("habitat2019", "tiny", render_mode="human")
    with pytest.raises(ValueError, match="unknown preset"):
        PointNavEnv("bogus", "tiny")
    with pytest.raises(TypeError, match="Episode"):
        _ = PointNavEnv("habitat2019", "tiny", episodes=[1, 2]).episodes
    with pytest.raises(ValueError, match="empty"):
        _ = PointNavEnv("habitat2019", "tiny", episodes=[]).episodes


def test_episodes_from_file(tiny_env_factory, tmp_path):
    from sb3_egonav.tasks.episodes import save_episodes

    env = tiny_env_factory()
    eps = list(env.unwrapped.episodes[:3])
    path = save_episodes(tmp_path / "mine.json.gz", eps)
    mine = tiny_env_factory(episodes=str(path))
    assert list(mine.unwrapped.episodes) == eps
    _, info = mine.reset(seed=0)
    assert info["episode_id"] in {e.episode_id for e in eps}


def test_sensor_contract(tiny_env_factory):
    env = tiny_env_factory("challenge2021", width=32, height=18)
    c = env.unwrapped.sensor_contract()
    assert c["width"] == 32 and c["height"] == 18 and c["hfov"] == 70.0
    assert c["camera_tilt"] == -20.0 and c["camera_height"] == 0.88
    assert c["preset"] == "challenge2021" and c["actuation_noise"] == "proportional"
    assert c["noise_multiplier"] == 0.5 and c["depth_noise"] > 0
    for key in ("min_depth", "max_depth", "rgb"):
        assert key in c
    fx, fy, cx, cy = env.unwrapped.camera.intrinsics()
    assert fx == pytest.approx(16.0 / math.tan(math.radians(35.0)))
    assert (cx, cy) == pytest.approx((15.5, 8.5))


def test_episodes_that_do_not_fit_the_scene_are_refused(tiny_env_factory):
    """Bad episodes fail at reset with an error naming the episode, never a silent metric."""
    import dataclasses

    env = tiny_env_factory()
    ep = env.unwrapped.episodes[0]
    env.reset(options={"episode_index": 0})
    grid = env.unwrapped.navgrid
    long_ep = dataclasses.replace(ep, geodesic_distance=ep.geodesic_distance * 1.05)
    with pytest.raises(ValueError, match=rf"episode {ep.episode_id}: its stored geodesic distance .* disagrees"):
        env.reset(options={"episode": long_ep})
    # a version-1 episode (older grid geometry, known to be long) is run on the exact distance
    old = dataclasses.replace(long_ep, geodesic_version=1)
    _, info = env.reset(options={"episode": old})
    assert info["distance_to_goal"] == pytest.approx(ep.geodesic_distance, rel=1e-9)
    wall = next((x, y) for x, y in ((grid.origin[0] + 0.01, grid.origin[1] + 0.01),) if not grid.is_navigable(x, y))
    for field, value in (("start", (*wall, 0.0)), ("goal", wall)):
        bad = dataclasses.replace(ep, **{field: value})
        with pytest.raises(ValueError, match=rf"episode {ep.episode_id}: {field} .* is not navigable"):
            env.reset(options={"episode": bad})


def test_version_1_episodes_stay_loadable_by_name():
    from sb3_egonav.tasks.splits import split_episodes

    old, new = split_episodes("tiny", version=1), split_episodes("tiny")
    assert len(old) == len(new) == 30
    assert {e.geodesic_version for e in old} == {1} and {e.geodesic_version for e in new} == {2}
    with pytest.raises(ValueError, match="version"):
        split_episodes("tiny", version=3)


def _walk(env, seed: int, n: int = 25):
    """Reset with ``seed`` and take ``n`` scripted moves; returns every (obs, info)."""
    out = [env.reset(seed=seed, options={"episode_index": 0})]
    for a in ([1, 1, 2, 1, 3] * n)[:n]:
        obs, _, term, trunc, info = env.step(a)
        out.append((obs, info))
        if term or trunc:
            break
    return out


def test_odometer_camera_leaves_the_policy_frames_and_motion_unchanged():
    """The odometer's own camera: its noise draws from another stream, so the policy's frames and
    the noisy motion equal those of the same env without it; its frames are that camera's."""
    plain = PointNavEnv("challenge2021", "tiny")
    both = PointNavEnv("challenge2021", "tiny", odometer_width=96, odometer_height=54)
    for (oa, ia), (ob, ib) in zip(_walk(plain, 5), _walk(both, 5)):
        np.testing.assert_array_equal(oa["depth"], ob["depth"])
        np.testing.assert_array_equal(ia["pose"], ib["pose"])
        assert "odometer_frame" not in ia and set(ob) == set(oa)
        frame = ib["odometer_frame"]["depth"]
        assert frame.shape == (1, 54, 96) and frame.dtype == np.float32 and 0 <= frame.min() <= frame.max() <= 1
    assert both.observation_space == plain.observation_space
    assert (both.odometer_contract()["width"], both.odometer_contract()["height"]) == (96, 54)
    assert both.sensor_contract() == plain.sensor_contract()
    assert plain.odometer_contract() == plain.sensor_contract()
    plain.close()
    both.close()


def test_odometer_camera_frames_are_those_of_an_env_at_that_size():
    """Noiseless: the odometer frame at every pose is the frame an env rendering at that size
    observes on the same path (the independent reference)."""
    both = PointNavEnv("habitat2019", "tiny", odometer_width=40, odometer_height=24)
    small = PointNavEnv("habitat2019", "tiny", width=40, height=24)
    for (_, ib), (os_, is_) in zip(_walk(both, 2), _walk(small, 2)):
        np.testing.assert_array_equal(ib["pose"], is_["pose"])
        np.testing.assert_array_equal(ib["odometer_frame"]["depth"], os_["depth"])
    both.close()
    small.close()


@pytest.mark.parametrize("kwargs, needle", [
    (dict(odometer_width=128), "together"),
    (dict(odometer_width=4, odometer_height=72), "odometer camera"),
    (dict(odometer_width=128.0, odometer_height=72), "odometer camera"),
])
def test_odometer_camera_errors_name_the_problem(kwargs, needle):
    with pytest.raises(ValueError, match=needle):
        PointNavEnv("challenge2021", "tiny", **kwargs)


def test_odometer_camera_of_the_policy_size_is_no_second_camera():
    env = PointNavEnv("challenge2021", "tiny", odometer_width=64, odometer_height=36)
    _, info = env.reset(seed=0)
    assert env.odometer_camera is None and "odometer_frame" not in info
    env.close()


@pytest.mark.parametrize("size", [{}, dict(odometer_width=40, odometer_height=24)])
def test_odometer_rgb_gives_the_odometer_the_rgb_an_rgb_env_sees(size):
    """``odometer_rgb``: the policy's observations stay depth only, and the odometer's frames
    carry the RGB (textured) that an env with ``rgb=True`` at that size observes on the same
    path (noiseless, the independent reference)."""
    env = PointNavEnv("habitat2019", "tiny", width=32, height=32, odometer_rgb=True, **size)
    w, h = (size["odometer_width"], size["odometer_height"]) if size else (32, 32)
    ref = PointNavEnv("habitat2019", "tiny", width=w, height=h, rgb=True)
    for (ob, ib), (oref, iref) in zip(_walk(env, 2), _walk(ref, 2)):
        np.testing.assert_array_equal(ib["pose"], iref["pose"])
        assert "rgb" not in ob
        np.testing.assert_array_equal(ib["odometer_frame"]["rgb"], oref["rgb"])
        np.testing.assert_array_equal(ib["odometer_frame"]["depth"], oref["depth"])
    assert "rgb" not in env.observation_space.spaces
    oc, sc = env.odometer_contract(), env.sensor_contract()
    assert (oc["rgb"], oc["textures"], oc["width"], oc["height"]) == (True, True, w, h)
    assert (sc["rgb"], sc["textures"]) == (False, False)
    env.close()
    ref.close()


def test_textures_false_gives_flat_colours_and_the_same_depth():
    flat = PointNavEnv("habitat2019", "tiny", width=32, height=32, rgb=True, textures=False)
    textured = PointNavEnv("habitat2019", "tiny", width=32, height=32, rgb=True)
    (of, _), (ot, _) = flat.reset(seed=1), textured.reset(seed=1)
    np.testing.assert_array_equal(of["depth"], ot["depth"])
    assert not np.array_equal(of["rgb"], ot["rgb"])
    # a flat-coloured frame holds few colours (one per surface, times its shading)
    assert len(np.unique(of["rgb"].reshape(3, -1), axis=1).T) < len(np.unique(ot["rgb"].reshape(3, -1), axis=1).T)
    assert flat.sensor_contract()["textures"] is False and textured.sensor_contract()["textures"] is True
    flat.close()
    textured.close()


def test_collision_reward_is_added_at_collided_steps_only():
    # two envs on the same episode and actions; the only difference is the penalty
    plain = PointNavEnv("challenge2021", "tiny", width=16, height=16)
    penalised = PointNavEnv("challenge2021", "tiny", width=16, height=16, collision_reward=-0.1)
    try:
        plain.reset(seed=3)
        penalised.reset(seed=3)
        collided = 0
        for k in range(60):  # forward runs with a turn now and then: into walls and furniture
            a = TURN_LEFT if k % 12 == 11 else MOVE_FORWARD
            _, r0, *_, i0 = plain.step(a)
            _, r1, *_, i1 = penalised.step(a)
            np.testing.assert_array_equal(i0["pose"], i1["pose"])
            assert r1 - r0 == pytest.approx(-0.1 if i0["collided"] else 0.0, abs=1e-12)
            collided += i0["collided"]
    finally:
        plain.close()
        penalised.close()
    assert collided >= 5
    with pytest.raises(ValueError, match="collision_reward must be <= 0"):
        PointNavEnv("habitat2019", "tiny", collision_reward=0.5)
