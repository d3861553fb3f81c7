"""World-coordinate rewriting of OBJ and ASCII PLY text (engine/io/obj.py, engine.io.ply.offset_ply_ascii).

Exact expected text for hand-written files, then a seeded fuzz test: mutated files either come
back rewritten or raise InputError, never another exception.
"""
from __future__ import annotations

import numpy as np
import pytest

from engine.errors import InputError
from engine.io.obj import offset_obj_text, replace_obj_vertices
from engine.io.ply import offset_ply_ascii, read_ply_elements

ORIGIN = (468000.0, 5552000.0, 200.0)

OBJ = """# Blender 5.0.1
mtllib model.mtl
o Mesh A
v 1.000000 2.000000 3.000000
v -0.5 0.25 0.125 1.0
vt 0.5 0.5
vn 0 0 1
usemtl m
f 1/1/1 2/1/1 1/1/1
o Mesh_B
v\t0 0 0 0.2 0.3 0.4
f 3 3 3
"""

PLY = """ply
format ascii 1.0
comment Created in Blender version 5.0.1
element vertex 3
property float x
property float y
property float z
property float s
property uchar red
element face 1
property list uchar uint vertex_indices
end_header
1.0 2.0 3.0 0.5 255
-0.5 0.25 0.125 0.25 0

0 0 0 1 7
3 0 1 2
"""


def _is_v(line):
    return line.split()[:1] == ["v"]


def test_offset_obj_text_exact():
    out = offset_obj_text(OBJ, ORIGIN, "m.obj")
    v = [ln for ln in out.splitlines() if _is_v(ln)]
    assert v == ["v 468001.000000 5552002.000000 203.000000",
                 "v 467999.500000 5552000.250000 200.125000 1.0",
                 "v 468000.000000 5552000.000000 200.000000 0.2 0.3 0.4"]
    other = [ln for ln in OBJ.splitlines() if not _is_v(ln)]
    assert [ln for ln in out.splitlines() if not _is_v(ln)] == other  # vt, vn, f, o, … unchanged
    assert offset_obj_text("", ORIGIN) == ""


def test_replace_obj_vertices_exact():
    W = {"Mesh A": np.array([[468001.0000004, 5552002.0, 203.0], [1.0, 2.0, 3.0]]),
         "Mesh_B": np.array([[-1.0, -2.0, -3.0]])}
    out = replace_obj_vertices(OBJ, W, "m.obj")
    v = [ln for ln in out.splitlines() if _is_v(ln)]
    assert v == ["v 468001.000000 5552002.000000 203.000000", "v 1.000000 2.000000 3.000000 1.0",
                 "v -1.000000 -2.000000 -3.000000 0.2 0.3 0.4"]
    # the file does not match: None (the caller falls back to offset_obj_text)
    assert replace_obj_vertices(OBJ, {"Mesh A": W["Mesh A"]}) is None
    assert replace_obj_vertices(OBJ, {**W, "Mesh_B": np.zeros((2, 3))}) is None
    assert replace_obj_vertices("v 0 0 0\n" + OBJ, W) is None  # a vertex outside any object
    with pytest.raises(InputError) as e:
        replace_obj_vertices(OBJ, {**W, "Mesh_B": np.array([[np.nan, 0, 0]])})
    assert e.value.field == "Mesh_B"


def test_offset_ply_ascii_exact(tmp_path):
    out = offset_ply_ascii(PLY, ORIGIN, "m.ply")
    lines = out.splitlines()
    assert lines[4:7] == ["property double x", "property double y", "property double z"]
    assert lines[12:17] == ["468001.000000 5552002.000000 203.000000 0.5 255",
                            "467999.500000 5552000.250000 200.125000 0.25 0", "",
                            "468000.000000 5552000.000000 200.000000 1 7", "3 0 1 2"]
    p = tmp_path / "w.ply"
    p.write_text(out)
    el = read_ply_elements(p)
    assert el["vertex"]["x"].dtype == np.float64 and el["vertex"]["x"].tolist() == [468001.0, 467999.5, 468000.0]
    assert el["vertex"]["red"].tolist() == [255, 0, 7] and np.asarray(el["face"]["vertex_indices"]).tolist() == [[0, 1, 2]]


def test_offset_ply_ascii_vertex_after_another_element():
    text = ("ply\r\nformat ascii 1.0\r\nelement camera 1\r\nproperty float f\r\nelement vertex 1\r\n"
            "property double z\r\nproperty double y\r\nproperty double x\r\nend_header\r\n35\r\n1 2 3\r\n")
    out = offset_ply_ascii(text, (10.0, 20.0, 30.0))
    # columns z, y, x: z = 1 + 30, y = 2 + 20, x = 3 + 10
    assert out.splitlines()[-2:] == ["35", "31.000000 22.000000 13.000000"] and "\r" not in out


