"""`BulletWorld`: depth and RGB rendering of hand-built scenes, scene switching without leaks,
renderer choice."""

from __future__ import annotations

import math
import os
import subprocess
import sys
import textwrap

import numpy as np
import pytest

from sb3_egonav.scenes import get_scene
from sb3_egonav.scenes.spec import Box, SceneSpec
from sb3_egonav.sim.camera import CameraSpec
from sb3_egonav.sim.world import BulletWorld

H_CAM = 1.25
WALL_D = 3.0
RED = (0.9, 0.1, 0.1, 1.0)


def _hall(wall: bool = True) -> SceneSpec:
    """A 13 x 10 m hall; optionally a red wall whose near face is ``WALL_D`` m ahead of (0, 0),
    wide enough to fill the 90 degree view."""
    boxes = (Box((WALL_D + 0.1, 0.0, 1.3), (0.1, 5.0, 1.3), color=RED),) if wall else ()
    return SceneSpec(
        scene_id=f"test_hall_{int(wall)}",
        bounds=(-1.5, -5.5, 12.5, 5.5),
        boxes=boxes,
        floor_regions=((-1, -5, 12, 5),),
    )


@pytest.fixture
def world():
    w = BulletWorld(CameraSpec(width=32, height=32, hfov=90.0, camera_height=H_CAM), rgb=True)
    yield w
    w.close()


def test_wall_depth_and_rgb(world):
    world.load_scene(_hall())
    depth, rgb = world.render(0.0, 0.0, 0.0)
    assert depth.shape == (32, 32) and depth.dtype == np.float32
    assert rgb.shape == (32, 32, 3) and rgb.dtype == np.uint8
    centre = depth[14:18, 14:18]
    np.testing.assert_allclose(centre, WALL_D, rtol=0.01)
    # z-depth of a wall facing the camera is the same at every pixel that sees it
    row = depth[16]
    assert (np.abs(row - WALL_D) < 0.01 * WALL_D).all()
    r, g, b = (float(c) for c in rgb[16, 16])
    assert r > 2 * g and r > 2 * b  # the red wall
    # seen from 1 m closer, the wall is 1 m nearer
    depth2, _ = world.render(1.0, 0.5, 0.0)
    np.testing.assert_allclose(depth2[14:18, 14:18], WALL_D - 1.0, rtol=0.01)
    # turned around, it is not in view
    depth3, _ = world.render(0.0, 0.0, math.pi)
    assert depth3[16, 16] > WALL_D + 0.5


def _floor_rows(cam: CameraSpec, max_depth: float) -> tuple[np.ndarray, np.ndarray]:
    """Rows below the horizon and their floor z-depth ``h / tan(angle)``, angle from intrinsics."""
    _, fy, _, cy = cam.intrinsics()
    rows = np.arange(cam.height)
    rows = rows[rows > cy + 0.25]
    expect = cam.camera_height * fy / (rows - cy)
    keep = expect < max_depth
    return rows[keep], expect[keep]


def test_floor_depth_follows_perspective(world):
    """Below the horizon the depth falls off as 1 / (v - cy), and the bottom row sees the floor."""
    world.load_scene(_hall())
    depth, _ = world.render(0.0, 0.0, 0.0)
    col = depth[:, 16].astype(np.float64)
    rows, _ = _floor_rows(world.camera, 0.95 * WALL_D)
    assert len(rows) >= 6
    assert np.all(np.diff(col[rows]) < 0)  # nearer towards the bottom
    # the product depth * (v - c) is constant on the floor for the right c: fit it
    c = np.polyfit(1.0 / col[rows], rows, 1)  # rows = (h fy) / depth + c
    assert c[0] == pytest.approx(H_CAM * world.camera.intrinsics()[1], rel=0.01)


def test_floor_depth_matches_intrinsics(world):
    world.load_scene(_hall())
    depth, _ = world.render(0.0, 0.0, 0.0)
    rows, expect = _floor_rows(world.camera, 0.95 * WALL_D)
    np.testing.assert_allclose(depth[rows, 16], expect, rtol=0.02)
    # ceiling above the horizon: (wall_height - h) / tan(angle)
    _, fy, _, cy = world.camera.intrinsics()
    up = np.arange(0, 5)
    np.testing.assert_allclose(depth[up, 16], (2.6 - H_CAM) * fy / (cy - up), rtol=0.02)


