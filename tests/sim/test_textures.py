"""Procedural surface textures: seamless patterns, and their placement on rendered surfaces
against a closed-form ray cast (the texel that a pixel's ray meets on the floor or a wall)."""

from __future__ import annotations

import dataclasses
import math
import os
import zlib

import numpy as np
import pytest

from sb3_egonav.scenes.procedural import generate_house
from sb3_egonav.scenes.spec import Box, SceneSpec
from sb3_egonav.sim.camera import CameraSpec
from sb3_egonav.sim.textures import (
    SURFACE_KINDS,
    TEXTURE_SIZE,
    TILE_METRES,
    surface_texture,
    write_tga,
)
from sb3_egonav.sim.world import BulletWorld

WHITE = (1.0, 1.0, 1.0, 1.0)


@pytest.mark.parametrize("kind", SURFACE_KINDS)
def test_textures_are_seamless_deterministic_and_grey(kind):
    tex = surface_texture(kind, seed=3)
    assert tex.shape == (TEXTURE_SIZE, TEXTURE_SIZE, 3) and tex.dtype == np.uint8
    assert (tex[..., 0] == tex[..., 1]).all() and (tex[..., 0] == tex[..., 2]).all()
    np.testing.assert_array_equal(tex, surface_texture(kind, seed=3))
    assert not np.array_equal(tex, surface_texture(kind, seed=4))
    v = tex[..., 0].astype(np.float64)
    # the step across the tile's edge is like the steps inside it at the same phase of the
    # floor's 16-texel planks (a plank joint lies on the edge as on every 16th row)
    for img in (v, v.T):
        step = np.median(np.abs(img - np.roll(img, 1, axis=1)), axis=0)  # step[k]: column k-1 to k
        assert step[0] <= 2.0 * np.median(step[16::16]) + 1.0


def test_texture_arguments_are_checked(tmp_path):
    with pytest.raises(ValueError, match="unknown surface kind 'door'"):
        surface_texture("door")
    with pytest.raises(ValueError, match="multiple of 16"):
        surface_texture("wall", size=100)
    with pytest.raises(ValueError, match=r"\(H, W, 3\) uint8"):
        write_tga(tmp_path / "x.tga", np.zeros((4, 4), np.uint8))
    with pytest.raises(ValueError, match="unknown box kind 'door'"):
        Box((0, 0, 1), (1, 1, 1), kind="door")


def _room() -> SceneSpec:
    """A 12 x 12 m room, white, with a white wall whose near face is at x = 3."""
    wall = Box((3.1, 0.0, 1.3), (0.1, 5.0, 1.3), color=WHITE, kind="wall")
    return SceneSpec("texture_room", bounds=(-6, -6, 6, 6), boxes=(wall,), floor_regions=((-6, -6, 6, 6),),
                     floor_color=WHITE, ceiling_color=WHITE)


def _rays(cam: CameraSpec, yaw: float) -> tuple[np.ndarray, ...]:
    """World directions (x, y, z) of every pixel's ray (the camera looks along +x at yaw 0)."""
    fx, fy, cx, cy = cam.intrinsics()
    v, u = np.mgrid[0 : cam.height, 0 : cam.width].astype(np.float64)
    fwd, left, up = np.ones_like(u), -(u - cx) / fx, -(v - cy) / fy
    t = math.radians(cam.tilt)
    fwd, up = fwd * math.cos(t) - up * math.sin(t), fwd * math.sin(t) + up * math.cos(t)
    return fwd * math.cos(yaw) - left * math.sin(yaw), fwd * math.sin(yaw) + left * math.cos(yaw), up


def _texel(kind: str, u: np.ndarray, v: np.ndarray, shift: float = 0.0) -> np.ndarray:
    """The texture value at surface coordinates ``(u, v)`` metres (image row 0 is the top)."""
    tex = surface_texture(kind, seed=zlib.crc32(b"texture_room"))[..., 0] / 255.0
    col = np.floor((u / TILE_METRES + shift) * TEXTURE_SIZE).astype(int) % TEXTURE_SIZE
    row = np.floor(v / TILE_METRES * TEXTURE_SIZE).astype(int) % TEXTURE_SIZE
    return tex[TEXTURE_SIZE - 1 - row, col]


