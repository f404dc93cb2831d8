"""Episodes of your own scenes: sampled on first use (deterministic, cached), or read from a file."""

from __future__ import annotations

import math

import numpy as np
import pytest
import trimesh

import sb3_egonav
from sb3_egonav.scenes import MeshScenes, scene_set
from sb3_egonav.tasks import EpisodeSampling, save_episodes
from sb3_egonav.tasks import scene_episodes as se
from tests.scenes.meshes import FLAT_W, flat_mesh, write_flat_glb

KW = dict(width=16, height=16, nav_resolution=0.1)


@pytest.fixture(scope="module")
def folder(tmp_path_factory):
    d = tmp_path_factory.mktemp("flats")
    write_flat_glb(d / "flat.glb")
    (d / "more").mkdir()
    flat_mesh(ceiling=False).export(d / "more" / "open.obj")
    return d


@pytest.fixture(scope="module")
def centimetres(tmp_path_factory):
    d = tmp_path_factory.mktemp("cm")
    cm = flat_mesh()
    cm.apply_scale(100.0)  # the flat in centimetres
    cm.export(d / "flat_cm.obj")
    return d


@pytest.fixture
def fresh_cache(tmp_path, monkeypatch):
    monkeypatch.setenv("SB3_EGONAV_CACHE", str(tmp_path / "cache"))
    return tmp_path / "cache"


def test_make_env_samples_episodes_in_the_scenes(folder, fresh_cache):
    sampling = EpisodeSampling(per_scene=4, seed=3)
    scenes = MeshScenes(str(folder / "flat.glb"))
    env = sb3_egonav.make_env("habitat2019", scenes=scenes, episodes=sampling, **KW)
    try:
        eps = env.unwrapped.episodes
        assert [e.episode_id for e in eps] == [f"flat_{k:05d}" for k in range(4)]
        assert {e.scene_id for e in eps} == {"flat.glb"}
        assert all(1.0 <= e.geodesic_distance <= 30.0 for e in eps)
        obs, info = env.reset(seed=0, options={"episode_index": 1})
        assert info["scene_id"] == "flat.glb" and env.observation_space.contains(obs)
        assert 0.0 < float(obs["depth"].mean()) < 1.0
        for _ in range(3):
            env.step(1)
    finally:
        env.close()
    assert list((fresh_cache / "episodes").glob("scenes_*.json.gz"))  # cached
    # the same scene and seed give the same episodes, a new seed others
    again = se.sample_scene_episodes(scene_set(scenes), 0.1, 1.5, 0.1, sampling)
    assert again == eps
    other = se.sample_scene_episodes(scene_set(scenes), 0.1, 1.5, 0.1, EpisodeSampling(per_scene=4, seed=4))
    assert other != eps


def test_sampled_episodes_come_from_the_cache(folder, fresh_cache, monkeypatch):
    scenes = scene_set(folder / "flat.glb")
    first = se.sample_scene_episodes(scenes, 0.1, 1.5, 0.1, EpisodeSampling(per_scene=2))
    monkeypatch.setattr(se, "_sample", lambda *a: pytest.fail("sampled again"))
    assert se.sample_scene_episodes(scenes, 0.1, 1.5, 0.1, EpisodeSampling(per_scene=2)) == first


def test_scale_and_axis_are_honoured(folder, centimetres, fresh_cache):
    env = sb3_egonav.make_env("habitat2019", scenes=MeshScenes(str(centimetres), scale=0.01),
                              episodes=EpisodeSampling(per_scene=2), **KW)
    try:
        env.reset(seed=0, options={"episode_index": 0})
        grid = env.unwrapped.navgrid
        assert env.unwrapped.scene.scene_id == "flat_cm.obj"
        assert grid.shape[1] * grid.resolution == pytest.approx(FLAT_W + 0.2, abs=0.11)  # metres
        assert 10.0 < grid.navigable_area < 24.0
    finally:
        env.close()
    up = scene_set(MeshScenes(str(folder / "flat.glb"), z_up=True)).spec("flat.glb")
    assert up.wall_height == pytest.approx(4.0, abs=0.15)  # read sideways: its depth is the height


def test_an_episode_file_resolves_its_scenes(folder, tmp_path, fresh_cache):
    eps = se.sample_scene_episodes(scene_set(folder), 0.1, 1.5, 0.1, EpisodeSampling(per_scene=2))
    assert [e.scene_id for e in eps] == ["flat.glb"] * 2 + ["more/open.obj"] * 2
    assert [e.episode_id for e in eps][2:] == ["more/open_00000", "more/open_00001"]
    path = save_episodes(folder / "eps.json.gz", [e for e in eps if e.scene_id == "flat.glb"])
    # beside the meshes: found without scenes=
    env = sb3_egonav.make_env("habitat2019", episodes=path, **KW)
    try:
        assert env.reset(seed=0, options={"episode_index": 0})[1]["scene_id"] == "flat.glb"
    finally:
        env.close()
    elsewhere = save_episodes(tmp_path / "eps.json.gz", list(eps))
    env = sb3_egonav.make_env("habitat2019", episodes=elsewhere, scenes=folder, **KW)
    try:
        env.reset(seed=0, options={"episode_index": 0})
    finally:
        env.close()
    env = sb3_egonav.make_env("habitat2019", episodes=elsewhere, **KW)
    with pytest.raises(FileNotFoundError, match=r"eps\.json\.gz: scene 'flat\.glb' of episode flat_00000"):
        env.unwrapped.episodes  # noqa: B018


