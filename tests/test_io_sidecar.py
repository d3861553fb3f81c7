"""The origin side-car (engine/io/sidecar.py) and the exporters writing it (engine/io/mesh_export.py).

Every model file gets its own ``<file>.json`` stating exactly the origin of *that* file:
``world = A · file + origin``.  The regression: ``pglab texture --origin none`` used to write one
``model.origin.json`` with the glTF's automatic shift beside an OBJ and a PLY holding world
coordinates, so a reader following the documented rule was off by the whole origin.
"""
from __future__ import annotations

import json

import numpy as np
import pytest

from engine.errors import InputError
from engine.io.sidecar import (SCHEMA, VERSION, Axes, OriginSidecar, origin_sidecar_files, read_origin_sidecar,
                               sidecar_path, write_origin_sidecar)

#: survey-sized coordinates (UTM 32N), far beyond the float32 limit of the glTF export
SURVEY = np.array([468215.0123, 5552350.0456, 246.789])


def test_round_trip_keeps_every_field(tmp_path):
    o = np.array([468000.0, 5552000.0, 200.125])
    model = tmp_path / "model.obj"
    sc = write_origin_sidecar(model, o, files=[tmp_path / "model.png", "model.mtl"],
                              extra={"objects": ["Mesh A"], "faces": 12, "coordinates": "SCENE"})
    assert sidecar_path(model) == str(model) + ".json"
    d = json.loads((tmp_path / "model.obj.json").read_text())
    assert d["schema"] == SCHEMA and d["version"] == VERSION == 1
    assert d["file"] == "model.obj" and d["files"] == ["model.mtl", "model.obj", "model.png"]
    assert d["origin"] == [468000.0, 5552000.0, 200.125] and d["world_coordinates"] is False
    assert d["axes"] == "world" and d["units"] == "m" and d["world_from_file"] == "(X, Y, Z) = (x, y, z) + origin"
    assert d["objects"] == ["Mesh A"] and d["faces"] == 12 and d["coordinates"] == "SCENE"
    back = read_origin_sidecar(model)  # the model file or the side-car itself
    assert back == read_origin_sidecar(tmp_path / "model.obj.json")
    assert back.file == sc.file and back.files == sc.files and back.axes == Axes.WORLD
    assert np.array_equal(back.origin, o) and back.extra == {"objects": ["Mesh A"], "faces": 12,
                                                             "coordinates": "SCENE"}
    assert back.to_dict() == d


def test_world_coordinates_and_the_rule():
    world = OriginSidecar.from_dict(json.loads(next(iter(origin_sidecar_files("a/m.ply", None).values()))))
    assert world.world_coordinates and world.origin.tolist() == [0.0, 0.0, 0.0] and world.files == ["m.ply"]
    P = np.array([[1.5, -2.0, 3.25]])
    assert world.world_from_file(P).tolist() == P.tolist()
    shifted = OriginSidecar("m.obj", np.array([100.0, 200.0, 10.0]))
    assert shifted.world_from_file(P).tolist() == [[101.5, 198.0, 13.25]]
    # glTF Y-up: file (x, y, z) = (X', Z', −Y') with X' = world − origin → (X, Y, Z) = (x, −z, y) + origin
    gltf = OriginSidecar("m.glb", np.array([100.0, 200.0, 10.0]), axes=Axes.GLTF_Y_UP)
    assert gltf.world_from_file(P).tolist() == [[101.5, 196.75, 8.0]]
    X = np.array([[468001.25, 5552003.5, 201.0]])
    assert np.array_equal(gltf.world_from_file(gltf.file_from_world(X)), X)
    assert gltf.file_from_world([[100.0, 200.0, 11.0]]).tolist() == [[0.0, 1.0, 0.0]]  # world up = glTF +y
    assert not OriginSidecar("m.glb", np.zeros(3), axes=Axes.GLTF_Y_UP).world_coordinates


@pytest.mark.parametrize("edit, field", [
    (lambda d: d.pop("schema"), "schema"),
    (lambda d: d.update(version=2), "version"),
    (lambda d: d.update(version=True), "version"),
    (lambda d: d.pop("origin"), "origin"),
    (lambda d: d.update(origin=[1, 2]), "origin"),
    (lambda d: d.update(origin=[1, "a", 3]), "origin"),
    (lambda d: d.update(origin=[1, float("nan"), 3]), "origin"),
    (lambda d: d.update(axes="x_up"), "axes"),
    (lambda d: d.update(file=""), "file"),
    (lambda d: d.update(files="model.obj"), "files"),
    (lambda d: d.update(world_coordinates=True), "world_coordinates"),
    (lambda d: d.update(units=3), "units"),
])
def test_malformed_sidecars_are_input_errors(tmp_path, edit, field):
    p = tmp_path / "m.obj"
    d = write_origin_sidecar(p, [1.0, 2.0, 3.0]).to_dict()
    edit(d)
    (tmp_path / "m.obj.json").write_text(json.dumps(d))
    with pytest.raises(InputError) as e:
        read_origin_sidecar(p)
    assert e.value.field == field and e.value.file == str(p) + ".json"


