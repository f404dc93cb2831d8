"""Buildings of several floors: a two-storey house written by the test, its floors found, a
navigation grid per floor checked against the reference planner, episodes on both floors, the
camera at the upper floor, Habitat episodes played on the floor of their start."""

from __future__ import annotations

import gzip
import json
import math

import numpy as np
import pytest
import trimesh

import sb3_egonav
from sb3_egonav.agents import ShortestPathExpert
from sb3_egonav.scenes import MeshScenes, load_mesh, scene_set
from sb3_egonav.tasks import EpisodeSampling, load_habitat_episodes, save_habitat_episodes
from sb3_egonav.tasks.episodes import Episode
from sb3_egonav.tasks.navcache import scene_and_grid
from tests.scenes.meshes import UPPER_Z, house_floor_specs, house_mesh, to_y_up
from tests.sim.reference_planner import ReferencePlanner

AGENT = (0.1, 1.5, 0.05)
KW = dict(width=64, height=64, nav_resolution=0.05)


@pytest.fixture(scope="module")
def house(tmp_path_factory):
    path = tmp_path_factory.mktemp("house") / "house.obj"
    house_mesh().export(path)
    return path


@pytest.fixture(autouse=True)
def fresh_cache(tmp_path, monkeypatch):
    monkeypatch.setenv("SB3_EGONAV_CACHE", str(tmp_path / "cache"))


def test_the_floors_are_found(house):
    mesh = load_mesh(house)
    assert mesh.floors == pytest.approx((0.0, UPPER_Z))  # the flat roof (5.4 m, no walls on it) is none
    upper = load_mesh(house, floor=1)
    assert upper.floor == 1 and upper.floors == pytest.approx((-UPPER_Z, 0.0))
    np.testing.assert_allclose(upper.vertices[:, 2], mesh.vertices[:, 2] - UPPER_Z, atol=1e-9)
    scenes = scene_set(house)
    assert scenes.floor_ids("house.obj") == ("house.obj", "house.obj#floor1")
    spec = scenes.spec("house.obj#floor1")
    assert spec.mesh_floor == 1 and spec.wall_height == pytest.approx(2.7)
    assert scenes.has("house.obj#floor1") and not scenes.has("nope.obj#floor1")
    assert scenes.episode_prefix("house.obj#floor1") == "house_floor1"
    with pytest.raises(ValueError, match="has 2 floor"):
        scenes.spec("house.obj#floor2")
    with pytest.raises(ValueError, match="stairs"):
        MeshScenes(str(house), stairs=True)


def test_a_single_storey_mesh_has_one_floor(tmp_path):
    from tests.scenes.meshes import flat_mesh

    path = tmp_path / "flat.obj"
    flat_mesh().export(path)  # its ceiling faces down: no floor above it
    assert load_mesh(path).floors == (0.0,)
    # the same flat with faces of both orientations on its floor: floors and ceilings cannot be
    # told apart, so only the ground floor counts
    both = trimesh.util.concatenate([flat_mesh(), house_mesh()])
    both.faces[:2] = both.faces[:2, ::-1]  # the flat's floor quad flipped
    both.export(tmp_path / "mixed.obj")
    assert load_mesh(tmp_path / "mixed.obj").floors == (0.0,)


def test_a_ramp_is_not_navigable(tmp_path):
    """A 10 degree ramp up to 1 m (gentle enough to count as horizontal): only its foot, below the
    0.1 m step height, is floor; the rest is an obstacle."""
    from sb3_egonav.scenes import mesh_navigability

    rise = math.tan(math.radians(10.0))
    v = [[0, 0, 0], [8, 0, 0], [8, 4, 0], [0, 4, 0],  # the floor
         [2, 1, 0], [2 + 1 / rise, 1, 1], [2 + 1 / rise, 3, 1], [2, 3, 0]]  # the ramp, x from 2 to 7.7
    path = tmp_path / "ramp.obj"
    trimesh.Trimesh(v, [[0, 1, 2], [0, 2, 3], [4, 5, 6], [4, 6, 7]], process=False).export(path)
    floor, obstacle = mesh_navigability(load_mesh(path), (0.0, 0.0, 8.0, 4.0), 0.05, 1.5)
    xs = 2.0 + np.array([0.1, 0.3, 0.8, 3.0, 5.0])  # along the ramp's middle, y = 2: 0.02, 0.05, 0.14, 0.53, 0.88 m up
    cells = [obstacle[40, int(x / 0.05)] for x in xs]
    assert cells == [False, False, True, True, True], list(zip(xs * rise - 2 * rise, cells))
    assert load_mesh(path).floors == (0.0,)


