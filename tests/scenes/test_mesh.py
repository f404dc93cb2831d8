"""Tests of mesh scenes: loading OBJ / GLB / PLY / URDF files and rasterizing them."""

from __future__ import annotations

import math
import warnings

import numpy as np
import pytest
import trimesh

from sb3_egonav.scenes import MeshData, load_mesh, mesh_navigability, scene_from_mesh

RES = 0.1
# A 4 m x 3 m room: floor quad at z = 0, four 0.1 m thick walls 2.5 m high, a table
# 1.0 x 0.6 x 0.75 m centred at (2.55, 1.55), and a ceiling-height-only shelf above 2 m.
ROOM_W, ROOM_H = 4.0, 3.0
TABLE = (2.05, 1.25, 3.05, 1.85)  # xmin, ymin, xmax, ymax


def _box(extents, center, rgba) -> trimesh.Trimesh:
    b = trimesh.creation.box(extents=extents)
    b.apply_translation(center)
    b.visual.face_colors = rgba
    return b


def room_mesh() -> trimesh.Trimesh:
    floor = trimesh.Trimesh(
        vertices=[[0, 0, 0], [ROOM_W, 0, 0], [ROOM_W, ROOM_H, 0], [0, ROOM_H, 0]],
        faces=[[0, 1, 2], [0, 2, 3]],
        process=False,
    )
    floor.visual.face_colors = [120, 90, 60, 255]
    parts = [floor]
    wall = [200, 200, 180, 255]
    parts.append(_box((ROOM_W, 0.1, 2.5), (ROOM_W / 2, 0.05, 1.25), wall))
    parts.append(_box((ROOM_W, 0.1, 2.5), (ROOM_W / 2, ROOM_H - 0.05, 1.25), wall))
    parts.append(_box((0.1, ROOM_H, 2.5), (0.05, ROOM_H / 2, 1.25), wall))
    parts.append(_box((0.1, ROOM_H, 2.5), (ROOM_W - 0.05, ROOM_H / 2, 1.25), wall))
    tx0, ty0, tx1, ty1 = TABLE
    parts.append(
        _box(
            (tx1 - tx0, ty1 - ty0, 0.75),
            ((tx0 + tx1) / 2, (ty0 + ty1) / 2, 0.375),
            [160, 40, 40, 255],
        )
    )
    parts.append(_box((1.0, 0.3, 0.3), (1.0, 2.5, 2.2), [40, 40, 160, 255]))  # high shelf
    return trimesh.util.concatenate(parts)


def to_y_up(mesh: trimesh.Trimesh) -> trimesh.Trimesh:
    """The glTF convention: the file's +y is up, (x, y, z)_zup -> (x, z, -y)."""
    m = mesh.copy()
    m.apply_transform(trimesh.transformations.rotation_matrix(-math.pi / 2, (1, 0, 0)))
    return m


@pytest.fixture(scope="module")
def files(tmp_path_factory):
    d = tmp_path_factory.mktemp("meshes")
    room = room_mesh()
    room.export(d / "room.obj")
    room.export(d / "room.ply")
    trimesh.Scene([to_y_up(room)]).export(d / "room.glb")
    (d / "sub").mkdir()
    (d / "sub" / "scene.urdf").write_text(
        """<?xml version="1.0"?>
<robot name="house">
  <material name="red"><color rgba="1 0 0 1"/></material>
  <link name="base">
    <visual>
      <origin xyz="1 2 0" rpy="0 0 0"/>
      <geometry><mesh filename="../room.obj" scale="1 1 1"/></geometry>
    </visual>
  </link>
  <link name="crate">
    <visual>
      <origin xyz="0 0 0.2"/>
      <geometry><box size="0.4 0.4 0.4"/></geometry>
      <material name="red"/>
    </visual>
  </link>
  <link name="bar">
    <visual>
      <origin xyz="0 0 0.2" rpy="0 0 1.5707963"/>
      <geometry><box size="1.0 0.2 0.4"/></geometry>
    </visual>
  </link>
  <joint name="fix2" type="fixed">
    <parent link="crate"/><child link="bar"/>
    <origin xyz="1.5 0.5 0"/>
  </joint>
  <joint name="fix" type="fixed">
    <parent link="base"/><child link="crate"/>
    <origin xyz="2.5 3.0 0" rpy="0 0 0"/>
  </joint>
</robot>
"""
    )
    return d


