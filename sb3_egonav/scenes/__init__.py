"""Scenes: pure-data descriptions of worlds (procedural houses or a user's mesh file).

Nothing here imports pybullet; :mod:`sb3_egonav.sim` builds worlds from these descriptions.
"""

from sb3_egonav.scenes.collection import MeshScenes, SceneSet, scene_set
from sb3_egonav.scenes.mesh import MeshData, load_mesh, mesh_navigability, scene_from_mesh
from sb3_egonav.scenes.procedural import generate_house
from sb3_egonav.scenes.spec import Box, SceneSpec
from sb3_egonav.scenes.splits import SPLITS, get_scene, scene_ids, split_scenes

__all__ = [
    "Box",
    "SceneSpec",
    "generate_house",
    "split_scenes",
    "scene_ids",
    "get_scene",
    "SPLITS",
    "MeshData",
    "load_mesh",
    "scene_from_mesh",
    "mesh_navigability",
    "MeshScenes",
    "SceneSet",
    "scene_set",
]
