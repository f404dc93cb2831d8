"""Habitat's PointNav format: the frame conversion both ways, reading and writing, and the CLI.

Habitat's frame is x right, y up, z backward: a world point (x, y, z) (z up) is Habitat's
(x, z, -y). Habitat's agent looks along its -z; turned by theta about +y it looks along
(-sin theta, 0, -cos theta), the world's (cos(theta + pi/2), sin(theta + pi/2)): a world yaw is
Habitat's theta = yaw - pi/2, so facing the world's +x (yaw 0) is [0, -sin(pi/4), 0, cos(pi/4)].
"""

from __future__ import annotations

import gzip
import json
import math
import warnings

import numpy as np
import pytest
import trimesh

import sb3_egonav
from sb3_egonav import geometry
from sb3_egonav.actions import MOVE_FORWARD
from sb3_egonav.cli import main
from sb3_egonav.scenes import scene_set
from sb3_egonav.tasks import (
    EpisodeSampling,
    load_habitat_episodes,
    sample_scene_episodes,
    save_habitat_episodes,
)
from sb3_egonav.tasks.habitat import is_habitat_episode_file
from tests.scenes.meshes import write_flat_glb

KW = dict(width=16, height=16, nav_resolution=0.1)
S2 = math.sqrt(0.5)


def test_points_round_trip():
    rng = np.random.default_rng(0)
    for p in rng.normal(size=(20, 3)) * 10:
        h = geometry.world_to_habitat(p)
        np.testing.assert_allclose(geometry.habitat_to_world(h), p)
    assert geometry.world_to_habitat((1.0, 2.0, 3.0)) == (1.0, 3.0, -2.0)  # up is y, forward -z


def test_rotations_round_trip():
    for yaw in np.linspace(-math.pi + 1e-6, math.pi, 37):
        q = geometry.yaw_to_habitat_rotation(yaw)
        assert np.linalg.norm(q) == pytest.approx(1.0)
        assert geometry.wrap_angle(geometry.habitat_rotation_to_yaw(q) - yaw) == pytest.approx(0.0, abs=1e-9)
        assert geometry.habitat_rotation_to_yaw(-np.asarray(q)) == pytest.approx(
            geometry.habitat_rotation_to_yaw(q))  # q and -q are one rotation


def _forward(q) -> np.ndarray:
    """Habitat's agent forward (its -z) turned by q = [x, y, z, w] (trimesh's order is w, x, y, z)."""
    m = trimesh.transformations.quaternion_matrix([q[3], q[0], q[1], q[2]])[:3, :3]
    return m @ np.array([0.0, 0.0, -1.0])


@pytest.mark.parametrize("yaw, quat, habitat_forward", [
    (0.0, [0.0, -S2, 0.0, S2], [1, 0, 0]),          # facing the world's +x: Habitat's +x
    (math.pi / 2, [0.0, 0.0, 0.0, 1.0], [0, 0, -1]),  # the world's +y: Habitat's -z, no rotation
    (math.pi, [0.0, S2, 0.0, S2], [-1, 0, 0]),
    (-math.pi / 2, [0.0, 1.0, 0.0, 0.0], [0, 0, 1]),  # the world's -y: Habitat's +z
])
def test_hand_checked_poses(yaw, quat, habitat_forward):
    q = geometry.yaw_to_habitat_rotation(yaw)
    assert np.allclose(q, quat) or np.allclose(q, -np.asarray(quat))
    np.testing.assert_allclose(_forward(quat), habitat_forward, atol=1e-12)
    world = geometry.habitat_to_world(_forward(quat))
    np.testing.assert_allclose(world, (math.cos(yaw), math.sin(yaw), 0.0), atol=1e-12)
    assert geometry.habitat_rotation_to_yaw(quat) == pytest.approx(geometry.wrap_angle(yaw))


