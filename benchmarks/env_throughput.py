"""Environment throughput, measured in one process and one run.

Prints, at the same resolution (default 64x64 depth):

* PointNavEnv steps/s with random actions on a ``val`` house, per preset;
* bare pybullet ``getCameraImage`` frames/s on the same scene, resolution and poses: of the
  house's geometry as pybullet renders it with the floor and ceiling left to the analytic planes
  (the reference of the target), of everything rasterised, and of what the env itself still
  rasterises (the furniture: depth-only cameras ray-cast the walls, see ``sb3_egonav.sim.world``);
* MiniWorld steps/s where the ``miniworld`` package is installed (headless pyglet);
* reset time, and RSS growth over repeated scene switches (depth, and textured RGB);
* the geometry's share of a step: the motion model and the distance-to-goal query on the exact
  geometry of box scenes against the raster grid (fast marching) the package used before, on
  the same scene, poses and actions.

and the ratios the targets are stated in: env step time / bare render time of the same view
(target <= 1.25), noisy presets' step time / the noiseless step time of an env with the same
sensors (target <= 1.10), PointNavEnv / MiniWorld steps/s.

Usage: ``python benchmarks/env_throughput.py [--steps 3000] [--size 64] [--switches 200]``
"""

from __future__ import annotations

import argparse
import os
import resource
import time

import numpy as np


def _rss_mb() -> float:
    try:
        with open("/proc/self/statm") as fh:
            return int(fh.read().split()[1]) * os.sysconf("SC_PAGE_SIZE") / 2**20
    except OSError:
        return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024


def _run_env(env, steps: int, seed: int) -> tuple[float, list]:
    rng = np.random.default_rng(seed)
    env.reset(options={"episode_index": 0})
    poses = []
    t = time.perf_counter()
    for _ in range(steps):
        a = int(rng.choice([1, 1, 1, 2, 3]))  # no STOP: one long walk with turns
        _, _, term, trunc, info = env.step(a)
        poses.append(tuple(info["pose"]))
        if term or trunc:
            env.reset(options={"episode_index": 0})
    return (time.perf_counter() - t) / steps, poses


def _bare_render(world, poses) -> float:
    cam = world.camera
    p = world._p
    cl = world.client
    proj = world._proj
    mats = [world.view_matrix(*pose) for pose in poses]
    t = time.perf_counter()
    for vm in mats:
        cl.getCameraImage(cam.width, cam.height, vm, proj, renderer=p.ER_TINY_RENDERER,
                          flags=p.ER_NO_SEGMENTATION_MASK)
    return (time.perf_counter() - t) / len(mats)


def _geometry_cost(scene_id: str, episode, poses, actions) -> tuple[tuple[float, float], tuple[float, float]]:
    """Per-step (move, distance) seconds of the exact geometry and of the raster grid."""
    from sb3_egonav.scenes import get_scene
    from sb3_egonav.sim.exactnav import ExactNavGrid
    from sb3_egonav.sim.motion import move
    from sb3_egonav.sim.navgrid import NavGrid

    spec = get_scene(scene_id)
    out = []
    for grid in (ExactNavGrid(spec, 0.1, 1.5), NavGrid.from_scene(spec, 0.1, 1.5, 0.05)):
        field = grid.geodesic_field(episode.goal)
        deltas = {1: (0.25, 0.0, 0.0), 2: (0.0, 0.0, 0.1745), 3: (0.0, 0.0, -0.1745)}
        t = time.perf_counter()
        for pose, a in zip(poses, actions):
            move(grid, pose, deltas[a], True)
        t_move = (time.perf_counter() - t) / len(poses)
        t = time.perf_counter()
        for pose in poses:
            field.distance_via_nearest(pose[0], pose[1])
        out.append((t_move, (time.perf_counter() - t) / len(poses)))
    return out[0], out[1]