def cell_of(x: float, y: float, x0: float = 0.0, y0: float = 0.0) -> tuple[int, int]:
    return int((y - y0) / RES), int((x - x0) / RES)


def check_room_grids(floor: np.ndarray, obstacle: np.ndarray, x0: float = 0.0, y0: float = 0.0):
    """Walls and table are obstacles, free floor is floor and not obstacle, shelf is ignored."""
    assert floor.shape == (int(math.ceil(ROOM_H / RES)), int(math.ceil(ROOM_W / RES)))
    for x, y in [(0.05, 1.5), (3.95, 1.5), (2.0, 0.05), (2.0, 2.95), (2.55, 1.55), (2.1, 1.3)]:
        assert obstacle[cell_of(x, y)], (x, y)
    for x, y in [(0.5, 0.5), (1.0, 1.5), (3.5, 2.5), (1.0, 2.5), (1.7, 1.55), (3.4, 1.55)]:
        assert floor[cell_of(x, y)] and not obstacle[cell_of(x, y)], (x, y)
    # the table covers its footprint and nothing more than one cell around it
    iy, ix = np.nonzero(obstacle[3:-3, 3:-3])
    xs, ys = (ix + 3 + 0.5) * RES, (iy + 3 + 0.5) * RES
    tx0, ty0, tx1, ty1 = TABLE
    assert xs.min() >= tx0 - RES and xs.max() <= tx1 + RES
    assert ys.min() >= ty0 - RES and ys.max() <= ty1 + RES
    assert floor.mean() > 0.95


# --------------------------------------------------------------------------- loading


def test_load_obj(files):
    m = load_mesh(files / "room.obj")
    assert isinstance(m, MeshData)
    assert m.vertices.dtype == np.float64 and m.vertices.shape[1] == 3
    assert m.faces.dtype == np.int64 and m.faces.shape[1] == 3
    assert m.faces.max() < len(m.vertices)
    lo, hi = m.bounds
    np.testing.assert_allclose(lo, [0, 0, 0], atol=1e-6)
    np.testing.assert_allclose(hi, [ROOM_W, ROOM_H, 2.5], atol=1e-6)
    colors = m.face_rgba()
    assert colors.shape == (len(m.faces), 4)
    assert colors.min() >= 0.0 and colors.max() <= 1.0
    assert len(np.unique(colors.round(2), axis=0)) >= 3
    with pytest.raises(ValueError):
        m.vertices[0, 0] = 5.0  # cached arrays are read-only


@pytest.mark.parametrize("name", ["room.obj", "room.ply", "room.glb"])
def test_navigability_grids(files, name):
    m = load_mesh(files / name)
    np.testing.assert_allclose(m.bounds[1], [ROOM_W, ROOM_H, 2.5], atol=1e-5)
    floor, obstacle = mesh_navigability(m, (0.0, 0.0, ROOM_W, ROOM_H), RES, agent_height=1.5)
    assert floor.dtype == bool and obstacle.dtype == bool
    check_room_grids(floor, obstacle)


def test_glb_axis_convention(files):
    up = load_mesh(files / "room.glb", z_up=True)  # wrongly told it is Z-up
    assert np.ptp(up.vertices[:, 2]) == pytest.approx(ROOM_H, abs=1e-5)
    assert scene_from_mesh(files / "room.glb").mesh_z_up is False
    assert scene_from_mesh(files / "room.obj").mesh_z_up is True
    sideways = load_mesh(files / "room.obj", z_up=False)
    assert np.ptp(sideways.vertices[:, 2]) == pytest.approx(ROOM_H, abs=1e-5)