def test_unreadable_and_reserved(tmp_path):
    with pytest.raises(InputError, match="not found"):
        read_origin_sidecar(tmp_path / "none.obj")
    (tmp_path / "b.obj.json").write_text("{not json")
    with pytest.raises(InputError, match="not valid JSON"):
        read_origin_sidecar(tmp_path / "b.obj")
    with pytest.raises(InputError) as e:  # an extra field may not overwrite the schema
        write_origin_sidecar(tmp_path / "c.obj", None, extra={"origin": [0, 0, 0]})
    assert e.value.field == "origin" and not (tmp_path / "c.obj.json").exists()
    with pytest.raises(InputError):
        write_origin_sidecar(tmp_path / "c.obj", [1.0, np.inf, 0.0])


# ------------------------------------------------------------------------------ the exporters
def _mesh(offset):
    trimesh = pytest.importorskip("trimesh")
    V = np.array([[0.0, 0, 0], [1, 0, 0], [0, 1, 0], [1, 1, 0.2]]) * 0.1234 + offset
    uv = np.array([[0, 0], [1, 0], [0, 1], [1, 1.0]])
    return trimesh.Trimesh(V, np.array([[0, 1, 2], [1, 3, 2]]), process=False,
                           visual=trimesh.visual.TextureVisuals(uv=uv))


def _file_vertices(path):
    import trimesh
    m = trimesh.load(path, force="mesh", process=False, maintain_order=True)
    return np.asarray(m.vertices, float)


def _check_rule(path, world, tol):
    """The file's vertices + its side-car's rule give the world coordinates."""
    sc = read_origin_sidecar(path)
    got = sc.world_from_file(_file_vertices(path))
    assert np.abs(np.sort(got, axis=0) - np.sort(world, axis=0)).max() < tol, path
    return sc


def test_origin_none_each_file_states_its_own_shift(tmp_path):
    """``--origin none``: OBJ and PLY hold world coordinates, the float32 glTF is shifted anyway;
    each side-car says exactly that (the old shared ``model.origin.json`` held the glTF's shift)."""
    from engine.io.mesh_export import export_model
    from engine.workflows.surface import ExportOptions, OriginMode, export_stage

    m = _mesh(SURVEY)
    tex = np.full((8, 8, 3), 200, np.uint8)
    opt = ExportOptions(origin=OriginMode.NONE)
    files = {}
    for fmt in ("obj", "glb", "ply"):
        files.update(export_model(tmp_path, m, tex, formats=(fmt,), origin=opt.origin_for(fmt, m.vertices)))
    assert not (tmp_path / "model.origin.json").exists()
    assert str(tmp_path / "model.obj.json") in files["obj"] and str(tmp_path / "model.glb.json") in files["glb"]
    assert str(tmp_path / "model.ply.json") in files["ply"]
    V = np.asarray(m.vertices)
    for fmt in ("obj", "ply"):
        sc = _check_rule(tmp_path / f"model.{fmt}", V, 1e-6)
        assert sc.world_coordinates and sc.origin.tolist() == [0.0, 0.0, 0.0]
    g = _check_rule(tmp_path / "model.glb", V, 1e-4)  # float32 near the origin: ≪ 0.1 mm
    assert not g.world_coordinates and g.origin.tolist() == [468215.0, 5552350.0, 247.0]  # round, central
    assert read_origin_sidecar(tmp_path / "model.obj").files == ["model.mtl", "model.obj", "model.png"]
    # the same through the surface workflow's export stage (what `pglab texture` calls)
    from engine.workflows.surface import SurfaceOptions
    so = SurfaceOptions()
    so.export = opt
    out = export_stage(tmp_path / "wf", m, tex, so)
    assert sorted(out) == ["glb", "obj", "ply"]
    for fmt in ("obj", "glb", "ply"):
        assert read_origin_sidecar(tmp_path / "wf" / f"model.{fmt}") == read_origin_sidecar(tmp_path / f"model.{fmt}")


def test_origin_auto_and_float32(tmp_path):
    from engine.io.mesh_export import export_model
    from engine.workflows.surface import ExportOptions, OriginMode

    m = _mesh(SURVEY)
    tex = np.full((8, 8, 3), 90, np.uint8)
    export_model(tmp_path / "auto", m, tex, origin="auto")
    origins = {f: read_origin_sidecar(tmp_path / "auto" / f"model.{f}").origin.tolist() for f in ("obj", "glb", "ply")}
    # one round origin (to 1 m: the model is 12 cm wide) for every format
    assert origins == {f: [468215.0, 5552350.0, 247.0] for f in ("obj", "glb", "ply")}
    for f in ("obj", "glb", "ply"):
        _check_rule(tmp_path / "auto" / f"model.{f}", m.vertices, 1e-4 if f == "glb" else 1e-6)
    opt = ExportOptions(origin=OriginMode.FLOAT32)
    for f in ("obj", "glb"):
        export_model(tmp_path / "f32", m, tex, formats=(f,), origin=opt.origin_for(f, m.vertices))
    assert read_origin_sidecar(tmp_path / "f32" / "model.obj").world_coordinates
    assert read_origin_sidecar(tmp_path / "f32" / "model.glb").origin.tolist() == [468215.0, 5552350.0, 247.0]
    # small coordinates without an origin: the glTF is not shifted and says so
    small = _mesh(np.array([1.0, 2.0, 3.0]))
    export_model(tmp_path / "small", small, tex, formats=("glb",))
    assert read_origin_sidecar(tmp_path / "small" / "model.glb").world_coordinates
