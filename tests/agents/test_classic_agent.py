"""Tests of the classic baseline agent: closed loop in a ray-cast room, batching, bad config."""

from __future__ import annotations

import math

import numpy as np
import pytest

from sb3_egonav.actions import MOVE_FORWARD, NO_ACTION, STOP, TURN_LEFT, TURN_RIGHT
from sb3_egonav.agents.classic import ClassicAgent
from sb3_egonav.geometry import cartesian_to_polar, world_to_agent
from sb3_egonav.sim.camera import camera_rays

W = H = 64
HFOV = 90.0
CAM_H = 1.25
MAX_D = 10.0
RADIUS = 0.1
# solid axis-aligned boxes (xmin, xmax, ymin, ymax): a 6 x 4 m room split by a wall with a door
BOXES = [
    (-3.1, -3.0, -2.1, 2.1),
    (3.0, 3.1, -2.1, 2.1),
    (-3.1, 3.1, -2.1, -2.0),
    (-3.1, 3.1, 2.0, 2.1),
    (-0.1, 0.1, -2.0, 0.8),  # interior wall, door for y in [0.8, 2.0]
]
CONTRACT = dict(width=W, height=H, hfov=HFOV, camera_height=CAM_H, camera_tilt=0.0,
                min_depth=0.0, max_depth=MAX_D, rgb=False)  # fmt: skip


def _intrinsics():
    fx = (W / 2.0) / math.tan(math.radians(HFOV) / 2.0)
    return fx, fx, (W - 1) / 2.0, (H - 1) / 2.0


RAYS = camera_rays(W, H, _intrinsics(), 0.0)


def render(pose) -> np.ndarray:
    """Normalized depth of the box world by slab ray casting (boxes span the full height)."""
    c, s = math.cos(pose[2]), math.sin(pose[2])
    dx = c * RAYS[:, 0] - s * RAYS[:, 1]
    dy = s * RAYS[:, 0] + c * RAYS[:, 1]
    dz = RAYS[:, 2]
    t = np.full(len(RAYS), np.inf)
    with np.errstate(divide="ignore", invalid="ignore"):
        tf = -CAM_H / dz
        t = np.where(tf > 0, tf, t)
        for x0, x1, y0, y1 in BOXES:
            tx0, tx1 = (x0 - pose[0]) / dx, (x1 - pose[0]) / dx
            ty0, ty1 = (y0 - pose[1]) / dy, (y1 - pose[1]) / dy
            tmin = np.maximum(np.minimum(tx0, tx1), np.minimum(ty0, ty1))
            tmax = np.minimum(np.maximum(tx0, tx1), np.maximum(ty0, ty1))
            hit = (tmax >= tmin) & (tmin > 0)
            t = np.where(hit & (tmin < t), tmin, t)
    return (np.clip(np.nan_to_num(t, posinf=MAX_D), 0, MAX_D) / MAX_D).reshape(1, H, W).astype(np.float32)


def free(x: float, y: float) -> bool:
    return all(not (x0 - RADIUS < x < x1 + RADIUS and y0 - RADIUS < y < y1 + RADIUS) for x0, x1, y0, y1 in BOXES)


def step(pose, action):
    """Kinematics: 0.25 m forward (blocked moves stay put), 10 degree turns."""
    x, y, yaw = pose
    if action == MOVE_FORWARD:
        nx, ny = x + 0.25 * math.cos(yaw), y + 0.25 * math.sin(yaw)
        mid = (x + 0.125 * math.cos(yaw), y + 0.125 * math.sin(yaw))
        return (nx, ny, yaw) if free(nx, ny) and free(*mid) else pose
    if action in (TURN_LEFT, TURN_RIGHT):
        return (x, y, yaw + math.radians(10.0 if action == TURN_LEFT else -10.0))
    return pose


