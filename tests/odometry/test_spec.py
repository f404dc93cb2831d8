"""The odometer grammar (``sb3_egonav.odometry.spec``): names, suffixes and their errors."""

from __future__ import annotations

import numpy as np
import pytest

from sb3_egonav.odometry import (
    DeadReckoningOdometer,
    ManhattanOdometer,
    OracleOdometer,
    resolve_odometer,
)
from sb3_egonav.odometry.spec import NAMES, SUFFIXES, input_size, split_suffixes


def test_names_build_their_odometers() -> None:
    assert isinstance(resolve_odometer("oracle"), OracleOdometer)
    dr = resolve_odometer("dead_reckoning")
    assert isinstance(dr, DeadReckoningOdometer) and (dr.forward_step, dr.turn_angle) == (0.25, 10.0)
    assert set(NAMES) == {"oracle", "dead_reckoning", "gicp"}
    assert set(SUFFIXES) == {"+gicp", "+keyframe", "+manhattan"}


def test_dead_reckoning_reads_the_env_motion() -> None:
    from sb3_egonav import make_env

    env = make_env("challenge2020", split="tiny", height=32, width=32)
    try:
        dr = resolve_odometer("dead_reckoning", env)
        assert (dr.forward_step, dr.turn_angle) == (0.25, 30.0)
        np.testing.assert_allclose(dr.predict(None, None, 2), [0, 0, 0, np.radians(30.0)])
    finally:
        env.close()


def test_suffixes_wrap_what_comes_before_them_left_to_right() -> None:
    from sb3_egonav import make_env
    from sb3_egonav.odometry import GeometricOdometer

    env = make_env("habitat2019", split="tiny", height=32, width=32)
    try:
        odo = resolve_odometer("dead_reckoning+gicp+manhattan", env)
        assert isinstance(odo, ManhattanOdometer)
        assert isinstance(odo.odometer, GeometricOdometer)
        assert isinstance(odo.odometer.initial, DeadReckoningOdometer)
    finally:
        env.close()


def test_objects_pass_through_and_bad_specs_are_named() -> None:
    odo = OracleOdometer()
    assert resolve_odometer(odo) is odo
    with pytest.raises(ValueError, match="needs an odometer"):
        resolve_odometer(None)
    with pytest.raises(ValueError, match="'\\+manhattan' needs an odometer before it"):
        resolve_odometer("+manhattan")
    with pytest.raises(ValueError, match="needs the env"):
        resolve_odometer("oracle+gicp")
    with pytest.raises(ValueError, match="needs the env"):
        resolve_odometer("gicp")
    with pytest.raises(ValueError, match="unknown pretrained model 'nope'"):
        resolve_odometer("pretrained:nope")
    with pytest.raises(FileNotFoundError):
        resolve_odometer("/nonexistent/vo.pt")
    with pytest.raises(ValueError, match="cannot use 3 as an odometer"):
        resolve_odometer(3)


def test_split_suffixes_and_input_size() -> None:
    assert split_suffixes("pretrained:noisy_keyframe+keyframe+manhattan") == (
        "pretrained:noisy_keyframe", ["+keyframe", "+manhattan"])
    assert split_suffixes("oracle") == ("oracle", [])
    with pytest.raises(ValueError, match="'\\+gicp' needs an odometer before it"):
        split_suffixes("+gicp+manhattan")
    from sb3_egonav.pretrained import pretrained_path

    expected = resolve_odometer("pretrained:challenge2021_128x72").contract  # the loaded network's
    assert input_size("pretrained:challenge2021_128x72+manhattan") == (expected["width"], expected["height"]) == (128, 72)
    assert input_size(pretrained_path("challenge2021_128x72")) == (128, 72)
    assert input_size("dead_reckoning+gicp") is None and input_size(OracleOdometer()) is None
    with pytest.raises(FileNotFoundError):
        input_size("/nonexistent/vo.pt+manhattan")