def test_obstacle_band(files):
    m = load_mesh(files / "room.obj")
    box = (0.0, 0.0, ROOM_W, ROOM_H)
    _, low = mesh_navigability(m, box, RES, agent_height=0.5)
    _, high = mesh_navigability(m, box, RES, agent_height=2.3)
    shelf = cell_of(1.0, 2.5)
    assert not low[shelf] and high[shelf]  # the shelf at 2.05-2.35 m only blocks tall agents
    # a short agent: the table top (0.75 m) is above it, only the table's sides block it
    assert low[cell_of(2.06, 1.55)] and low[cell_of(3.04, 1.55)]
    assert not low[cell_of(2.55, 1.55)]
    _, none = mesh_navigability(m, box, RES, agent_height=1.5, max_step=0.8)
    assert not none[cell_of(2.55, 1.55)]  # a table below max_step is not an obstacle


def test_urdf(files):
    m = load_mesh(files / "sub" / "scene.urdf")
    lo, hi = m.bounds
    np.testing.assert_allclose(lo[:2], [1.0, 2.0], atol=1e-6)
    np.testing.assert_allclose(hi, [1.0 + ROOM_W, 2.0 + ROOM_H, 2.5], atol=1e-6)
    floor, obstacle = mesh_navigability(m, (1.0, 2.0, 1.0 + ROOM_W, 2.0 + ROOM_H), RES, 1.5)
    crate = cell_of(2.5, 3.0, 1.0, 2.0)  # the joint origin; the room is the base visual
    assert obstacle[crate] and floor[cell_of(2.0, 4.5, 1.0, 2.0)]
    # the bar hangs off the crate (1.5, 0.5) further on, turned 90 degrees: along y
    assert obstacle[cell_of(4.0, 3.85, 1.0, 2.0)] and obstacle[cell_of(4.0, 3.15, 1.0, 2.0)]
    assert not obstacle[cell_of(4.35, 3.5, 1.0, 2.0)]
    red = np.all(np.isclose(m.face_rgba(), [1, 0, 0, 1]), axis=1)
    assert red.sum() == 12  # the crate's box primitive takes the named material


def test_scale_and_floor_shift(tmp_path):
    room = room_mesh()
    room.apply_translation((0, 0, 0.7))
    junk = trimesh.Trimesh([[0, 0, -3], [0.1, 0, -3], [0, 0.1, -3]], [[0, 1, 2]], process=False)
    trimesh.util.concatenate([room, junk]).export(tmp_path / "lifted.obj")
    m = load_mesh(tmp_path / "lifted.obj", scale=2.0)
    assert m.floor_offset == pytest.approx(1.4, abs=1e-6)
    assert m.bounds[1][2] == pytest.approx(5.0, abs=1e-6)
    assert m.bounds[0][2] == pytest.approx(-7.4, abs=1e-6)  # stray geometry below is kept
    np.testing.assert_allclose(m.bounds[1][:2], [2 * ROOM_W, 2 * ROOM_H], atol=1e-6)


def test_scene_from_mesh(files):
    spec = scene_from_mesh(files / "room.glb", scene_id="my_room")
    assert spec.scene_id == "my_room"
    assert spec.mesh_path == str((files / "room.glb").resolve())
    xmin, ymin, xmax, ymax = spec.bounds
    assert xmin < 0 < ROOM_W < xmax and ymin < 0 < ROOM_H < ymax
    assert spec.wall_height == pytest.approx(2.5)
    assert spec.metadata["num_faces"] > 0
    assert scene_from_mesh(files / "room.obj").scene_id == "room"
    mesh = load_mesh(spec.mesh_path, spec.mesh_scale, spec.mesh_z_up)
    floor, obstacle = mesh_navigability(mesh, spec.bounds, RES, 1.5)
    assert floor.shape == (int(math.ceil((ymax - ymin) / RES)), int(math.ceil((xmax - xmin) / RES)))
    assert (floor & ~obstacle).sum() * RES * RES > 0.6 * ROOM_W * ROOM_H


