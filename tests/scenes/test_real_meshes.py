"""Real meshes end to end: pybullet's samurai monastery (a 125 m URDF scene) and a Habitat-style
``.glb`` with a Habitat episode file, evaluated through the command line."""

from __future__ import annotations

import gzip
import json
import math
import os

import numpy as np
import pytest

import sb3_egonav
from sb3_egonav import geometry
from sb3_egonav.agents import ShortestPathExpert
from sb3_egonav.cli import main
from sb3_egonav.tasks import EpisodeSampling
from tests.scenes.meshes import write_flat_glb

pybullet_data = pytest.importorskip("pybullet_data")
SAMURAI = os.path.join(pybullet_data.getDataPath(), "samurai.urdf")
#: the grid at 0.1 m: about 8 s to build on a laptop core, then loaded from the test cache
KW = dict(scenes=SAMURAI, episodes=EpisodeSampling(per_scene=20, seed=0), nav_resolution=0.1,
          width=48, height=48)


@pytest.fixture(scope="module")
def samurai_env():
    env = sb3_egonav.make_env("habitat2019", **KW)
    yield env
    env.close()


def test_samurai_episodes(samurai_env):
    eps = samurai_env.unwrapped.episodes
    assert len(eps) == 20
    assert [e.episode_id for e in eps[:2]] == ["samurai_00000", "samurai_00001"]
    # no absolute path; the flat tops of the monastery's buildings (7.3 m up) are a floor of their own
    assert {e.scene_id for e in eps} == {"samurai.urdf", "samurai.urdf#floor1"}
    assert all(1.0 <= e.geodesic_distance <= 30.0 for e in eps)
    assert samurai_env.unwrapped.scenes.spec("samurai.urdf").wall_height < 40.0


def test_samurai_expert_succeeds(samurai_env):
    env, base = samurai_env, samurai_env.unwrapped
    base.render_observations = False  # the expert reads the simulator's state, not the images
    try:
        expert, successes = ShortestPathExpert(env), []
        for i in range(20):
            env.reset(seed=i, options={"episode_index": i})
            for _ in range(base.config.max_episode_steps):
                _, _, term, trunc, info = env.step(expert.act())
                if term or trunc:
                    break
            successes.append(info["is_success"])
    finally:
        base.render_observations = True
    assert np.mean(successes) >= 0.95, successes


def test_samurai_depth_is_not_empty(samurai_env):
    for i in (0, 5, 10):
        obs, _ = samurai_env.reset(seed=0, options={"episode_index": i})
        depth = obs["depth"][0]
        assert np.isfinite(depth).all()
        assert depth.std() > 0.01  # structure in view, not a blank frame
        assert 0.02 < float(depth.mean()) < 0.98


def test_habitat_glb_end_to_end(tmp_path, capsys, monkeypatch):
    """A Y-up ``.glb`` and a Habitat episode file, written here, evaluated by the command line."""
    monkeypatch.setenv("SB3_EGONAV_CACHE", str(tmp_path / "cache"))
    scene_dir = tmp_path / "scene_datasets"
    (scene_dir / "mine").mkdir(parents=True)
    write_flat_glb(scene_dir / "mine" / "flat.glb")
    starts_goals = [((1.0, 1.0, 0.0), (5.0, 3.0)), ((5.0, 1.0, math.pi), (1.5, 2.0)),
                    ((2.0, 3.0, -math.pi / 2), (4.0, 1.0))]
    records = []
    for k, ((sx, sy, yaw), (gx, gy)) in enumerate(starts_goals):
        records.append({
            "episode_id": str(k), "scene_id": "data/scene_datasets/mine/flat.glb",
            "start_position": list(geometry.world_to_habitat((sx, sy, 0.0))),
            "start_rotation": list(geometry.yaw_to_habitat_rotation(yaw)),
            "info": {"geodesic_distance": math.hypot(gx - sx, gy - sy) + 0.05},
            "goals": [{"position": list(geometry.world_to_habitat((gx, gy, 0.0))), "radius": None}],
        })
    path = tmp_path / "val.json.gz"
    path.write_bytes(gzip.compress(json.dumps({"episodes": records}).encode()))
    assert main(["evaluate", "expert", "--habitat-episodes", str(path), "--scene-dir", str(scene_dir),
                 "--workers", "2", "--quiet", "--size", "32"]) == 0
    out = capsys.readouterr().out
    header = next(line for line in out.splitlines() if line.startswith("| Agent"))
    row = next(line for line in out.splitlines() if line.startswith("| expert"))
    table = dict(zip([c.strip() for c in header.split("|")], [c.strip() for c in row.split("|")]))
    assert table["n"] == "3"
    assert table["Succ. ↑"] == "1.000 ± 0.000"  # every goal reached: the frames agree
