"""PLY reader/writer: round trips (ascii, binary LE/BE), pycolmap compatibility, malformed files."""
import os

import numpy as np
import pytest

from engine.errors import InputError
from engine.io.ply import read_mesh_ply, read_ply, write_mesh_ply, write_ply
from engine.pointcloud import PointCloud


def _cloud(n=500, seed=0, offset=(512345.678, 5432109.876, 312.5)):
    rng = np.random.default_rng(seed)
    nrm = rng.normal(size=(n, 3))
    nrm /= np.linalg.norm(nrm, axis=1, keepdims=True)
    return PointCloud(rng.normal(size=(n, 3)) * 50 + np.asarray(offset), rng.integers(0, 256, (n, 3)), nrm,
                      rng.integers(2, 9, n), rng.uniform(0.001, 0.05, n))


@pytest.mark.parametrize("binary", [True, False])
def test_cloud_round_trip_keeps_survey_coordinates(tmp_path, binary):
    c = _cloud()
    p = tmp_path / "c.ply"
    write_ply(p, c, binary=binary)
    d = read_ply(p)
    assert len(d) == len(c)
    # double coordinates: survey coordinates (7 digits before the point) kept to < 1e-8 m
    assert np.abs(d.xyz - c.xyz).max() < 1e-8
    assert np.array_equal(d.rgb, c.rgb)
    assert np.abs(d.normals - c.normals).max() < 1e-6       # float normals
    assert np.array_equal(d.n_views, c.n_views)
    assert np.abs(d.sigma - c.sigma).max() < 1e-8
    assert d.xyz.dtype == np.float64


def test_optional_attributes_absent(tmp_path):
    c = PointCloud(np.arange(30, dtype=float).reshape(10, 3))
    write_ply(tmp_path / "x.ply", c)
    d = read_ply(tmp_path / "x.ply")
    assert d.rgb is None and d.normals is None and d.n_views is None and d.sigma is None
    assert np.array_equal(d.xyz, c.xyz)


def test_big_endian_and_float_colours(tmp_path):
    rng = np.random.default_rng(1)
    xyz = rng.normal(size=(20, 3)).astype(">f4")
    col = rng.uniform(0, 1, (20, 3)).astype(">f4")
    dt = np.dtype([("x", ">f4"), ("y", ">f4"), ("z", ">f4"), ("red", ">f4"), ("green", ">f4"), ("blue", ">f4")])
    arr = np.empty(20, dt)
    for k, n in enumerate("xyz"):
        arr[n] = xyz[:, k]
    for k, n in enumerate(("red", "green", "blue")):
        arr[n] = col[:, k]
    head = ("ply\nformat binary_big_endian 1.0\ncomment test\nelement vertex 20\n" +
            "".join(f"property float {n}\n" for n in ("x", "y", "z", "red", "green", "blue")) + "end_header\n")
    (tmp_path / "be.ply").write_bytes(head.encode() + arr.tobytes())
    d = read_ply(tmp_path / "be.ply")
    assert np.allclose(d.xyz, xyz.astype(float))
    assert np.array_equal(d.rgb, np.round(col.astype(float) * 255).astype(np.uint8))


@pytest.mark.parametrize("binary", [True, False])
def test_mesh_round_trip(tmp_path, binary):
    rng = np.random.default_rng(2)
    V = rng.normal(size=(40, 3)) + 1000.0
    F = rng.integers(0, 40, (70, 3))
    C = rng.integers(0, 256, (40, 3)).astype(np.uint8)
    write_mesh_ply(tmp_path / "m.ply", V, F, colors=C, binary=binary)
    m = read_mesh_ply(tmp_path / "m.ply")
    assert np.abs(m.vertices - V).max() < 1e-9
    assert np.array_equal(m.faces, F)
    assert np.array_equal(m.colors, C)
    # trimesh reads what we write
    import trimesh
    t = trimesh.load(tmp_path / "m.ply", process=False)
    assert len(t.vertices) == 40 and len(t.faces) == 70


def test_ascii_polygons_are_fan_triangulated(tmp_path):
    txt = ("ply\nformat ascii 1.0\nelement vertex 5\nproperty float x\nproperty float y\nproperty float z\n"
           "element face 2\nproperty list uchar int vertex_indices\nend_header\n"
           "0 0 0\n1 0 0\n1 1 0\n0 1 0\n2 2 0\n4 0 1 2 3\n3 1 4 2\n")
    (tmp_path / "q.ply").write_text(txt)
    m = read_mesh_ply(tmp_path / "q.ply")
    assert m.faces.tolist() == [[0, 1, 2], [0, 2, 3], [1, 4, 2]]


@pytest.mark.pycolmap
def test_pycolmap_compatibility(tmp_path):
    pycolmap = pytest.importorskip("pycolmap")
    c = _cloud(200, offset=(10.0, 20.0, 5.0))
    write_ply(tmp_path / "ours.ply", c)
    rec = pycolmap.Reconstruction()
    rec.import_PLY(str(tmp_path / "ours.ply"))       # COLMAP accepts only float/double/uchar properties
    assert rec.num_points3D() == 200
    got = np.array(sorted(tuple(p.xyz) for p in rec.points3D.values()))
    assert np.abs(got - np.array(sorted(map(tuple, c.xyz)))).max() < 1e-4
    rec.export_PLY(str(tmp_path / "colmap.ply"))     # float x y z, uchar colours (+ normals)
    d = read_ply(tmp_path / "colmap.ply")
    assert len(d) == 200
    back = np.array(sorted(map(tuple, d.xyz)))
    assert np.abs(back - got).max() < 1e-4
    assert sorted(map(tuple, d.rgb)) == sorted(map(tuple, c.rgb))


