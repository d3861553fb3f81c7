"""DXF (R12) and SVG writers of sections: re-read by a tiny parser here, coordinates to 1e-6."""
from __future__ import annotations

import xml.etree.ElementTree as ET

import numpy as np
import pytest
import trimesh

from engine.errors import InputError
from engine.io.dxf import dxf_text, write_dxf
from engine.io.svg import write_svg
from engine.surface.section import section_2d, vertical_plane


def _read_dxf(path):
    """(header {name: [values]}, entities [(type, {code: [values]})]) of an ASCII DXF."""
    lines = open(path, encoding="utf-8").read().splitlines()
    assert len(lines) % 2 == 0
    pairs = [(int(lines[i].strip()), lines[i + 1].strip()) for i in range(0, len(lines), 2)]
    assert pairs[-1] == (0, "EOF")
    header, entities, section, var = {}, [], None, None
    for code, val in pairs:
        if code == 0 and val == "SECTION":
            section = "?"
            continue
        if code == 2 and section == "?":
            section = val
            continue
        if code == 0 and val == "ENDSEC":
            section = None
            continue
        if section == "HEADER":
            if code == 9:
                var = val
                header[var] = []
            else:
                header[var].append(val)
        elif section == "ENTITIES":
            if code == 0:
                entities.append((val, {}))
            else:
                entities[-1][1].setdefault(code, []).append(val)
    return header, entities


def _dxf_polylines(entities):
    """[(points (K, 2), closed)] from LINE and POLYLINE/VERTEX/SEQEND entities."""
    out, cur = [], None
    for kind, g in entities:
        if kind == "LINE":
            out.append((np.array([[float(g[10][0]), float(g[20][0])], [float(g[11][0]), float(g[21][0])]]), False))
        elif kind == "POLYLINE":
            cur = ([], int(g[70][0]) & 1 == 1)
        elif kind == "VERTEX":
            cur[0].append([float(g[10][0]), float(g[20][0])])
        elif kind == "SEQEND":
            out.append((np.array(cur[0]), cur[1]))
            cur = None
    return out


@pytest.fixture()
def box_section():
    m = trimesh.creation.box(extents=[4.0, 2.0, 3.0])
    m.apply_translation([100.0, 50.0, 10.0])
    return section_2d(m.vertices, m.faces, vertical_plane([100.5, 40.0, 10.0], [100.5, 60.0, 12.0]))


@pytest.mark.parametrize("scale", [10, 50, 200])
def test_dxf_round_trip_at_scale(tmp_path, box_section, scale):
    """The box section (u 9…11 m, v −1.5…1.5 m) at 1:scale: mm on paper = 1000·m/scale (1e-6)."""
    open_line = np.array([[0.0, 0.0], [1.25, -0.5]])
    chain = np.array([[0.0, 1.0], [0.5, 1.2], [1.0, 1.0]])
    path = tmp_path / "sec.dxf"
    assert write_dxf(path, box_section + [open_line, chain], scale=scale) == [str(path)]
    header, ents = _read_dxf(path)
    assert header["$ACADVER"] == ["AC1009"] and header["$INSUNITS"] == ["4"]
    got = _dxf_polylines(ents)
    assert [c for _, c in got] == [True, False, False]
    assert [k for k, _ in ents].count("LINE") == 1
    f = 1000.0 / scale
    np.testing.assert_allclose(got[0][0], box_section[0][:-1] * f, atol=1e-6)  # closed: point written once
    np.testing.assert_allclose(got[1][0], open_line * f, atol=1e-6)
    np.testing.assert_allclose(got[2][0], chain * f, atol=1e-6)
    np.testing.assert_allclose([float(v) for v in header["$EXTMIN"][:2]], [0.0, -1.5 * f], atol=1e-6)
    np.testing.assert_allclose([float(v) for v in header["$EXTMAX"][:2]], [11.0 * f, 1.5 * f], atol=1e-6)
    assert not list(tmp_path.glob(".*.tmp"))


def test_dxf_metres_and_errors(tmp_path, box_section):
    path = tmp_path / "m.dxf"
    write_dxf(path, box_section, scale=None, layer="CUT_1")
    header, ents = _read_dxf(path)
    assert header["$INSUNITS"] == ["6"]
    assert all(g[8] == ["CUT_1"] for _, g in ents)
    np.testing.assert_allclose(_dxf_polylines(ents)[0][0], box_section[0][:-1], atol=1e-12)
    for bad in (0, -50, float("nan"), "50"):
        with pytest.raises(InputError, match="scale"):
            dxf_text(box_section, scale=bad)
    with pytest.raises(InputError, match="polyline 0"):
        dxf_text([np.zeros((1, 2))])
    with pytest.raises(InputError, match="polyline 0"):
        dxf_text([np.array([[0, 0], [np.inf, 1]])])
    with pytest.raises(InputError, match="layer"):
        dxf_text(box_section, layer="a/b")


def test_svg_at_scale(tmp_path, box_section):
    """1:50 with a 5 mm margin: the sheet is 2 m/50 + 10 mm = 50 mm wide, 3 m/50 + 10 = 70 mm
    high; points in mm with y down (1e-6)."""
    path = tmp_path / "sec.svg"
    write_svg(path, box_section + [np.array([[9.0, 0.0], [10.0, 0.5]])], scale=50, title="Section A–A")
    root = ET.parse(path).getroot()
    ns = {"s": "http://www.w3.org/2000/svg"}
    assert root.get("width") == "50.0mm" and root.get("height") == "70.0mm"
    assert root.get("viewBox") == "0 0 50.0 70.0"
    poly = root.findall(".//s:polygon", ns)
    line = root.findall(".//s:polyline", ns)
    assert len(poly) == 1 and len(line) == 1
    pts = np.array([[float(c) for c in p.split(",")] for p in poly[0].get("points").split()])
    uv = box_section[0][:-1]
    exp = np.column_stack([(uv[:, 0] - 9.0) * 20 + 5, (1.5 - uv[:, 1]) * 20 + 5])
    np.testing.assert_allclose(pts, exp, atol=1e-6)
    lp = np.array([[float(c) for c in p.split(",")] for p in line[0].get("points").split()])
    np.testing.assert_allclose(lp, [[5, 35], [25, 25]], atol=1e-6)
    assert root.find("s:title", ns).text == "Section A–A"