def observe(pose, start, goal, prev_action):
    rel = world_to_agent(pose, goal)
    # pose estimate in the start frame (ground truth localization)
    sx, sy = world_to_agent(start, pose[:2])
    return {
        "depth": render(pose),
        "pointgoal": np.asarray(cartesian_to_polar(*rel), np.float32),
        "pose_estimate": np.asarray([sx, sy, pose[2] - start[2]], np.float32),
        "prev_action": np.int64(prev_action),
    }


def run_episode(agent, start, goal, max_steps=300):
    pose, prev = start, NO_ACTION
    for t in range(max_steps):
        action, _ = agent.predict(observe(pose, start, goal, prev), episode_start=t == 0)
        a = int(action)
        if a == STOP:
            return math.hypot(pose[0] - goal[0], pose[1] - goal[1]), t
        pose, prev = step(pose, a), a
    return math.hypot(pose[0] - goal[0], pose[1] - goal[1]), max_steps


def _agent(**kw):
    return ClassicAgent(CONTRACT, _intrinsics(), success_distance=0.2, agent_radius=RADIUS,
                        turn_angle=10.0, seed=0, **kw)  # fmt: skip


@pytest.mark.parametrize("start_yaw", [0.0, math.pi])
def test_reaches_goal_behind_the_wall(start_yaw):
    agent = _agent()
    start, goal = (-1.5, -1.2, start_yaw), (1.5, -1.2)
    dist, steps = run_episode(agent, start, goal)
    assert dist < 0.2, (dist, steps, agent.env_state(0).status)
    assert steps < 300
    # the map holds the interior wall, in the start frame
    mapper = agent.env_state(0).mapper
    ix, iy = mapper.world_to_cell(world_to_agent(start, (0.0, -1.0)))
    assert mapper.obstacles[iy - 1 : iy + 2, ix - 1 : ix + 2].any()


def test_batched_predict_keeps_one_map_per_env():
    agent = _agent(random_action_prob=0.0)
    start = (-1.5, -1.2, 0.0)
    o1 = observe(start, start, (1.5, -1.2), NO_ACTION)
    o2 = observe((2.0, 1.0, math.pi), (2.0, 1.0, math.pi), (-2.0, 1.5), NO_ACTION)
    batch = {k: np.stack([o1[k], o2[k]]) for k in o1}
    actions, state = agent.predict(batch, None, np.array([True, True]))
    assert actions.shape == (2,) and actions.dtype == np.int64 and state is None
    single, _ = agent.predict(o1)
    assert single.shape == () and int(single) == int(actions[0])
    assert agent.env_state(0).mapper is not agent.env_state(1).mapper
    assert agent.env_state(0).steps == 1  # prev_action NO_ACTION reset env 0 before `single`


def test_episode_start_resets_the_map():
    agent = _agent()
    start = (-1.5, -1.2, 0.0)
    agent.predict(observe(start, start, (1.5, -1.2), MOVE_FORWARD), episode_start=True)
    agent.predict(observe(start, start, (1.5, -1.2), MOVE_FORWARD))
    assert agent.env_state(0).steps == 2
    agent.predict(observe(start, start, (1.5, -1.2), MOVE_FORWARD), episode_start=[True])
    assert agent.env_state(0).steps == 1


def test_stops_at_the_goal():
    agent = _agent()
    pose = (0.0, 1.5, 0.0)
    action, _ = agent.predict(observe(pose, pose, (0.1, 1.5), NO_ACTION))
    assert int(action) == STOP


def test_missing_pose_estimate_is_a_clear_error():
    agent = _agent()
    obs = observe((0.0, 1.5, 0.0), (0.0, 1.5, 0.0), (2.0, 1.5), NO_ACTION)
    del obs["pose_estimate"]
    with pytest.raises(KeyError, match="expose_pose=True"):
        agent.predict(obs)


