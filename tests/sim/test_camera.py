"""`CameraSpec`: intrinsics, vertical field of view and validation."""

from __future__ import annotations

import math

import pytest

from sb3_egonav.sim.camera import CameraSpec


def test_intrinsics_90deg_64px():
    fx, fy, cx, cy = CameraSpec(width=64, height=64, hfov=90.0).intrinsics()
    assert fx == pytest.approx(32.0)
    assert fy == pytest.approx(32.0)
    assert (cx, cy) == pytest.approx((31.5, 31.5))


def test_intrinsics_follow_hfov_and_width():
    fx, fy, cx, cy = CameraSpec(width=128, height=72, hfov=70.0).intrinsics()
    assert fx == pytest.approx(64.0 / math.tan(math.radians(35.0)))
    assert fy == pytest.approx(fx)  # square pixels
    assert (cx, cy) == pytest.approx((63.5, 35.5))


def test_vfov_square_and_16_9():
    assert CameraSpec(width=32, height=32, hfov=90.0).vfov == pytest.approx(90.0)
    cam = CameraSpec(width=64, height=36, hfov=70.0)
    assert cam.aspect == pytest.approx(16 / 9)
    expect = math.degrees(2 * math.atan(math.tan(math.radians(35.0)) * 9 / 16))
    assert cam.vfov == pytest.approx(expect)
    assert cam.vfov < cam.hfov
    # the vertical focal length implied by vfov equals the horizontal one (square pixels)
    fy = (cam.height / 2) / math.tan(math.radians(cam.vfov) / 2)
    assert fy == pytest.approx(cam.intrinsics()[0])


@pytest.mark.parametrize(
    "kwargs, word",
    [
        (dict(hfov=0.0), "hfov"),
        (dict(hfov=180.0), "hfov"),
        (dict(hfov=-10.0), "hfov"),
        (dict(width=4), "resolution"),
        (dict(height=0), "resolution"),
        (dict(width=4096), "resolution"),
        (dict(width=32.5), "integer"),
        (dict(tilt=90.0), "tilt"),
        (dict(camera_height=0.0), "camera_height"),
        (dict(near=0.0), "near"),
        (dict(near=5.0, far=1.0), "near"),
    ],
)
def test_bad_values_raise(kwargs, word):
    with pytest.raises(ValueError, match=word):
        CameraSpec(**kwargs)