def _shading(cam: CameraSpec, pose: tuple[float, float, float]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Textured over flat-coloured RGB per pixel (the lighting cancels), and the depth."""
    flat, textured = BulletWorld(cam, rgb=True, textures=False), BulletWorld(cam, rgb=True, textures=True)
    try:
        flat.load_scene(_room())
        textured.load_scene(_room())
        depth, a = flat.render(*pose)
        depth_t, b = textured.render(*pose)
    finally:
        flat.close()
        textured.close()
    np.testing.assert_array_equal(depth, depth_t)  # textures change shading only
    return b[..., 0] / np.maximum(a[..., 0].astype(np.float64), 1.0), a[..., 0], depth


def test_floor_texture_lies_at_its_metric_place():
    cam = CameraSpec(width=48, height=48, hfov=90.0, camera_height=1.0, tilt=-60.0)
    pose = (0.3, -0.7, 2.4)  # facing away from the wall
    ratio, flat, _ = _shading(cam, pose)
    dx, dy, dz = _rays(cam, pose[2])
    s = cam.camera_height / np.maximum(-dz, 1e-9)
    on_floor = (dz < -0.05) & (flat > 40)
    hx, hy = pose[0] + s * dx, pose[1] + s * dy
    err = np.abs(_texel("floor", hx, hy) - ratio)[on_floor]
    wrong = np.abs(_texel("floor", hx, hy, shift=0.5) - ratio)[on_floor]
    assert on_floor.sum() > 1000
    assert np.median(err) < 0.01 and np.mean(err < 0.03) > 0.97
    assert np.median(wrong) > 4 * np.median(err)  # the check tells a misplaced texture apart


def test_wall_texture_runs_along_the_face_and_up():
    cam = CameraSpec(width=48, height=48, hfov=90.0, camera_height=1.25)
    pose = (0.0, 0.4, 0.0)
    ratio, flat, depth = _shading(cam, pose)
    dx, dy, dz = _rays(cam, 0.0)
    s = 3.0 / dx  # the wall's face at x = 3, normal -x: along = -y, up = z
    hy, hz = pose[1] + s * dy, cam.camera_height + s * dz
    on_wall = (np.abs(depth - 3.0) < 0.01) & (hz > 0.05) & (hz < 2.55) & (flat > 40)
    err = np.abs(_texel("wall", -hy, hz) - ratio)[on_wall]
    wrong = np.abs(_texel("wall", -hy, hz, shift=0.5) - ratio)[on_wall]
    assert on_wall.sum() > 800
    assert np.median(err) < 0.01 and np.mean(err < 0.03) > 0.97
    assert np.median(wrong) > 2 * np.median(err)


def test_textures_need_rgb_and_leave_flat_worlds_alone():
    cam = CameraSpec(width=24, height=24, hfov=90.0, camera_height=1.25)
    depth_only = BulletWorld(cam, rgb=False, textures=True)
    try:
        depth_only.load_scene(_room())
        assert depth_only._texture_ids == {}
    finally:
        depth_only.close()


def _resident_mb() -> float:
    with open("/proc/self/status") as fh:
        return next(int(line.split()[1]) for line in fh if line.startswith("VmRSS")) / 1024.0


def test_a_house_looks_the_same_whatever_was_loaded_before():
    # pybullet hands back an image file it loaded before by its name: a world that loaded
    # another house's textures first must still render this house as a fresh world does
    cam = CameraSpec(width=32, height=32, hfov=90.0, camera_height=1.25)
    other = dataclasses.replace(_room(), scene_id="another_room")
    used, fresh = BulletWorld(cam, rgb=True, textures=True), BulletWorld(cam, rgb=True, textures=True)
    try:
        used.load_scene(other)
        _, before = used.render(0.0, 0.4, 0.0)
        used.load_scene(_room())
        fresh.load_scene(_room())
        _, after = used.render(0.0, 0.4, 0.0)
        _, reference = fresh.render(0.0, 0.4, 0.0)
    finally:
        used.close()
        fresh.close()
    np.testing.assert_array_equal(after, reference)
    assert np.abs(before.astype(int) - after).mean() > 2.0  # the two rooms' textures differ


def test_reloading_textured_houses_keeps_no_memory():
    # pybullet keeps every sequence handed to createVisualShape and every file it loaded by
    # name: reloading the same houses must hand it the same ones
    houses = [generate_house(seed, size="tiny") for seed in (0, 1)]
    world = BulletWorld(CameraSpec(width=32, height=18), rgb=True, textures=True)
    try:
        for house in houses * 3:
            world.load_scene(house)
        files = sorted(os.listdir(world._temp_dir()))
        start = _resident_mb()
        for k in range(200):
            world.load_scene(houses[k % 2])
        grown = _resident_mb() - start
        assert sorted(os.listdir(world._temp_dir())) == files
    finally:
        world.close()
    assert grown < 2.0, f"200 reloads kept {grown:.1f} MB"