@pytest.fixture(scope="module")
def scene_dir(tmp_path_factory):
    d = tmp_path_factory.mktemp("scene_datasets")
    (d / "test").mkdir()
    write_flat_glb(d / "test" / "flat.glb")  # Habitat's axis convention: y up
    return d


@pytest.fixture(autouse=True)
def fresh_cache(tmp_path, monkeypatch):
    monkeypatch.setenv("SB3_EGONAV_CACHE", str(tmp_path / "cache"))


def _episode(eid, start, yaw_quat, goal, geodesic, scene="data/scene_datasets/test/flat.glb"):
    return {"episode_id": eid, "scene_id": scene, "start_position": start, "start_rotation": yaw_quat,
            "info": {"geodesic_distance": geodesic, "difficulty": "easy"},
            "goals": [{"position": goal, "radius": None}], "shortest_paths": None, "start_room": None}


def _write(path, episodes) -> None:
    with gzip.open(path, "wt") as fh:
        json.dump({"episodes": episodes}, fh)


@pytest.fixture
def habitat_file(tmp_path):
    """Three episodes written as Habitat writes them: from room A at (1, 1) facing +x to (5, 3) in
    room B (straight through the door at x = 3, y in [1.5, 2.5]), and two more; the second's
    stored geodesic is wrong (3.2 m here)."""
    eps = [
        _episode("0", [1.0, 0.0, -1.0], [0.0, -S2, 0.0, S2], [5.0, 0.0, -3.0], 4.5),
        _episode("1", [1.5, 0.0, -2.0], [0.0, 0.0, 0.0, 1.0], [4.5, 0.0, -1.0], 20.0),
        _episode("2", [2.0, 0.0, -0.8], [0.0, 1.0, 0.0, 0.0], [1.0, 0.0, -2.0], 1.56),
    ]
    path = tmp_path / "val.json.gz"
    _write(path, eps)
    return path


def test_read_a_habitat_file(scene_dir, habitat_file):
    assert is_habitat_episode_file(habitat_file)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        eps = load_habitat_episodes(habitat_file, scene_set(None, scene_dir=scene_dir), resolution=0.1)
    assert len(caught) == 1  # one warning for the whole file
    msg = str(caught[0].message)
    assert "1 of 3 episodes" in msg and "episode 1" in msg and "val.json.gz" in msg
    e0 = eps[0]
    assert e0.episode_id == "0" and e0.scene_id == "data/scene_datasets/test/flat.glb"
    np.testing.assert_allclose(e0.start[:2], (1.0, 1.0), atol=0.06)  # snapped to a cell centre at most
    assert e0.start[2] == pytest.approx(0.0)
    np.testing.assert_allclose(e0.goal, (5.0, 3.0), atol=0.06)
    assert e0.geodesic_distance == pytest.approx(math.hypot(4.0, 2.0), abs=0.05)  # through the door
    assert eps[1].start[2] == pytest.approx(math.pi / 2)  # the identity faces Habitat's -z, our +y
    assert eps[2].start[2] == pytest.approx(-math.pi / 2)
    env = sb3_egonav.make_env("habitat2019", episodes=habitat_file, scenes=scene_dir, **KW)
    try:
        with pytest.warns(UserWarning, match="1 of 3 episodes"):
            _, info = env.reset(seed=0, options={"episode_id": "0"})
        _, _, _, _, info = env.step(MOVE_FORWARD)
        assert info["pose"][0] == pytest.approx(e0.start[0] + 0.25) and info["pose"][1] == pytest.approx(e0.start[1])
    finally:
        env.close()