def test_each_floor_grid_agrees_with_the_reference_planner(house):
    scenes = scene_set(house)
    rng = np.random.default_rng(0)
    for fid, ref_spec in zip(scenes.floor_ids("house.obj"), house_floor_specs()):
        _, grid = scene_and_grid(fid, scenes, *AGENT)
        ref = ReferencePlanner(ref_spec, AGENT[0])
        free = np.argwhere(grid.free)
        errs = []
        while len(errs) < 25:
            a, b = (grid.cell_center(*map(int, free[rng.integers(len(free))])) for _ in range(2))
            if not (ref.navigable(a) and ref.navigable(b)) or math.dist(a, b) < 1.0:
                continue
            errs.append(grid.geodesic_field(b).distance(*a) / ref.distance(a, b) - 1)
        errs = np.asarray(errs)
        assert errs.min() > -0.01 and errs.max() < 0.10 and np.median(errs) < 0.07, (fid, errs)
        # the stair is an obstacle of the ground floor, the stairwell a hole of the upper floor
        assert not grid.is_navigable(2.0, 5.45)
        # each floor's own inner wall: a wall on the ground floor is open space upstairs
        assert grid.is_navigable(4.0, 1.0) == (fid != "house.obj")
        assert grid.is_navigable(2.0, 3.0) == (fid == "house.obj")


def test_the_expert_reaches_goals_on_both_floors(house):
    env = sb3_egonav.make_env("habitat2019", scenes=house, episodes=EpisodeSampling(per_scene=12, seed=0), **KW)
    base = env.unwrapped
    try:
        eps = base.episodes
        floors = [e.scene_id for e in eps]
        # spread over the floors in proportion to their navigable area (36.6 m² and 35.9 m²)
        assert floors.count("house.obj") == 6 and floors.count("house.obj#floor1") == 6
        assert {e.episode_id for e in eps if e.scene_id.endswith("floor1")} == {f"house_floor1_{i:05d}" for i in range(6)}
        base.render_observations = False
        expert, successes = ShortestPathExpert(env), []
        for i in range(len(eps)):
            env.reset(seed=i, options={"episode_index": i})
            for _ in range(base.config.max_episode_steps):
                _, _, term, trunc, info = env.step(expert.act())
                if term or trunc:
                    break
            successes.append(info["is_success"])
        assert all(successes), successes
    finally:
        env.close()


def _episode(scene_id: str, scenes) -> Episode:
    # at (2, 1.5) facing +y: upstairs the wall at y = 3 is 1.45 m ahead, downstairs the stair (y = 5)
    grid = scene_and_grid(scene_id, scenes, *AGENT)[1]
    d = grid.geodesic_field((7.0, 1.0)).distance(2.0, 1.5)
    return Episode("look", scene_id, (2.0, 1.5, math.pi / 2), (7.0, 1.0), d, math.dist((2.0, 1.5), (7.0, 1.0)))


def test_depth_at_the_upper_floor_sees_the_upper_floor(house):
    env = sb3_egonav.make_env("habitat2019", scenes=house, episodes=EpisodeSampling(per_scene=4, seed=0), **KW)
    base = env.unwrapped
    try:
        depths = {}
        for sid in ("house.obj", "house.obj#floor1"):
            env.reset(seed=0, options={"episode": _episode(sid, base.scenes)})
            depth, _ = base.world.render(2.0, 1.5, math.pi / 2)
            depths[sid] = depth
        cam = base.world.camera
        fx, fy, cx, cy = cam.intrinsics()
        mid = cam.width // 2
        assert float(depths["house.obj#floor1"][int(cy), mid]) == pytest.approx(1.45, abs=0.03)
        assert float(depths["house.obj"][int(cy), mid]) == pytest.approx(3.5, abs=0.05)
        # the bottom rows see the floor under the camera, 1.25 m below it on either floor
        v = cam.height - 1
        expected = cam.camera_height / ((v + 0.5 - cy) / fy)
        for d in depths.values():
            assert float(d[v, mid]) == pytest.approx(expected, rel=0.05)
    finally:
        env.close()