@pytest.mark.parametrize("text, line, field", [
    ("ply\nformat binary_little_endian 1.0\nelement vertex 0\nproperty float x\nend_header\n", 2, "format"),
    ("ply\nformat ascii 1.0\nelement face 0\nend_header\n", None, "vertex"),
    ("ply\nformat ascii 1.0\nelement vertex 1\nproperty float x\nproperty float y\nend_header\n1 2\n", 3, "z"),
    ("ply\nformat ascii 1.0\nelement vertex 2\nproperty float x\nproperty float y\nproperty float z\n"
     "end_header\n1 2 3\n", 9, "vertex"),
    ("ply\nformat ascii 1.0\nelement vertex 1\nproperty float x\nproperty float y\nproperty float z\n"
     "end_header\n1 2\n", 8, "vertex"),
    ("ply\nformat ascii 1.0\nelement vertex 1\nproperty float x\nproperty float y\nproperty float z\n"
     "end_header\n1 nan 3\n", 8, "y"),
    ("ply\nformat ascii 1.0\nelement vertex 1\nproperty float x\nproperty float y\nproperty float z\n"
     "end_header\n1 b 3\n", 8, "y"),
    ("ply\nformat ascii 1.0\nelement vertex 1\nproperty float x\n", 5, "header"),
    ("obj\n", 1, "magic"),
])
def test_malformed_ply_text(text, line, field):
    with pytest.raises(InputError) as e:
        offset_ply_ascii(text, ORIGIN, "bad.ply")
    assert (e.value.file, e.value.line, e.value.field) == ("bad.ply", line, field)


@pytest.mark.parametrize("text, line", [("v 1 2\n", 1), ("# c\nv 1 x 3\n", 2), ("v 1 inf 3\n", 1)])
def test_malformed_obj_text(text, line):
    with pytest.raises(InputError) as e:
        offset_obj_text(text, ORIGIN, "bad.obj")
    assert (e.value.file, e.value.line, e.value.field) == ("bad.obj", line, "v")


def test_bad_origin():
    for o in ((1, 2), (1, np.nan, 3), "abc"):
        with pytest.raises(InputError):
            offset_obj_text(OBJ, o)
        with pytest.raises(InputError):
            offset_ply_ascii(PLY, o)


def _mutate(rng, text: str) -> str:
    """One random edit of ``text``: delete / duplicate / swap lines, replace or insert characters."""
    lines = text.split("\n")
    k = int(rng.integers(len(lines)))
    op = int(rng.integers(6))
    if op == 0:
        del lines[k]
    elif op == 1:
        lines.insert(k, lines[int(rng.integers(len(lines)))])
    elif op == 2:
        j = int(rng.integers(len(lines)))
        lines[k], lines[j] = lines[j], lines[k]
    else:
        s = lines[k]
        pos = int(rng.integers(len(s) + 1))
        junk = rng.choice(list("0123456789 .-+eEnaix\t\r\x00\u00e9\udcff#/v"), size=int(rng.integers(1, 4)))
        cut = pos + (int(rng.integers(0, 3)) if op == 3 else 0)
        lines[k] = s[:pos] + "".join(junk) + s[cut:]
    return "\n".join(lines)


def test_fuzz_malformed_text_raises_only_input_errors():
    rng = np.random.default_rng(20240611)
    counts = {"ok": 0, "input_error": 0}
    W = {"Mesh A": np.zeros((2, 3)), "Mesh_B": np.ones((1, 3))}
    for _ in range(1500):
        obj, ply = OBJ, PLY
        for _ in range(int(rng.integers(1, 4))):
            obj, ply = _mutate(rng, obj), _mutate(rng, ply)
        for fn in (lambda: offset_obj_text(obj, ORIGIN, "f.obj"), lambda: replace_obj_vertices(obj, W, "f.obj"),
                   lambda: offset_ply_ascii(ply, ORIGIN, "f.ply")):
            try:
                out = fn()
            except InputError as e:
                assert e.file in ("f.obj", "f.ply") and e.problem
                counts["input_error"] += 1
            else:
                assert out is None or isinstance(out, str)
                for ln in (out or "").splitlines():  # every rewritten vertex is finite
                    t = ln.split()
                    if _is_v(ln):
                        assert np.all(np.isfinite([float(x) for x in t[1:4]])), ln
                counts["ok"] += 1
    print(counts)
    assert counts["ok"] > 1000 and counts["input_error"] > 300