def test_write_and_read_back(scene_dir, tmp_path):
    scenes = scene_set(scene_dir)
    ours = sample_scene_episodes(scenes, 0.1, 1.5, 0.1, EpisodeSampling(per_scene=5))
    path = save_habitat_episodes(tmp_path / "out.json.gz", ours, scenes, scene_prefix="data/scene_datasets/")
    doc = json.loads(gzip.decompress(path.read_bytes()))
    rec = doc["episodes"][0]
    assert rec["scene_id"] == "data/scene_datasets/test/flat.glb" and rec["episode_id"] == "test/flat_00000"
    assert rec["start_position"][1] == pytest.approx(0.0, abs=1e-6)  # on the file's floor, y up
    x, y, yaw = ours[0].start
    assert rec["start_position"][0] == pytest.approx(x) and rec["start_position"][2] == pytest.approx(-y)
    np.testing.assert_allclose(rec["start_rotation"], geometry.yaw_to_habitat_rotation(yaw))
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # the geodesics agree
        back = load_habitat_episodes(path, scene_set(None, scene_dir=scene_dir), resolution=0.1)
    for a, b in zip(ours, back):
        np.testing.assert_allclose(a.start, b.start, atol=1e-9)
        np.testing.assert_allclose(a.goal, b.goal, atol=1e-9)
        assert a.geodesic_distance == pytest.approx(b.geodesic_distance, abs=1e-9)


def test_bad_habitat_files(scene_dir, tmp_path):
    scenes = scene_set(None, scene_dir=scene_dir)
    missing = tmp_path / "missing.json.gz"
    _write(missing, [_episode("7", [1.0, 0.0, -1.0], [0, 0, 0, 1], [5.0, 0.0, -3.0], 5.0, scene="gibson/x.glb")])
    with pytest.raises(FileNotFoundError, match=r"missing\.json\.gz: scene 'gibson/x\.glb' of episode 7 .*"
                       + str(scene_dir.resolve())):
        load_habitat_episodes(missing, scenes, resolution=0.1)
    off = tmp_path / "off.json.gz"
    _write(off, [_episode("9", [3.0, 0.0, -0.7], [0, 0, 0, 1], [5.0, 0.0, -3.0], 5.0)])  # in the wall
    with pytest.raises(ValueError, match=r"off\.json\.gz: episode 9: the start .* is off the navigable area"):
        load_habitat_episodes(off, scenes, resolution=0.1)
    high = tmp_path / "high.json.gz"  # 2 m up: on no floor of the one-storey flat
    _write(high, [_episode("4", [1.0, 2.0, -1.0], [0, 0, 0, 1], [5.0, 2.0, -3.0], 5.0)])
    with pytest.raises(ValueError, match=r"high\.json\.gz: episode 4: its start is 2\.00 m above .* none of its floors"):
        load_habitat_episodes(high, scenes, resolution=0.1)
    bad = tmp_path / "bad.json.gz"
    _write(bad, [{"episode_id": "3", "scene_id": "test/flat.glb", "start_position": [1, 0], "goals": []}])
    with pytest.raises(ValueError, match="episode 3"):
        load_habitat_episodes(bad, scenes, resolution=0.1)
    sideways = scene_set(None, scene_dir=scene_dir).with_z_up(True)
    with pytest.raises(ValueError, match="read Z-up"):
        load_habitat_episodes(off, sideways, resolution=0.1)


def test_cli_evaluates_a_habitat_dataset(scene_dir, habitat_file, capsys):
    argv = ["evaluate", "pretrained:gt_policy", "--habitat-episodes", str(habitat_file), "--scene-dir",
            str(scene_dir), "--workers", "1", "--quiet"]
    with pytest.warns(UserWarning, match="1 of 3 episodes"):
        assert main(argv) == 0
    out = capsys.readouterr().out
    row = next(line for line in out.splitlines() if line.startswith("| gt_policy"))
    assert row.rstrip().endswith("| 3 |") and "SPL" in out
    assert f"scene_dir={scene_dir}" in out