@pytest.mark.parametrize(
    "kwargs,err,match",
    [
        ({"success_distance": 0.0}, ValueError, "success_distance"),
        ({"turn_angle": -10.0}, ValueError, "turn_angle"),
        ({"agent_radius": -0.1}, ValueError, "agent_radius"),
        ({"on_blocked": "jump"}, ValueError, "on_blocked"),
        ({"cell_size": -0.1}, ValueError, "cell_size"),
        ({"random_action_prob": 2.0}, ValueError, "random_action_prob"),
        ({"sensor_contract": {"width": 64}}, ValueError, "sensor contract lacks"),
        ({"sensor_contract": [1, 2]}, TypeError, "mapping"),
        ({"intrinsics": (1.0, 2.0)}, ValueError, "intrinsics"),
    ],
)
def test_bad_configuration_is_rejected(kwargs, err, match):
    args = dict(sensor_contract=CONTRACT, intrinsics=_intrinsics(), success_distance=0.2,
                agent_radius=RADIUS, turn_angle=10.0)  # fmt: skip
    args.update(kwargs)
    with pytest.raises(err, match=match):
        ClassicAgent(**args)


# --------------------------------------------------------------------------- geometric odometry
def _geometric():
    pytest.importorskip("small_gicp")
    from sb3_egonav.agents.classic import GeometricOdometer

    return GeometricOdometer(CONTRACT, _intrinsics(), forward_step=0.25, turn_angle=10.0)


@pytest.mark.parametrize(
    "action,motion",
    [
        (MOVE_FORWARD, (0.22, 0.02, 0.03)),  # shorter than nominal, drifting left, turning
        (TURN_LEFT, (0.01, -0.01, math.radians(13.0))),
        (TURN_RIGHT, (0.0, 0.0, math.radians(-8.0))),
    ],
)
def test_geometric_odometer_recovers_the_motion(action, motion):
    from sb3_egonav.geometry import compose

    odo = _geometric()
    src = (-1.8, -0.9, 0.3)
    tgt = compose(src, motion)
    est = odo.predict({"depth": render(src)}, {"depth": render(tgt)}, action, info=None)
    assert est.shape == (4,) and est.dtype == np.float64
    nominal = odo.nominal(action)
    assert math.hypot(est[0] - motion[0], est[1] - motion[1]) < 0.02
    assert abs(est[3] - motion[2]) < math.radians(1.0)
    # better than dead reckoning on the same step
    assert abs(est[3] - motion[2]) + math.hypot(est[0] - motion[0], est[1] - motion[1]) < (
        abs(nominal[3] - motion[2]) + math.hypot(nominal[0] - motion[0], nominal[1] - motion[1])
    )
    assert odo.stats["registered"] == 1


def test_geometric_odometer_falls_back_without_geometry():
    odo = _geometric()
    empty = {"depth": np.ones((1, H, W), np.float32)}  # everything beyond the range
    assert np.allclose(odo.predict(empty, empty, MOVE_FORWARD), [0.25, 0.0, 0.0, 0.0])
    assert odo.stats["fallback"] == 1
    assert np.allclose(odo.predict(empty, empty, STOP), 0.0)
    odo.check_compatible(CONTRACT)
    with pytest.raises(ValueError, match="64x64"):
        odo.check_compatible({**CONTRACT, "width": 32})
    with pytest.raises(ValueError, match="registration_type"):
        type(odo)(CONTRACT, _intrinsics(), registration_type="NDT")


def test_geometric_odometer_names_the_extra_when_missing(monkeypatch):
    import sys

    from sb3_egonav.odometry import geometric

    monkeypatch.setitem(sys.modules, "small_gicp", None)
    with pytest.raises(ImportError, match=r"sb3_egonav\[classic\]"):
        geometric.GeometricOdometer(CONTRACT, _intrinsics())


# --------------------------------------------------------------------------- with the env
def test_reaches_the_goal_in_a_tiny_house_with_gt_localization():
    import sb3_egonav

    env = sb3_egonav.make_env(split="tiny", localization="gt", expose_pose=True, seed=0)
    agent = ClassicAgent.from_env(env, seed=0)
    assert agent.success_distance == env.unwrapped.config.success_distance
    successes = []
    for ep in range(3):
        obs, info = env.reset(seed=ep)
        for t in range(500):
            action, _ = agent.predict(obs, episode_start=t == 0)
            obs, _, term, trunc, info = env.step(int(action))
            if term or trunc:
                break
        successes.append(info["metrics"]["success"])
    env.close()
    assert sum(successes) >= 2, successes


