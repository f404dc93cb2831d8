"""The navigation grids of meshes, cached on disk: built once, then loaded."""

from __future__ import annotations

import numpy as np
import pytest
import trimesh

from sb3_egonav.scenes import scene_from_mesh
from sb3_egonav.sim.navgrid import NavGrid
from sb3_egonav.tasks import navcache
from tests.scenes.meshes import flat_mesh, to_y_up, write_flat_glb


@pytest.fixture
def glb(tmp_path, monkeypatch):
    monkeypatch.setenv("SB3_EGONAV_CACHE", str(tmp_path / "cache"))
    navcache._cached_grid.cache_clear()
    write_flat_glb(tmp_path / "flat.glb")
    yield tmp_path / "flat.glb"
    navcache._cached_grid.cache_clear()


def test_a_mesh_grid_is_built_once_then_loaded(glb, monkeypatch, capsys):
    spec = scene_from_mesh(glb)
    grid = navcache.navgrid_of(spec, 0.1, 1.5, 0.1, progress=True)
    assert "navigation grid of flat" in capsys.readouterr().err  # the progress bar
    path = navcache.grid_cache_path(spec, 0.1, 1.5, 0.1)
    assert path.exists() and path.parent.name == "navgrids"
    expected = NavGrid.from_scene(spec, 0.1, 1.5, 0.1)
    np.testing.assert_array_equal(grid.free, expected.free)
    navcache._cached_grid.cache_clear()
    monkeypatch.setattr(navcache, "rasterize_scene", lambda *a, **k: pytest.fail("built again"))
    loaded = navcache.navgrid_of(spec, 0.1, 1.5, 0.1)
    np.testing.assert_array_equal(loaded.free, expected.free)
    np.testing.assert_array_equal(loaded.clearance, expected.clearance)
    assert loaded.origin == expected.origin
    assert navcache.navgrid_of(spec, 0.1, 1.5, 0.1) is loaded  # and kept in memory


def test_the_key_follows_the_geometry_and_the_agent(glb):
    spec = scene_from_mesh(glb)
    key = navcache.grid_cache_path(spec, 0.1, 1.5, 0.1)
    assert navcache.grid_cache_path(spec, 0.18, 1.5, 0.1) != key
    assert navcache.grid_cache_path(spec, 0.1, 0.88, 0.1) != key
    assert navcache.grid_cache_path(spec, 0.1, 1.5, 0.05) != key
    assert navcache.grid_cache_path(scene_from_mesh(glb, scale=2.0), 0.1, 1.5, 0.1) != key
    assert navcache.grid_cache_path(scene_from_mesh(glb, scene_id="other"), 0.1, 1.5, 0.1) == key
    trimesh.Scene([to_y_up(flat_mesh(ceiling=False))]).export(str(glb))  # new content, same file
    assert navcache.grid_cache_path(scene_from_mesh(glb), 0.1, 1.5, 0.1) != key


def test_a_damaged_cache_file_is_rebuilt(glb):
    spec = scene_from_mesh(glb)
    path = navcache.grid_cache_path(spec, 0.1, 1.5, 0.1)
    path.parent.mkdir(parents=True)
    path.write_bytes(b"not an npz")
    grid = navcache.navgrid_of(spec, 0.1, 1.5, 0.1)
    assert grid.free.any() and path.stat().st_size > 100
