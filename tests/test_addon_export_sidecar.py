"""The add-on's model export (addon/ops_export.py) writes the engine's origin side-car
(engine/io/sidecar.py): for every format and coordinate mode, the file's vertices put through its
side-car's rule give the float64 world coordinates of the mesh."""
from __future__ import annotations

import numpy as np
import pytest

pytestmark = pytest.mark.bpy

bpy = pytest.importorskip("bpy")
trimesh = pytest.importorskip("trimesh")

ORIGIN = np.array([468000.0, 5552000.0, 200.0])
LOCAL = np.array([[0.0, 0, 0], [2.5, 0, 0], [2.5, 1.25, 0.5], [0, 1.25, 0.5]])
LOCATION = np.array([10.125, -3.5, 1.0])  # object location in the scene (Blender coordinates)


@pytest.fixture
def quad(blender):
    from addon.ops_inspect import mesh_from_arrays
    from addon.scene_origin import set_origin
    set_origin(bpy.context.scene, ORIGIN)
    me = mesh_from_arrays("wall piece", LOCAL, faces=[[0, 1, 2], [0, 2, 3]])
    ob = bpy.data.objects.new("wall piece", me)
    ob.location = LOCATION
    bpy.context.scene.collection.objects.link(ob)
    bpy.context.view_layer.update()
    for o in bpy.context.scene.objects:
        o.select_set(o is ob)
    bpy.context.view_layer.objects.active = ob
    return ob


def _vertices(path):
    m = trimesh.load(path, force="mesh", process=False)
    return np.asarray(m.vertices, float)


@pytest.mark.parametrize("fmt, coords, name, tol", [
    ('OBJ', 'WORLD', "w.obj", 1e-6), ('PLY', 'WORLD', "w.ply", 1e-4), ('OBJ', 'SCENE', "s.obj", 1e-6),
    ('PLY', 'SCENE', "s.ply", 1e-6), ('GLTF', 'SCENE', "s.glb", 1e-6)])
def test_export_sidecar_rule_gives_world_coordinates(quad, tmp_path, fmt, coords, name, tol):
    from engine.io.sidecar import Axes, read_origin_sidecar
    path = tmp_path / name
    assert bpy.ops.pglab.export_model(filepath=str(path), format=fmt, coordinates=coords,
                                      write_report=False) == {'FINISHED'}
    sc = read_origin_sidecar(path)
    assert sc.file == name and name in sc.files and sc.units == "m"
    assert sc.extra["format"] == fmt and sc.extra["coordinates"] == coords
    assert sc.extra["objects"] == ["wall piece"] and sc.extra["faces"] == 2
    assert sc.extra["scene_origin"] == ORIGIN.tolist()
    assert sc.world_coordinates == (coords == 'WORLD')
    assert sc.origin.tolist() == ([0.0, 0.0, 0.0] if coords == 'WORLD' else ORIGIN.tolist())
    assert sc.axes == (Axes.GLTF_Y_UP if fmt == 'GLTF' else Axes.WORLD)
    world = LOCAL + LOCATION + ORIGIN
    got = sc.world_from_file(_vertices(path))
    assert np.abs(np.sort(got, axis=0) - np.sort(world, axis=0)).max() < tol
    if fmt == 'OBJ':
        assert {"s.mtl", "w.mtl"} & set(sc.files)