@pytest.fixture
def split_dataset(tmp_path):
    """Habitat's layout of a dataset split per scene: ``val/val.json.gz`` without episodes, and
    ``val/content/<scene>.json.gz`` per scene; two scenes (the flat twice), two episodes each."""
    scene_dir = tmp_path / "scene_datasets"
    (scene_dir / "test").mkdir(parents=True)
    for name in ("flat", "flat_b"):
        write_flat_glb(scene_dir / "test" / f"{name}.glb")
    content = tmp_path / "val" / "content"
    content.mkdir(parents=True)
    _write(tmp_path / "val" / "val.json.gz", [])
    for name in ("flat", "flat_b"):
        scene = f"data/scene_datasets/test/{name}.glb"
        _write(content / f"{name}.json.gz", [
            _episode("0", [1.0, 0.0, -1.0], [0.0, -S2, 0.0, S2], [5.0, 0.0, -3.0], math.hypot(4.0, 2.0), scene),
            _episode("1", [2.0, 0.0, -0.8], [0.0, 1.0, 0.0, 0.0], [1.0, 0.0, -2.0], 1.56, scene),
        ])
    return tmp_path / "val" / "val.json.gz", scene_dir


def _record_reads(monkeypatch) -> list[str]:
    """The order in which episode files are read and converted."""
    from sb3_egonav.tasks import habitat

    events: list[str] = []
    read, convert = habitat._read_doc, habitat._convert_all

    def reading(path):
        events.append(f"read {path.name}")
        return read(path)

    def converting(path, *args, **kwargs):
        events.append(f"convert {path.name}")
        return convert(path, *args, **kwargs)

    monkeypatch.setattr(habitat, "_read_doc", reading)
    monkeypatch.setattr(habitat, "_convert_all", converting)
    return events


def test_a_dataset_split_per_scene_is_read_one_file_at_a_time(split_dataset, monkeypatch):
    top, scene_dir = split_dataset
    assert is_habitat_episode_file(top)
    events = _record_reads(monkeypatch)
    eps = load_habitat_episodes(top, scene_set(None, scene_dir=scene_dir), resolution=0.1)
    assert events == ["read val.json.gz", "read flat.json.gz", "convert flat.json.gz",
                      "read flat_b.json.gz", "convert flat_b.json.gz"]
    assert [e.episode_id for e in eps] == ["flat/0", "flat/1", "flat_b/0", "flat_b/1"]
    assert [e.scene_id for e in eps] == ["data/scene_datasets/test/flat.glb"] * 2 + ["data/scene_datasets/test/flat_b.glb"] * 2
    assert eps[0].geodesic_distance == pytest.approx(math.hypot(4.0, 2.0), abs=0.05)  # through the door
    assert eps[2].geodesic_distance == pytest.approx(eps[0].geodesic_distance)


def test_only_the_files_of_the_scenes_needed_are_read(split_dataset, monkeypatch):
    top, scene_dir = split_dataset
    events = _record_reads(monkeypatch)
    one = scene_set(scene_dir / "test" / "flat_b.glb", scene_dir=scene_dir)  # one scene file given
    eps = load_habitat_episodes(top, one, resolution=0.1)
    assert [e.episode_id for e in eps] == ["flat_b/0", "flat_b/1"]
    assert "read flat.json.gz" not in events
    events.clear()
    eps = load_habitat_episodes(top, scene_set(None, scene_dir=scene_dir), resolution=0.1, content_scenes=["flat"])
    assert [e.episode_id for e in eps] == ["flat/0", "flat/1"] and "read flat_b.json.gz" not in events
    with pytest.raises(FileNotFoundError, match=r"no per-scene file for scene\(s\) \['nope'\].*content"):
        load_habitat_episodes(top, scene_set(None, scene_dir=scene_dir), content_scenes=["nope"])
    # make_env with the scene folder reads the files of all its scenes
    env = sb3_egonav.make_env("habitat2019", episodes=top, scenes=scene_dir, **KW)
    try:
        assert [e.episode_id for e in env.unwrapped.episodes] == ["flat/0", "flat/1", "flat_b/0", "flat_b/1"]
        _, info = env.reset(seed=0, options={"episode_id": "flat_b/0"})
        assert info["episode_id"] == "flat_b/0"
    finally:
        env.close()