def test_floor_sampling_covers_cells():
    """A single large floor triangle marks exactly the cells whose centres it covers."""
    v = np.array([[0.03, 0.07, 0.0], [5.91, 0.4, 0.0], [1.2, 4.77, 0.0], [0, 0, 2.0]])
    f = np.array([[0, 1, 2]], dtype=np.int64)
    m = MeshData(vertices=v, faces=f)
    floor, obstacle = mesh_navigability(m, (0.0, 0.0, 6.0, 5.0), RES, 1.5)
    gx, gy = np.meshgrid((np.arange(60) + 0.5) * RES, (np.arange(50) + 0.5) * RES)

    def side(a, b):
        return (b[0] - a[0]) * (gy - a[1]) - (b[1] - a[1]) * (gx - a[0])

    inside = (side(v[0], v[1]) >= 0) & (side(v[1], v[2]) >= 0) & (side(v[2], v[0]) >= 0)
    assert not obstacle.any()
    assert (inside & ~floor).sum() == 0  # every covered cell centre is floor
    assert (floor & ~inside).sum() <= 0.15 * inside.sum()  # edge cells only


def test_many_faces_vectorized():
    n = 150  # 45,000 tiny floor triangles plus a finely tessellated pillar
    xs = np.linspace(0, 3, n + 1)
    gx, gy = np.meshgrid(xs, xs)
    v = np.stack([gx.ravel(), gy.ravel(), np.zeros(gx.size)], axis=1)
    i = (np.arange(n)[:, None] * (n + 1) + np.arange(n)[None, :]).ravel()
    f = np.concatenate([np.stack([i, i + 1, i + n + 2], 1), np.stack([i, i + n + 2, i + n + 1], 1)])
    # a closed cylinder below the agent's height: its cap covers its inside
    pillar = trimesh.creation.cylinder(radius=0.3, height=1.2, sections=64)
    pillar.apply_translation((1.5, 1.5, 0.6))
    pillar = pillar.subdivide().subdivide()
    verts = np.concatenate([v, pillar.vertices])
    faces = np.concatenate([f, pillar.faces + len(v)])
    m = MeshData(vertices=verts, faces=faces.astype(np.int64))
    floor, obstacle = mesh_navigability(m, (0.0, 0.0, 3.0, 3.0), 0.05, 1.5)
    assert floor.all()
    gx2, gy2 = np.meshgrid((np.arange(60) + 0.5) * 0.05, (np.arange(60) + 0.5) * 0.05)
    iy, ix = np.nonzero(obstacle)
    r = np.hypot((ix + 0.5) * 0.05 - 1.5, (iy + 0.5) * 0.05 - 1.5)
    assert r.max() <= 0.3 + 0.05 * math.sqrt(0.5) + 1e-9
    disk = np.hypot(gx2 - 1.5, gy2 - 1.5) <= 0.3 - 0.05 * math.sqrt(0.5)
    assert obstacle[disk].all()


# --------------------------------------------------------------------------- errors


def test_missing_file(tmp_path):
    with pytest.raises(FileNotFoundError, match="nothere.obj"):
        load_mesh(tmp_path / "nothere.obj")
    with pytest.raises(FileNotFoundError, match="nothere.glb"):
        scene_from_mesh(tmp_path / "nothere.glb")


def test_bad_files(tmp_path):
    (tmp_path / "notes.txt").write_text("hello")
    with pytest.raises(ValueError, match=r"unsupported mesh file extension '\.txt'"):
        load_mesh(tmp_path / "notes.txt")
    (tmp_path / "garbage.glb").write_bytes(b"\x00\x01 definitely not a gltf file")
    with pytest.raises(ValueError, match="garbage.glb"):
        load_mesh(tmp_path / "garbage.glb")
    (tmp_path / "empty.obj").write_text("# nothing\nv 0 0 0\nv 1 0 0\n")
    with pytest.raises(ValueError, match="no faces"):
        load_mesh(tmp_path / "empty.obj")
    (tmp_path / "wall.obj").write_text("v 0 0 0\nv 1 0 0\nv 0 0 1\nf 1 2 3\n")
    with pytest.raises(ValueError, match="no floor found"):
        load_mesh(tmp_path / "wall.obj")
    (tmp_path / "bad.urdf").write_text("<robot><link name='a'>")
    with pytest.raises(ValueError, match="bad.urdf"):
        load_mesh(tmp_path / "bad.urdf")
    (tmp_path / "ref.urdf").write_text(
        "<robot name='r'><link name='a'><visual><geometry><mesh filename='gone.obj'/>"
        "</geometry></visual></link></robot>"
    )
    with pytest.raises(FileNotFoundError, match="gone.obj"):
        load_mesh(tmp_path / "ref.urdf")
    (tmp_path / "cap.urdf").write_text(
        "<robot name='r'><link name='a'><visual><geometry><capsule radius='1' length='1'/>"
        "</geometry></visual></link></robot>"
    )
    with pytest.raises(ValueError, match="capsule"):
        load_mesh(tmp_path / "cap.urdf")
    with pytest.raises(ValueError, match="not a file"):
        load_mesh(tmp_path)