def _expect(tmp_path, content: bytes, match):
    p = tmp_path / "bad.ply"
    p.write_bytes(content)
    with pytest.raises(InputError, match=match) as ei:
        read_ply(p)
    assert str(p) in str(ei.value)
    return ei.value


def test_malformed_files(tmp_path):
    head = b"ply\nformat ascii 1.0\nelement vertex 2\nproperty float x\nproperty float y\nproperty float z\nend_header\n"
    e = _expect(tmp_path, b"plx\n", "first line")
    assert e.line == 1
    e = _expect(tmp_path, b"ply\nformat binary_middle_endian 1.0\nend_header\n", "unsupported format")
    assert e.line == 2 and e.field == "format"
    _expect(tmp_path, b"ply\nformat ascii 1.0\nelement vertex 1\nproperty float x\n", "before 'end_header'")
    e = _expect(tmp_path, b"ply\nformat ascii 1.0\nelement vertex 1\nproperty float128 x\nend_header\n", "unknown PLY type")
    assert e.line == 4 and e.field == "x"
    e = _expect(tmp_path, head + b"1 2 3\n4 five 6\n", "not a number")
    assert e.line == 9 and e.field == "y"
    e = _expect(tmp_path, head + b"1 2 3\n4 5\n", "expected 3 values")
    assert e.line == 9
    _expect(tmp_path, head + b"1 2 3\n", "file ends after 1 of 2")
    _expect(tmp_path, b"ply\nformat ascii 1.0\nelement vertex 1\nproperty float x\nproperty float y\nend_header\n1 2\n",
            "missing coordinate")
    binhead = head.replace(b"ascii", b"binary_little_endian")
    e = _expect(tmp_path, binhead + np.zeros(4, "<f4").tobytes(), "truncated")
    assert e.field == "vertex"
    with pytest.raises(InputError, match="file not found"):
        read_ply(tmp_path / "missing.ply")


def test_face_index_out_of_range(tmp_path):
    p = tmp_path / "f.ply"
    write_mesh_ply(p, np.zeros((3, 3)), [[0, 1, 2]])
    raw = p.read_bytes().replace(b"element vertex 3", b"element vertex 2")
    # drop one vertex record (3 doubles) so that index 2 is out of range
    head, body = raw.split(b"end_header\n")
    p.write_bytes(head + b"end_header\n" + body[24:])
    with pytest.raises(InputError, match="out of range") as ei:
        read_mesh_ply(p)
    assert "face[0]" in ei.value.field


def test_write_is_atomic(tmp_path):
    p = tmp_path / "keep.ply"
    write_ply(p, _cloud(10))
    before = p.read_bytes()
    with pytest.raises(Exception):
        write_mesh_ply(p, np.zeros((3, 3)), [[0, 1, 5]])
    assert p.read_bytes() == before
    assert not [f for f in os.listdir(tmp_path) if f.endswith(".tmp")]


def test_glb_shifts_survey_coordinates_without_an_origin(tmp_path):
    """float32 glTF positions: survey-sized coordinates get an automatic origin (side-car)."""
    import json

    import trimesh

    from engine.io.mesh_export import export_glb

    V = np.array([[0.0, 0, 0], [1, 0, 0], [0, 1, 0], [1, 1, 0.2]]) * 0.1234 + [468215.0123, 5552350.0456, 246.789]
    F = np.array([[0, 1, 2], [1, 3, 2]])
    m = trimesh.Trimesh(V, F, process=False, visual=trimesh.visual.TextureVisuals(uv=np.array([[0, 0], [1, 0], [0, 1], [1, 1.0]])))
    tex = np.full((8, 8, 3), 200, np.uint8)
    files = export_glb(tmp_path / "m.glb", m, tex)
    side = [f for f in files if f.endswith(".json")]
    assert side, files
    o = np.array(json.load(open(side[0]))["origin"])
    back = trimesh.load(tmp_path / "m.glb", force="mesh", process=False)
    got = np.asarray(back.vertices) + o
    assert np.abs(np.sort(got, axis=0) - np.sort(V, axis=0)).max() < 1e-4  # float32 near the origin: ≪ 0.1 mm


def test_fixed_length_float_lists_stay_float(tmp_path):
    """`property list uchar float texcoord` (the usual per-face UVs) keeps its fractions."""
    path = tmp_path / "uv.ply"
    head = ("ply\nformat binary_little_endian 1.0\nelement vertex 3\nproperty float x\nproperty float y\n"
            "property float z\nelement face 1\nproperty list uchar int vertex_indices\n"
            "property list uchar float texcoord\nend_header\n")
    body = np.array([0, 0, 0, 1, 0, 0, 0, 1, 0], "<f4").tobytes()
    body += np.array([3], "u1").tobytes() + np.array([0, 1, 2], "<i4").tobytes()
    body += np.array([6], "u1").tobytes() + np.array([0.25, 0.5, 0.75, 0.125, 0.0, 1.0], "<f4").tobytes()
    path.write_bytes(head.encode() + body)
    from engine.io.ply import read_ply_elements

    tc = read_ply_elements(path)["face"]["texcoord"]
    assert tc is not None
    assert np.allclose(np.asarray(tc, float).reshape(-1), [0.25, 0.5, 0.75, 0.125, 0.0, 1.0])