def test_runs_batched_in_a_vec_env():
    import sb3_egonav

    venv = sb3_egonav.make_vec_env(2, split="tiny", vec_env_cls="dummy", expose_pose=True, seed=0)
    agent = ClassicAgent.from_env(venv, seed=0)
    obs = venv.reset()
    starts = np.ones(2, dtype=bool)
    for _ in range(15):
        actions, _ = agent.predict(obs, None, starts)
        assert actions.shape == (2,)
        obs, _, dones, _ = venv.step(actions)
        starts = dones
    assert agent.env_state(0).steps > 0 and agent.env_state(1).steps > 0
    venv.close()


class _OffsetOdometer:
    """An initial odometer that is a few centimetres and degrees off the true motion."""

    def __init__(self, motion):
        self.motion = motion
        self.resets = 0
        self.calls = 0

    def predict(self, src_obs, tgt_obs, action, info=None):
        self.calls += 1
        dx, dy, dyaw = self.motion
        return np.array([dx + 0.04, dy - 0.03, 0.0, dyaw + math.radians(3.0)])

    def reset(self):
        self.resets += 1


def test_geometric_odometer_refines_an_initial_odometer():
    pytest.importorskip("small_gicp")
    from sb3_egonav.agents.classic import GeometricOdometer
    from sb3_egonav.geometry import compose

    motion = (0.2, 0.03, math.radians(4.0))
    initial = _OffsetOdometer(motion)
    odo = GeometricOdometer(CONTRACT, _intrinsics(), initial=initial)
    src = (-1.8, -0.9, 0.3)
    est = odo.predict({"depth": render(src)}, {"depth": render(compose(src, motion))}, MOVE_FORWARD)
    assert initial.calls == 1
    assert math.hypot(est[0] - motion[0], est[1] - motion[1]) < 0.02
    assert abs(est[3] - motion[2]) < math.radians(1.0)
    odo.reset()
    assert initial.resets == 1
    # no geometry: the initial odometer's estimate is the fallback, not the nominal motion
    empty = {"depth": np.ones((1, H, W), np.float32)}
    fallback = odo.predict(empty, empty, MOVE_FORWARD)
    assert np.allclose(fallback, initial.predict(None, None, MOVE_FORWARD))
    assert "initial=" in repr(odo)
    with pytest.raises(TypeError, match="initial"):
        GeometricOdometer(CONTRACT, _intrinsics(), initial=3)


def test_geometric_odometer_reuses_the_last_frame_exactly():
    """Consecutive steps share a frame; its cached cloud gives the same estimates as fresh ones."""
    pytest.importorskip("small_gicp")
    from sb3_egonav.geometry import compose

    poses = [(-1.8, -0.9, 0.3)]
    for motion in ((0.24, 0.01, 0.01), (0.0, 0.0, math.radians(11.0)), (0.23, -0.02, -0.02)):
        poses.append(compose(poses[-1], motion))
    frames = [{"depth": render(p)} for p in poses]
    actions = (MOVE_FORWARD, TURN_LEFT, MOVE_FORWARD)
    odo = _geometric()
    chained = [odo.predict(frames[i], frames[i + 1], actions[i]) for i in range(3)]
    fresh = [_geometric().predict(frames[i], frames[i + 1], actions[i]) for i in range(3)]
    np.testing.assert_array_equal(np.array(chained), np.array(fresh))
    # a frame that is not the last target is preprocessed anew, not mistaken for it
    odo.reset()
    np.testing.assert_array_equal(odo.predict(frames[2], frames[3], MOVE_FORWARD), fresh[2])