def test_bad_arguments(files):
    with pytest.raises(ValueError, match="scale"):
        load_mesh(files / "room.obj", scale=-1.0)
    with pytest.raises(TypeError, match="scale"):
        load_mesh(files / "room.obj", scale="big")
    with pytest.raises(TypeError, match="z_up"):
        load_mesh(files / "room.obj", z_up="yes")
    m = load_mesh(files / "room.obj")
    with pytest.raises(ValueError, match="bounds"):
        mesh_navigability(m, (1.0, 0.0, 0.0, 1.0), RES, 1.5)
    with pytest.raises(ValueError, match="resolution"):
        mesh_navigability(m, (0.0, 0.0, 1.0, 1.0), 0.0, 1.5)
    with pytest.raises(ValueError, match="agent_height"):
        mesh_navigability(m, (0.0, 0.0, 1.0, 1.0), RES, 0.05)
    with pytest.raises(ValueError, match="no floor found"):
        mesh_navigability(m, (10.0, 10.0, 12.0, 12.0), RES, 1.5)
    with pytest.raises(ValueError, match="shape"):
        MeshData(vertices=np.zeros((3, 2)), faces=np.zeros((1, 3), dtype=np.int64))


# --------------------------------------------------------------------------- meshes as they come


def test_a_y_up_obj_read_z_up_is_pointed_out():
    pybullet_data = pytest.importorskip("pybullet_data")
    import os

    path = os.path.join(pybullet_data.getDataPath(), "samurai_monastry.obj")  # Y-up, metres
    with pytest.warns(UserWarning, match=r"read Z-up .* looks Y-up: .* reach 116 m above its floor; .*z_up=False"):
        spec = scene_from_mesh(path)
    assert spec.wall_height == pytest.approx(116.1, abs=0.1)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        right = scene_from_mesh(path, z_up=False)
    assert right.wall_height == pytest.approx(28.6, abs=0.1)
    assert not [w for w in caught if "looks" in str(w.message)]  # told the axis: no axis warning
    sizes = [str(w.message) for w in caught if "unusual for an indoor scene" in str(w.message)]
    assert sizes and "124.5 m x 121.0 m" in sizes[0] and "scale=" in sizes[0]  # 125 m wide says so


def test_units_sanity(tmp_path):
    room_mesh().export(tmp_path / "room_cm.obj")
    with pytest.warns(UserWarning, match=r"400\.0 m x 300\.0 m .* at scale 100.*0\.01 for centimetres"):
        load_mesh(tmp_path / "room_cm.obj", scale=100.0)
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # a 4 m room in metres is fine
        load_mesh(tmp_path / "room_cm.obj")


def test_degenerate_meshes_are_refused(tmp_path):
    flat = trimesh.Trimesh(vertices=[[0, 0, 0], [1, 0, 0], [2, 0, 0], [3, 0, 0]], faces=[[0, 1, 2], [1, 2, 3]],
                           process=False)
    flat.export(tmp_path / "line.obj")
    with pytest.raises(ValueError, match=r"line\.obj is degenerate: all its 2 faces have zero area"):
        load_mesh(tmp_path / "line.obj")
    (tmp_path / "broken.obj").write_text("v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 9\n")
    with pytest.raises(ValueError, match=r"broken\.obj"):
        load_mesh(tmp_path / "broken.obj")