def _habitat(eid, start, goal, scene="house.glb"):
    return {"episode_id": eid, "scene_id": scene, "start_position": start, "start_rotation": [0, 0, 0, 1],
            "info": {}, "goals": [{"position": goal, "radius": None}]}


@pytest.fixture(scope="module")
def habitat_house(tmp_path_factory):
    d = tmp_path_factory.mktemp("scene_datasets")
    trimesh.Scene([to_y_up(house_mesh())]).export(str(d / "house.glb"))  # Habitat's axis: y up
    return d


def _write(path, episodes) -> None:
    with gzip.open(path, "wt") as fh:
        json.dump({"episodes": episodes}, fh)


def test_habitat_episodes_are_played_on_the_floor_of_their_start(habitat_house, tmp_path):
    scenes = scene_set(None, scene_dir=habitat_house)
    path = tmp_path / "val.json.gz"
    # Habitat's (x, y, z) is the world's (x, -z, y): upstairs from (1, 1) to (1, 5) round the wall
    # at y = 3 (through the door at x > 6); downstairs the same points are joined straight
    _write(path, [_habitat("up", [1.0, UPPER_Z + 0.05, -1.0], [1.0, UPPER_Z, -4.5]),
                  _habitat("down", [1.0, 0.02, -1.0], [1.0, 0.0, -4.5])])
    eps = {e.episode_id: e for e in load_habitat_episodes(path, scenes, *AGENT)}
    assert eps["up"].scene_id == "house.glb#floor1" and eps["down"].scene_id == "house.glb"
    expected = ReferencePlanner(house_floor_specs()[1], AGENT[0]).distance((1.0, 1.0), (1.0, 4.5))
    assert expected > 10.0
    assert eps["up"].geodesic_distance == pytest.approx(expected, rel=0.08)
    assert eps["down"].geodesic_distance == pytest.approx(3.5, abs=0.1)
    # written back, the upper floor's positions are at its height, the scene id the file's
    out = tmp_path / "back.json.gz"
    save_habitat_episodes(out, list(eps.values()), scenes)
    back = {r["episode_id"]: r for r in json.loads(gzip.decompress(out.read_bytes()))["episodes"]}
    assert back["up"]["scene_id"] == "house.glb"
    assert back["up"]["start_position"][1] == pytest.approx(UPPER_Z, abs=1e-6)
    assert back["down"]["start_position"][1] == pytest.approx(0.0, abs=1e-6)
    again = {e.episode_id: e for e in load_habitat_episodes(out, scenes, *AGENT)}
    assert {k: e.scene_id for k, e in again.items()} == {k: e.scene_id for k, e in eps.items()}
    for k, e in eps.items():
        assert again[k].geodesic_distance == pytest.approx(e.geodesic_distance, abs=1e-9)
    env = sb3_egonav.make_env("habitat2019", episodes=path, scenes=habitat_house, **KW)
    try:
        env.reset(seed=0, options={"episode_id": "up"})
        assert env.unwrapped.scene.mesh_floor == 1
    finally:
        env.close()


@pytest.mark.parametrize("start, goal, match", [
    ([1.0, 1.3, -1.0], [1.0, 1.3, -4.5], "on none of its floors"),
    ([1.0, UPPER_Z, -1.0], [1.0, 0.0, -4.5], "start is on floor 1 and its goal on floor 0"),
])
def test_habitat_episodes_off_the_floors_are_refused(habitat_house, tmp_path, start, goal, match):
    path = tmp_path / "bad.json.gz"
    _write(path, [_habitat("7", start, goal)])
    with pytest.raises(ValueError, match=match) as err:
        load_habitat_episodes(path, scene_set(None, scene_dir=habitat_house), *AGENT)
    assert "episode 7" in str(err.value)