def test_errors_name_the_file_or_episode(folder, tmp_path, fresh_cache):
    pillar = trimesh.creation.box(extents=(0.3, 0.3, 2.0))  # its only horizontal face is 0.09 m²
    pillar.apply_translation((0, 0, 1.0))
    trimesh.util.concatenate([pillar, trimesh.creation.box(extents=(3.0, 0.1, 2.0))]).export(
        tmp_path / "no_floor.obj")
    with pytest.raises(ValueError, match="no_floor.obj"):
        sb3_egonav.make_env("habitat2019", scenes=tmp_path / "no_floor.obj", **KW).unwrapped.episodes  # noqa: B018
    with pytest.raises(FileNotFoundError, match="gone.glb"):
        sb3_egonav.make_env("habitat2019", scenes=tmp_path / "gone.glb", **KW)
    ep = se.sample_scene_episodes(scene_set(folder / "flat.glb"), 0.1, 1.5, 0.1, EpisodeSampling(per_scene=1))[0]
    bad = type(ep)("bad_start", ep.scene_id, (3.0, 0.6, 0.0), ep.goal, ep.geodesic_distance,
                   ep.euclidean_distance)  # inside the middle wall
    env = sb3_egonav.make_env("habitat2019", scenes=folder / "flat.glb", episodes=[bad], **KW)
    try:
        with pytest.raises(ValueError, match="episode bad_start: start .* is not navigable"):
            env.reset(seed=0, options={"episode_index": 0})
    finally:
        env.close()


def test_vec_envs_and_evaluate_take_scenes(folder, fresh_cache):
    kw = dict(KW, scenes=str(folder / "flat.glb"), episodes=EpisodeSampling(per_scene=3))
    venv = sb3_egonav.make_vec_env(2, "habitat2019", vec_env_cls="dummy", **kw)
    try:
        obs = venv.reset()
        assert obs["depth"].shape == (2, 1, 16, 16)
    finally:
        venv.close()
    res = sb3_egonav.evaluate("expert", env_kwargs=kw, n_episodes=3, n_workers=1, progress=False)
    assert [r.scene_id for r in res.records] == ["flat.glb"] * 3
    assert res.mean("success") == 1.0
    assert all(math.isfinite(r.metrics["spl"]) for r in res.records)
    assert np.isfinite(res.mean("spl"))


def test_gymnasium_ids_take_scenes(folder, fresh_cache):
    """The zoo's ``env_kwargs`` reach ``make_env`` through ``gymnasium.make``."""
    import gymnasium as gym

    env = gym.make("sb3_egonav/PointNav-v0", scenes=str(folder / "flat.glb"),
                   episodes=EpisodeSampling(per_scene=2), **KW)
    try:
        assert env.reset(seed=0)[1]["scene_id"] == "flat.glb"
    finally:
        env.close()


def test_records_of_own_scenes_name_their_source(folder, tmp_path, fresh_cache, capsys):
    """Records and tables of an evaluation in your own scenes name the scenes or the episode
    file, not the ``split`` argument (which the built-in houses keep)."""
    from sb3_egonav.cli import main
    from sb3_egonav.evaluation.records import read_records

    kw = dict(KW, scenes=str(folder), episodes=EpisodeSampling(per_scene=2))
    records = tmp_path / "own.jsonl"
    res = sb3_egonav.evaluate("expert", env_kwargs=kw, n_episodes=2, progress=False, records_path=records)
    assert res.split == folder.name and {r.split for r in res.records} == {folder.name}
    assert {r.split for r in read_records(records)} == {folder.name}
    small = dict(width=16, height=16)  # the command line's grid resolution: the preset's
    env = sb3_egonav.make_env("habitat2019", scenes=str(folder), episodes=EpisodeSampling(per_scene=1), **small)
    eps_file = tmp_path / "mine.json.gz"
    save_episodes(eps_file, list(env.unwrapped.episodes))
    env.close()
    res = sb3_egonav.evaluate("expert", env_kwargs=dict(small, episodes=str(eps_file), scenes=str(folder)),
                              n_episodes=2, progress=False)
    assert {r.split for r in res.records} == {"mine.json.gz"}
    builtin = sb3_egonav.evaluate("expert", split="tiny", env_kwargs=dict(KW), n_episodes=1, progress=False)
    assert builtin.split == "tiny" and builtin.records[0].split == "tiny"
    assert main(["evaluate", "expert", "--episodes-file", str(eps_file), "--scenes", str(folder),
                 "--episodes", "2", "--size", "16", "--workers", "1", "--quiet"]) == 0
    out = capsys.readouterr().out
    assert "split=mine.json.gz" in out and "split=val" not in out
    assert main(["demo", "--agent", "expert", "--scenes", str(folder), "--episodes-per-scene", "1", "--episodes",
                 "1", "--size", "16", "--workers", "1", "--no-video", "--quiet", "--out", str(tmp_path / "demo")]) == 0
    out = capsys.readouterr().out
    assert f"split={folder.name}" in out and f"expert on {folder.name} (" in out and "split=val" not in out