def test_tilted_camera_sees_the_floor_nearer(world):
    world.load_scene(_hall(wall=False))
    level, _ = world.render(0.0, 0.0, 0.0)
    world.set_camera(CameraSpec(width=32, height=32, hfov=90.0, camera_height=H_CAM, tilt=-20.0))
    tilted, _ = world.render(0.0, 0.0, 0.0)
    c_level = float(level[15:17, 15:17].mean())
    c_tilted = float(tilted[15:17, 15:17].mean())
    assert c_level > 9.0  # level: looks down the empty hall
    # tilted 20 degrees down: the optical axis meets the floor at h / sin(20 deg) ~ 3.65 m
    assert c_tilted == pytest.approx(H_CAM / math.sin(math.radians(20.0)), rel=0.1)
    # every row of the lower half (the floor) is nearer in the tilted image
    assert np.all(tilted[16:].mean(axis=1) < level[16:].mean(axis=1))


def _rss_mb() -> float:
    with open("/proc/self/statm") as fh:
        return int(fh.read().split()[1]) * os.sysconf("SC_PAGE_SIZE") / 2**20


@pytest.mark.skipif(not os.path.exists("/proc/self/statm"), reason="needs /proc for RSS")
def test_scene_switching_does_not_leak():
    """200 switches; every 10th loads a procedural house (the others small hand-built scenes,
    to keep the test fast: the Python-side triangle building of a house dominates its cost)."""
    world = BulletWorld(CameraSpec(width=16, height=16))
    houses = [get_scene(f"tiny_{i:03d}") for i in range(2)]
    halls = [_hall(True), _hall(False)]
    scenes = []
    for i in range(200):
        scenes.append(houses[(i // 10) % 2] if i % 10 == 0 else halls[i % 2])
    counts = {}
    for spec in houses + halls:  # warm-up
        world.load_scene(spec)
        world.render(1.0, 1.0, 0.0)
        counts[spec.scene_id] = world.num_bodies
    assert all(counts[h.scene_id] >= 1 for h in houses)
    rss0 = _rss_mb()
    for spec in scenes:
        world.load_scene(spec)
        assert world.num_bodies == counts[spec.scene_id]
        assert world.scene is spec
    world.render(1.0, 1.0, 0.0)
    growth = _rss_mb() - rss0
    world.close()
    assert growth < 50.0, f"RSS grew by {growth:.1f} MB over 200 scene switches"


def test_a_house_revisited_renders_as_on_its_first_load():
    """A worker switching houses builds each house's triangles once (remembered per scene and
    camera setting); a house loaded again, from the memory, renders the same images, and a new
    world with another camera builds its own."""
    from sb3_egonav.sim.world import _scene_shapes

    a, b = get_scene("tiny_000"), get_scene("tiny_001")
    poses = [(1.0, 1.0, 0.0), (1.5, 1.2, 2.0)]

    def images(world, spec):
        world.load_scene(spec)
        return [world.render(*pose)[0].copy() for pose in poses]

    _scene_shapes.cache_clear()
    world = BulletWorld(CameraSpec(width=24, height=24))
    first = images(world, a)
    images(world, b)
    hits = _scene_shapes.cache_info().hits
    again = images(world, a)
    assert _scene_shapes.cache_info().hits == hits + 1
    for x, y in zip(first, again):
        np.testing.assert_array_equal(x, y)
    world.close()
    tilted = BulletWorld(CameraSpec(width=24, height=24, tilt=-20.0))
    misses = _scene_shapes.cache_info().misses
    images(tilted, a)  # walls rasterised for a tilted camera: other shapes
    assert _scene_shapes.cache_info().misses == misses + 1
    tilted.close()


def test_close_is_idempotent():
    w = BulletWorld(CameraSpec(width=16, height=16))
    w.load_scene(_hall())
    w.close()
    w.close()
    assert w.client is None


def test_bad_renderer_raises_cleanly():
    import gc

    caught = []
    old_hook = sys.unraisablehook
    sys.unraisablehook = caught.append
    try:
        with pytest.raises(ValueError, match="renderer") as info:
            BulletWorld(CameraSpec(width=16, height=16), renderer="opengl")
        assert "tiny" in str(info.value) and "egl" in str(info.value)
        del info
        gc.collect()
    finally:
        sys.unraisablehook = old_hook
    assert not caught, [str(c.exc_value) for c in caught]


_EGL_SCRIPT = textwrap.dedent(
    """
    import numpy as np
    from sb3_egonav.scenes.spec import Box, SceneSpec
    from sb3_egonav.sim.camera import CameraSpec
    from sb3_egonav.sim.world import BulletWorld
    try:
        w = BulletWorld(CameraSpec(width=16, height=16), renderer="egl")
    except RuntimeError as exc:
        assert "egl" in str(exc).lower(), exc
        print("EGL-UNAVAILABLE", exc)
        raise SystemExit(0)
    spec = SceneSpec("t", (-1.5, -3.5, 12.5, 3.5), boxes=(Box((3.1, 0.0, 1.3), (0.1, 3.0, 1.3)),),
                     floor_regions=((-1, -3, 12, 3),))
    w.load_scene(spec)
    depth, _ = w.render(0.0, 0.0, 0.0)
    assert abs(float(depth[8, 8]) - 3.0) < 0.1, depth[8, 8]
    print("EGL-OK")
    """
)


def test_egl_renderer_works_or_raises_clearly():
    """Run in a subprocess: a crash must not take the test worker down."""
    proc = subprocess.run(
        [sys.executable, "-c", _EGL_SCRIPT], capture_output=True, text=True, timeout=120
    )
    assert proc.returncode == 0, f"rc={proc.returncode}\n{proc.stderr[-2000:]}"
    assert "EGL-OK" in proc.stdout or "EGL-UNAVAILABLE" in proc.stdout


@pytest.mark.parametrize("height,tilt", [(1.5, 0.0), (0.88, -20.0)])
def test_analytic_floor_and_ceiling_equal_the_full_rendering(height, tilt):
    """Depth-only worlds fill the floor and ceiling analytically: same depth as rasterising them."""
    from sb3_egonav.scenes import scene_ids
    from sb3_egonav.tasks.splits import get_navgrid

    cam = CameraSpec(width=48, height=40, hfov=70.0, camera_height=height, tilt=tilt)
    fast, full = BulletWorld(cam, analytic_planes=True), BulletWorld(cam, analytic_planes=False)
    rgb = BulletWorld(cam, rgb=True)
    try:
        spec = get_scene(scene_ids("tiny")[0])
        for w in (fast, full, rgb):
            w.load_scene(spec)
        assert fast._plane_depth is not None and full._plane_depth is None
        assert rgb._plane_depth is None  # RGB needs the shaded floor and ceiling
        assert fast.num_bodies < full.num_bodies
        grid = get_navgrid(spec.scene_id, 0.1, 1.5, 0.05)
        free = np.argwhere(grid.free)
        rng = np.random.default_rng(0)
        for _ in range(40):
            x, y = grid.cell_center(*free[rng.integers(len(free))])
            yaw = float(rng.uniform(-math.pi, math.pi))
            a, _ = fast.render(x, y, yaw)
            b, _ = full.render(x, y, yaw)
            np.testing.assert_allclose(a, b, atol=5e-3)
    finally:
        for w in (fast, full, rgb):
            w.close()


@pytest.mark.parametrize("size,hfov", [((64, 64), 90.0), ((48, 40), 70.0)])
def test_analytic_walls_equal_the_rasterised_walls(size, hfov):
    """Untilted depth-only cameras ray-cast the floor-to-ceiling boxes: same depth as rasterising."""
    from sb3_egonav.scenes import scene_ids
    from sb3_egonav.tasks.splits import get_navgrid

    cam = CameraSpec(width=size[0], height=size[1], hfov=hfov, camera_height=1.25)
    fast, walls = BulletWorld(cam), BulletWorld(cam, analytic_walls=False)
    try:
        for sid in (scene_ids("tiny")[0], scene_ids("val")[0]):
            spec = get_scene(sid)
            fast.load_scene(spec)
            walls.load_scene(spec)
            assert fast._walls is not None and walls._walls is None
            assert fast.num_bodies < walls.num_bodies  # the walls are not pybullet bodies
            grid = get_navgrid(spec.scene_id, 0.1, 1.5, 0.05)
            free = np.argwhere(grid.free)
            rng = np.random.default_rng(1)
            for _ in range(40):
                x, y = grid.cell_center(*free[rng.integers(len(free))])
                yaw = float(rng.uniform(-math.pi, math.pi))
                a, _ = fast.render(x, y, yaw)
                b, _ = walls.render(x, y, yaw)
                np.testing.assert_allclose(a, b, atol=5e-3)
    finally:
        fast.close()
        walls.close()


def test_walls_stay_rasterised_for_tilted_or_rgb_cameras():
    from sb3_egonav.scenes import scene_ids

    spec = get_scene(scene_ids("tiny")[0])
    flat = CameraSpec(width=32, height=32, hfov=90.0, camera_height=1.25)
    tilted = CameraSpec(width=32, height=32, hfov=90.0, camera_height=1.25, tilt=-20.0)
    w = BulletWorld(flat)
    rgb = BulletWorld(flat, rgb=True)
    try:
        w.load_scene(spec)
        rgb.load_scene(spec)
        assert w._walls is not None and rgb._walls is None
        n_flat = w.num_bodies
        w.set_camera(tilted)  # the scene is rebuilt with its walls as bodies
        assert w._walls is None and w.num_bodies > n_flat
        ref = BulletWorld(tilted, analytic_walls=False)
        ref.load_scene(spec)
        x, y = spec.floor_regions[0][0] + 1.0, spec.floor_regions[0][1] + 1.0
        np.testing.assert_allclose(w.render(x, y, 0.3)[0], ref.render(x, y, 0.3)[0], atol=1e-6)
        ref.close()
        w.set_camera(flat)
        assert w._walls is not None and w.num_bodies == n_flat
    finally:
        w.close()
        rgb.close()


def test_no_pybullet_banner_from_worker_processes(tmp_path) -> None:
    """pybullet's build-time banner reaches neither the terminal of egomotion collection nor that
    of vector envs, whose worker processes each import pybullet (other output is kept)."""
    import subprocess
    import sys

    code = f"""
import sys
from sb3_egonav.pipelines.collect import collect_egomotion
from sb3_egonav.make import make_vec_env
collect_egomotion({str(tmp_path)!r}, split="train", pairs_per_scene=4, scenes=2, n_workers=2, progress=False)
for cls in ("subproc", "batched"):
    venv = make_vec_env(2, split="tiny", seed=0, vec_env_cls=cls, height=32, width=32)
    venv.reset()
    venv.close()
print("kept line", file=sys.stderr)
"""
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=300)
    assert out.returncode == 0, out.stderr
    assert "pybullet build time" not in out.stdout + out.stderr
    assert "kept line" in out.stderr


def test_mesh_scenes_each_render_their_own_mesh_on_reload(tmp_path):
    # pybullet hands back a mesh file it loaded before by its name: a world that switches
    # between two user meshes must show each as a fresh world does, and reuse its files
    from sb3_egonav.scenes import scene_from_mesh
    from tests.scenes.meshes import flat_mesh, house_mesh

    flat_mesh().export(tmp_path / "flat.obj")
    house_mesh().export(tmp_path / "house.obj")
    flat, house = scene_from_mesh(tmp_path / "flat.obj"), scene_from_mesh(tmp_path / "house.obj")
    cam = CameraSpec(width=24, height=24, hfov=90.0, camera_height=1.0)
    pose = (1.0, 1.0, 0.5)
    world, fresh = BulletWorld(cam), BulletWorld(cam)
    try:
        fresh.load_scene(house)
        reference = fresh.render(*pose)[0]
        for spec in (flat, house, flat, house):
            world.load_scene(spec)
        np.testing.assert_array_equal(world.render(*pose)[0], reference)
        world.load_scene(flat)
        assert np.abs(world.render(*pose)[0] - reference).max() > 0.05  # the two meshes differ here
        assert len([f for f in os.listdir(world._temp_dir()) if f.endswith(".obj")]) == 2
    finally:
        world.close()
        fresh.close()


def test_a_pose_where_tinyrenderer_writes_nan_depths_renders_finite():
    """At this pose in house val_004 (an evaluation episode's step 484 ran into it) pybullet's
    TinyRenderer writes NaN into a 7-column band of the z-buffer; the world renders it a
    micrometre away, which matches a render 10 micrometres away."""
    from sb3_egonav.make import make_env

    env = make_env("habitat2019", "val", seed=0, width=64, height=64)
    try:
        env.reset(seed=0, options={"episode_index": 325})
        world = env.unwrapped.world
        pose = (7.577497398216241, 7.605752031391351, -2.5886292566971387)
        _, raw = world._capture(*pose)
        if np.isfinite(raw).all():
            pytest.skip("this pybullet build renders the pose without NaN depths")
        depth, _ = world.render(*pose)
        reference, _ = world.render(pose[0] + 1e-5, pose[1] - 1e-5, pose[2])
    finally:
        env.close()
    assert np.isfinite(depth).all() and np.isfinite(reference).all()
    close = np.abs(depth - reference) < 1e-3
    assert close.mean() > 0.99, np.abs(depth - reference).max()
