"""Scene sets: mesh files, folders and SceneSpecs by scene id, ids relative to their folder."""

from __future__ import annotations

import pytest

from sb3_egonav.scenes import MeshScenes, SceneSet, scene_set
from sb3_egonav.scenes.collection import is_builtin_scene_id
from tests.scenes.meshes import flat_mesh, write_flat_glb


@pytest.fixture(scope="module")
def folder(tmp_path_factory):
    d = tmp_path_factory.mktemp("scenes")
    write_flat_glb(d / "flat.glb")
    (d / "more").mkdir()
    flat_mesh().export(d / "more" / "flat.obj")
    (d / "notes.txt").write_text("not a mesh")
    return d


def test_folder_ids_are_relative_paths(folder):
    s = scene_set(folder)
    assert s.ids == ("flat.glb", "more/flat.obj")
    assert s.folders == (folder.resolve(),)
    spec = s.spec("more/flat.obj")
    assert spec.scene_id == "more/flat.obj" and spec.mesh_z_up
    assert s.spec("flat.glb").mesh_z_up is False  # GLB: Y-up by default
    assert SceneSet.episode_prefix("more/flat.obj") == "more/flat"
    assert SceneSet.episode_prefix("val_003") == "val_003"


def test_files_specs_and_mesh_scenes(folder, room_factory):
    s = scene_set([folder / "flat.glb", room_factory(scene_id="box_room")])
    assert s.ids == ("flat.glb", "box_room")
    assert s.spec("box_room").mesh_path is None
    cm = scene_set(MeshScenes(str(folder / "more" / "flat.obj"), scale=0.5, z_up=True))
    lo_hi = cm.spec("flat.obj").bounds
    assert lo_hi[2] - lo_hi[0] == pytest.approx(3.0 + 0.2, abs=1e-6)  # 6 m at scale 0.5, padded
    assert MeshScenes(["a.obj", "b.glb"]).paths == ("a.obj", "b.glb")


def test_ids_resolve_under_the_folders(folder):
    s = scene_set(None, scene_dir=folder)
    assert s.ids == () and s.has("more/flat.obj")
    assert s.resolve("data/scene_datasets/more/flat.obj") == folder / "more" / "flat.obj"
    assert s.spec("data/scene_datasets/flat.glb").scene_id == "data/scene_datasets/flat.glb"
    assert s.spec("tiny_000").scene_id == "tiny_000"  # built-in ids still resolve
    with pytest.raises(FileNotFoundError, match=r"'gone\.glb'.*" + str(folder.resolve())):
        s.spec("gone.glb")


def test_bad_scenes_are_refused(folder, tmp_path):
    with pytest.raises(FileNotFoundError, match="missing.obj"):
        scene_set(tmp_path / "missing.obj")
    with pytest.raises(ValueError, match="no mesh file"):
        scene_set(tmp_path)
    with pytest.raises(ValueError, match="unsupported extension"):
        scene_set(folder / "notes.txt")
    (tmp_path / "other").mkdir()
    write_flat_glb(tmp_path / "other" / "flat.glb")
    with pytest.raises(ValueError, match="two scenes have the id 'flat.glb'"):
        scene_set([folder / "flat.glb", tmp_path / "other" / "flat.glb"])
    with pytest.raises(TypeError):
        scene_set([3])
    with pytest.raises(ValueError, match="different scale"):
        scene_set([MeshScenes(str(folder / "flat.glb"), scale=2.0), folder / "more" / "flat.obj"])


def test_builtin_ids():
    assert is_builtin_scene_id("val_003") and is_builtin_scene_id("tiny_house_12")
    assert not is_builtin_scene_id("flat.glb") and not is_builtin_scene_id("val_x")
