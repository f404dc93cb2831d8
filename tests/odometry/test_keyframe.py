"""Frame-to-keyframe odometry: the chaining, keyframe switching and fresh starts."""

from __future__ import annotations

import math

import numpy as np
import pytest

from sb3_egonav.actions import MOVE_FORWARD, NO_ACTION, STOP, TURN_LEFT
from sb3_egonav.geometry import compose, egomotion
from sb3_egonav.odometry.keyframe import KeyframeOdometer

BIAS = 0.01  # rad of yaw error of every registration, whatever its span


class _FakeOdometer:
    """Registers frames by looking their true poses up (frames are tagged by their depth value),
    with a constant yaw error per registration; records what it was asked."""

    def __init__(self, poses: list[tuple[float, float, float]], gaps=(1, 2, 3, 4)) -> None:
        self.poses = poses
        self.model_config = {"geometry": {"forward_step": 0.25, "turn_angle": 10.0}}
        self.trained_on = {"gaps": list(gaps)}
        self.calls: list[tuple] = []

    def _pose(self, obs) -> tuple[float, float, float]:
        return self.poses[int(np.asarray(obs["depth"]).flat[0])]

    def _register(self, src, tgt) -> np.ndarray:
        e = np.asarray(egomotion(self._pose(src), self._pose(tgt)), dtype=np.float64)
        e[3] += BIAS
        return e

    def predict(self, src, tgt, action, info=None):
        self.calls.append(("step", action))
        return self._register(src, tgt)

    def predict_from(self, src, tgt, action, initial):
        self.calls.append(("from", action, tuple(float(v) for v in initial)))
        return self._register(src, tgt)


def _stream(actions):
    """True poses of a noiseless walk and its tagged frames."""
    poses = [(0.0, 0.0, 0.0)]
    for a in actions:
        d = {MOVE_FORWARD: (0.25, 0, 0, 0), TURN_LEFT: (0, 0, 0, math.radians(10))}[a]
        poses.append(compose(poses[-1], d))
    frames = [{"depth": np.full((1, 4, 4), float(i), dtype=np.float32)} for i in range(len(poses))]
    return poses, frames


def _integrate(odo, frames, actions):
    est = (0.0, 0.0, 0.0)
    for i, a in enumerate(actions):
        est = compose(est, odo.predict(frames[i], frames[i + 1], a))
    return est


def test_keyframes_bound_the_accumulated_error() -> None:
    actions = [TURN_LEFT] * 12
    poses, frames = _stream(actions)
    fake = _FakeOdometer(poses)
    f2f = _integrate(fake, frames, actions)
    assert f2f[2] - poses[-1][2] == pytest.approx(12 * BIAS)
    kf = KeyframeOdometer(fake, max_yaw=90, max_distance=10, max_steps=4)
    est = _integrate(kf, frames, actions)
    # each 4-step keyframe segment carries one registration's error, not four
    assert est[2] - poses[-1][2] == pytest.approx(3 * BIAS)
    kinds = [c[0] for c in fake.calls[12:]]
    assert kinds == ["step", "from", "from", "from"] * 3
    assert all(c[1] == NO_ACTION for c in fake.calls[12:] if c[0] == "from")


def test_the_refinement_starts_from_the_chained_estimate() -> None:
    actions = [MOVE_FORWARD, TURN_LEFT, MOVE_FORWARD]
    poses, frames = _stream(actions)
    fake = _FakeOdometer(poses)
    kf = KeyframeOdometer(fake, max_yaw=90, max_distance=10, max_steps=10)
    _integrate(kf, frames, actions)
    first = egomotion(poses[0], poses[1])
    key_to_1 = (first[0], first[1], first[3] + BIAS)
    expected = compose(key_to_1, (0.0, 0.0, 0.0, math.radians(10)))
    np.testing.assert_allclose(fake.calls[1][2], expected, atol=1e-6)


def test_keyframe_switches_on_yaw_and_distance() -> None:
    actions = [TURN_LEFT] * 6 + [MOVE_FORWARD] * 6
    poses, frames = _stream(actions)
    fake = _FakeOdometer(poses)
    kf = KeyframeOdometer(fake, max_yaw=25, max_distance=0.6, max_steps=100)
    _integrate(kf, frames, actions)
    kinds = [c[0] for c in fake.calls]
    # 3 turns pass 25 deg, 3 forward steps pass 0.6 m: a new keyframe after each
    assert kinds == ["step", "from", "from"] * 4


def test_a_discontinuous_source_starts_a_new_keyframe_and_stop_is_zero() -> None:
    actions = [TURN_LEFT] * 4
    poses, frames = _stream(actions)
    fake = _FakeOdometer(poses)
    kf = KeyframeOdometer(fake, max_yaw=90, max_distance=10, max_steps=10)
    kf.predict(frames[0], frames[1], TURN_LEFT)
    kf.predict(frames[2], frames[3], TURN_LEFT)  # not the previous target: a fresh start
    assert [c[0] for c in fake.calls] == ["step", "step"]
    np.testing.assert_array_equal(kf.predict(frames[3], frames[3], STOP), np.zeros(4))
    kf.predict(frames[3], frames[4], TURN_LEFT)
    assert fake.calls[-1][0] == "from"
    kf.reset()
    kf.predict(frames[3], frames[4], TURN_LEFT)
    assert fake.calls[-1][0] == "step"


def test_the_keyframe_is_a_copy_of_the_frame() -> None:
    actions = [TURN_LEFT] * 3
    poses, frames = _stream(actions)
    fake = _FakeOdometer(poses)
    kf = KeyframeOdometer(fake, max_yaw=90, max_distance=10, max_steps=10)
    kf.predict(frames[0], frames[1], TURN_LEFT)
    frames[0]["depth"][:] = 2.0  # an env reusing its buffer must not move the keyframe
    kf.predict(frames[1], frames[2], TURN_LEFT)
    assert int(kf._key["depth"].flat[0]) == 0


def test_bad_arguments() -> None:
    poses, _ = _stream([TURN_LEFT])
    with pytest.raises(ValueError, match="geometric-input"):
        KeyframeOdometer(object())
    for kw, match in (({"max_yaw": 0}, "max_yaw"), ({"max_yaw": 120}, "max_yaw"),
                      ({"max_distance": 0}, "max_distance"), ({"max_steps": 0}, "max_steps"),
                      ({"max_steps": 2.5}, "max_steps")):
        with pytest.raises(ValueError, match=match):
            KeyframeOdometer(_FakeOdometer(poses), **kw)
    with pytest.warns(UserWarning, match="consecutive pairs only"):
        KeyframeOdometer(_FakeOdometer(poses, gaps=[1]))


def test_resolved_from_a_spec_string() -> None:
    import sb3_egonav
    from sb3_egonav.odometry.spec import resolve_odometer

    env = sb3_egonav.make_env("noisy", "tiny")
    try:
        with pytest.warns(UserWarning):
            odo = resolve_odometer("pretrained:noisy+keyframe", env)
        assert isinstance(odo, KeyframeOdometer)
        import warnings

        with warnings.catch_warnings():  # trained with multi-step pairs: no warning
            warnings.simplefilter("error")
            assert isinstance(resolve_odometer("pretrained:noisy_keyframe+keyframe", env), KeyframeOdometer)
        with pytest.raises(ValueError, match="needs an odometer before it"):
            resolve_odometer("+keyframe", env)
        with pytest.raises(ValueError, match="geometric-input"):
            resolve_odometer("dead_reckoning+keyframe", env)
    finally:
        env.close()