def _miniworld(size: int, steps: int) -> float | None:
    try:
        import pyglet

        pyglet.options["headless"] = True
        import gymnasium as gym
        import miniworld  # noqa: F401
    except Exception:
        return None
    env = gym.make("MiniWorld-Hallway-v0", obs_width=size, obs_height=size)
    env.reset(seed=0)
    t = time.perf_counter()
    for _ in range(steps):
        _, _, term, trunc, _ = env.step(env.action_space.sample())
        if term or trunc:
            env.reset()
    dt = (time.perf_counter() - t) / steps
    env.close()
    return dt


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--steps", type=int, default=3000)
    ap.add_argument("--size", type=int, default=64)
    ap.add_argument("--switches", type=int, default=200)
    args = ap.parse_args()

    import sb3_egonav

    size = args.size
    env = sb3_egonav.make_env("habitat2019", "val", seed=0, width=size, height=size)
    base = env.unwrapped
    t = time.perf_counter()
    env.reset(options={"episode_index": 0})
    first_reset = time.perf_counter() - t
    t = time.perf_counter()
    n_resets = 20
    for i in range(n_resets):
        env.reset(options={"episode_index": i % 3})  # same scene, new goal field each time
    reset_same_scene = (time.perf_counter() - t) / n_resets
    _run_env(env, 200, 1)  # warm-up
    step_t, poses = _run_env(env, args.steps, 0)
    step_best = min(_run_env(env, 200, 10 + k)[0] for k in range(10))  # best block of 200 steps
    from sb3_egonav.sim.world import BulletWorld

    cam = base.world.camera
    walls = BulletWorld(cam, analytic_walls=False)  # pybullet rasterises the house's walls too
    walls.load_scene(base.scene)
    full = BulletWorld(cam, analytic_planes=False)  # ... and the floor and ceiling
    full.load_scene(base.scene)
    render_t = min(_bare_render(walls, poses) for _ in range(2))
    full_t = min(_bare_render(full, poses[:1000]) for _ in range(2))
    own_t = min(_bare_render(base.world, poses) for _ in range(2))
    print(f"scene {base.scene.scene_id}: {len(base.scene.boxes)} boxes; pybullet bodies: "
          f"{walls.num_bodies} (walls and furniture), {base.world.num_bodies} (the env's: furniture)")
    walls.close()
    full.close()
    print(f"first reset (builds the scene and navigation grid): {first_reset * 1e3:.1f} ms")
    print(f"reset in the same scene (new geodesic field): {reset_same_scene * 1e3:.1f} ms")
    print(f"PointNavEnv habitat2019 {size}x{size}: {1 / step_t:8.0f} steps/s ({step_t * 1e3:.3f} ms)")
    print(f"bare getCameraImage of the house {size}x{size}: {1 / render_t:8.0f} frames/s "
          f"({render_t * 1e3:.3f} ms; floor and ceiling rasterised too: {full_t * 1e3:.3f} ms)")
    print(f"ratio env step / bare render of the same view: {step_t / render_t:.3f}  (target <= 1.25)")
    print(f"the env's own getCameraImage (furniture only): {own_t * 1e3:.3f} ms; the rest of its "
          f"step (wall ray cast, depth assembly, motion, task): {(step_t - own_t) * 1e3:.3f} ms")
    rng = np.random.default_rng(3)
    acts = [int(a) for a in rng.choice([1, 1, 1, 2, 3], size=len(poses))]
    (em, ed), (gm, gd) = _geometry_cost(base.scene.scene_id, base.episode, poses, acts)
    print(f"geometry per step, exact: move {em * 1e3:.3f} ms + distance {ed * 1e3:.3f} ms; raster "
          f"grid: move {gm * 1e3:.3f} ms + distance {gd * 1e3:.3f} ms; step-time change "
          f"{(em + ed - gm - gd) * 1e3:+.3f} ms = {(em + ed - gm - gd) / step_t * 100:+.1f} % of the env step")

    # Noise overhead. Whole-step timings of a noisy and a noiseless env differ in their
    # trajectories (different views cost different render times), so the noise models are
    # also timed directly, on the same env, and related to the noiseless step time.
    from sb3_egonav.sim.actuation_noise import make_actuation_noise
    from sb3_egonav.sim.sensor_noise import GaussianRGBNoise, RedwoodDepthNoise

    rng = np.random.default_rng(0)
    depth_m, _ = base.world.render(*poses[0])
    rgb = np.zeros((size, size, 3), np.uint8)
    for preset, controller, mult, depth_noise, rgb_noise in (
        ("noisy", "ilqr", 1.0, 0.0, 0.0),
        ("challenge2020", "proportional", 0.5, 1.0, 0.1),
    ):
        act = make_actuation_noise(controller, mult)
        dn = RedwoodDepthNoise(depth_noise) if depth_noise else None
        rn = GaussianRGBNoise(rgb_noise) if rgb_noise else None
        # best of 10 blocks of 200 steps: robust to other processes on the machine, and
        # compared with the env step measured the same way
        blocks = []
        for _ in range(10):
            t = time.perf_counter()
            for i in range(200):
                act.sample(1 + i % 3, 0.25, 0.1745, rng)
                if dn is not None:
                    dn.apply(depth_m, rng)
                if rn is not None:
                    rn.apply(rgb, rng)
            blocks.append((time.perf_counter() - t) / 200)
        noise_t = min(blocks)
        env_n = sb3_egonav.make_env(preset, "val", seed=0, width=size, height=size,
                                    rgb=bool(rgb_noise))
        _run_env(env_n, 200, 1)
        tn, _ = _run_env(env_n, args.steps, 0)
        env_n.close()
        base_t, base_best, sensors = step_t, step_best, "depth"
        if rgb_noise:  # the noiseless step of an env with the same sensors (RGB is rasterised)
            env_q = sb3_egonav.make_env("habitat2019", "val", seed=0, width=size, height=size, rgb=True)
            _run_env(env_q, 200, 1)
            base_t, _ = _run_env(env_q, args.steps, 0)
            base_best = min(_run_env(env_q, 200, 10 + k)[0] for k in range(10))
            env_q.close()
            sensors = "RGB-D"
        print(f"{preset:14s}: {1 / tn:8.0f} steps/s (own trajectory); noise models "
              f"{noise_t * 1e6:.0f} us/step = {1 + noise_t / base_t:.3f}x the mean noiseless "
              f"{sensors} step (target <= 1.10), {1 + noise_t / base_best:.3f}x its cheapest "
              "200-step block")

    mw = _miniworld(size, args.steps)
    if mw is None:
        print("MiniWorld: not installed (pip install miniworld) - comparison skipped")
    else:
        print(f"MiniWorld Hallway {size}x{size}: {1 / mw:8.0f} steps/s; "
              f"PointNavEnv / MiniWorld = {mw / step_t:.2f} (target >= 1)")

    # memory over scene switches
    from sb3_egonav.scenes import split_scenes

    scenes = split_scenes("val")
    textured = BulletWorld(base.world.camera, rgb=True, textures=True)
    for name, world in (("depth", base.world), ("textured RGB", textured)):
        rss0 = _rss_mb()
        for s in scenes:  # first loads: pybullet keeps each house's meshes and images for good
            world.load_scene(s)
        first = (_rss_mb() - rss0) / len(scenes)
        rss0 = _rss_mb()
        t = time.perf_counter()
        for i in range(args.switches):
            world.load_scene(scenes[i % len(scenes)])
            world.render(0.0, 0.0, 0.0)
        sw = (time.perf_counter() - t) / args.switches
        rss1 = _rss_mb()
        print(f"scene switch, {name} (pybullet rebuild): {sw * 1e3:.1f} ms; first load of a house "
              f"keeps {first:+.2f} MB; RSS growth over {args.switches} switches after: "
              f"{rss1 - rss0:+.1f} MB (target < 50 MB)")
    textured.close()
    env.close()


if __name__ == "__main__":
    main()
