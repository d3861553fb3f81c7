"""ODM / OpenSfM gcp_list.txt, geo.txt, point lists and gcps_to_project (engine.io.odm)."""
from __future__ import annotations

import numpy as np
import pytest

from engine.geometry.camera import Camera
from engine.errors import InputError
from engine.io.exif import images_from_exif, utm_forward
from engine.io.odm import (
    gcps_to_project, parse_projection, read_gcp_list, read_geo_txt, read_point_csv, write_gcp_list)
from engine.project import Image, Project


def _need(data_dir, name):
    d = data_dir / name
    if not d.is_dir():
        pytest.skip(f"{name} not present")
    return d


def test_parse_projection():
    assert parse_projection("WGS84 UTM 32N") == {"type": "utm", "zone": 32, "north": True}
    assert parse_projection("WGS84 UTM 17S") == {"type": "utm", "zone": 17, "north": False}
    assert parse_projection("EPSG:32632") == {"type": "utm", "zone": 32, "north": True}
    assert parse_projection("epsg:32717") == {"type": "utm", "zone": 17, "north": False}
    assert parse_projection("+proj=utm +zone=17 +north +ellps=WGS84 +datum=WGS84 +units=m +no_defs") == \
        {"type": "utm", "zone": 17, "north": True}
    assert parse_projection("+proj=utm +zone=33 +south +datum=WGS84")["north"] is False
    assert parse_projection("WGS84") == {"type": "wgs84"}
    assert parse_projection("EPSG:4326") == {"type": "wgs84"}
    assert parse_projection("EPSG:2056")["type"] == "other"
    with pytest.raises(InputError, match=r"f.txt:1: projection: UTM zone must be 1..60"):
        parse_projection("WGS84 UTM 61N", "f.txt", 1)


def test_odm_drone_gcp_list(data_dir):
    d = _need(data_dir, "odm_test_data_drone_gcp")
    g = read_gcp_list(d / "gcp_list.txt")
    assert g.crs == {"type": "utm", "zone": 17, "north": True}
    assert len(g.gcps) == 5 and len(g.observations) == 18  # README: 5 GCPs, 18 observations
    # GCP02 has no name in the file: grouped by coordinates and named gcp_1
    assert list(g.gcps) == ["HV01", "gcp_1", "HV03", "HV04", "HV05"]
    assert np.allclose(g.gcps["gcp_1"], [274915.887, 4603307.715, 400])
    assert sum(o.gcp == "gcp_1" for o in g.observations) == 4
    first = g.observations[0]
    assert (first.image, first.gcp, first.line) == ("DJI_0068.JPG", "HV01", 7)
    assert np.allclose(first.uv, [1229.676 + 0.5, 514.215 + 0.5])  # ODM pixel centre → ours
    uv = np.array([o.uv for o in g.observations])
    assert np.all((uv > 0) & (uv < [2400, 1800]))
    # the by-photo copy holds the same data in EPSG:32617
    g2 = read_gcp_list(d / "gcp_list_by_photo.txt")
    assert g2.crs == g.crs and len(g2.observations) == 18
    assert np.allclose(g2.gcps["HV02"], g.gcps["gcp_1"])
    # the 2016 version is comma separated: a strict error at its first data line
    with pytest.raises(InputError, match=r"gcp_list_2016_ec147b2c.txt:2: row: expected"):
        read_gcp_list(d / "gcp_list_2016_ec147b2c.txt")


def test_odm_gcps_into_exif_project(data_dir):
    d = _need(data_dir, "odm_test_data_drone_gcp")
    proj, info = images_from_exif(d / "images", frame="utm")
    g = read_gcp_list(d / "gcp_list.txt")
    p = gcps_to_project(proj, g, roles={"HV05": "check"}, frame=info["frame"])
    assert p.summary()["control"] == 4 and p.summary()["check"] == 1
    assert len(p.observations) == 18 and len(proj.observations) == 0  # input untouched
    assert np.allclose(p.points["HV01"].XYZ, [274914.738, 4603349.014, 400])  # same zone: unchanged
    # GCPs lie among the photo positions (within ~300 m)
    X0 = np.array([i.X0[:2] for i in p.images.values()])
    for pt in p.points.values():
        assert np.min(np.hypot(*(X0 - pt.XYZ[:2]).T)) < 300
    # ENU frame: UTM → lat/lon → ENU
    proj_e, info_e = images_from_exif(d / "images")
    pe = gcps_to_project(proj_e, g, frame=info_e["frame"], sigma=(0.05, 0.05, 0.1))
    for n in ("HV01", "HV04"):
        assert np.hypot(*pe.points[n].XYZ[:2]) < 300
        assert np.allclose(pe.points[n].sigma, [0.05, 0.05, 0.1])
    # distances between GCPs agree between UTM (÷ scale k≈0.9997) and ENU to < 5 cm
    dU = np.linalg.norm(p.points["HV01"].XYZ[:2] - p.points["HV05"].XYZ[:2])
    dE = np.linalg.norm(pe.points["HV01"].XYZ[:2] - pe.points["HV05"].XYZ[:2])
    assert abs(dU / dE - 1) < 1e-3


def test_berlin_legacy_wgs84_gcp_list(data_dir):
    d = _need(data_dir, "opensfm_berlin")
    g = read_gcp_list(d / "gcp_list_legacy_04ac8afd.txt")
    assert g.crs == {"type": "wgs84"}
    assert len(g.observations) == 26  # README: 26 observations
    assert all(n.startswith("gcp_") for n in g.gcps) and len(g.gcps) == 10
    uv = np.array([o.uv for o in g.observations])
    assert np.all((uv > 0) & (uv < [3264, 2448]))
    proj, info = images_from_exif(d / "images")
    p = gcps_to_project(proj, g, frame=info["frame"])
    XYZ = np.array([pt.XYZ for pt in p.points.values()])
    assert np.all(np.abs(XYZ) < 1000)  # GCPs within a few hundred m of the photos
    assert {o.image for o in p.observations} == {"01.jpg", "02.jpg", "03.jpg"}


def _project():
    p = Project()
    p.cameras["C"] = Camera("C", 100, 80, 90.0, 50.0, 40.0)
    p.images["I1"] = Image("I1", "C", file="a.jpg")
    p.images["I2"] = Image("I2", "C", file="b.jpg")
    return p


def test_write_read_round_trip(tmp_path):
    gcps = {"P1": np.array([500000.125, 4600000.5, 12.25]), "P2": np.array([500010.0, 4600020.0, 13.0])}
    obs = [("a.jpg", "P1", (10.5, 20.25)), ("b.jpg", "P1", (0.0, 80.0)), ("a.jpg", "P2", (99.5, 0.5))]
    path = write_gcp_list(tmp_path / "gcp_list.txt", "EPSG:32632", gcps, obs)
    text = open(path).read().splitlines()
    assert text[0] == "EPSG:32632" and text[1].split()[3:5] == ["10.0", "19.75"]
    g = read_gcp_list(path)
    assert list(g.gcps) == ["P1", "P2"] and np.allclose(g.gcps["P1"], gcps["P1"])
    assert [tuple(o.uv) for o in g.observations] == [(10.5, 20.25), (0.0, 80.0), (99.5, 0.5)]
    p = gcps_to_project(_project(), g)
    assert [(o.image, o.point) for o in p.observations] == [("I1", "P1"), ("I2", "P1"), ("I1", "P2")]


@pytest.mark.parametrize("body, match", [
    ("", r"g.txt: projection: empty file"),
    ("WGS84 UTM 32N\n1 2 3 4 5\n", r"g.txt:2: row: expected .* found 5 fields"),
    ("WGS84 UTM 32N\n# c\n\n1 2 x 4 5 a.jpg P\n", r"g.txt:4: geo_z: 'x' is not a number"),
    ("WGS84 UTM 32N\n1 2 3 nan 5 a.jpg P\n", r"g.txt:2: im_x: 'nan' is not a finite number"),
    ("WGS84 UTM 32N\n1 2 3 4 5 a.jpg P\n1 2 4 4 5 b.jpg P\n", r"g.txt:3: gcp_name: GCP 'P' has other coordinates on line 2"),
    ("WGS84 UTM 32N\n1 2 3 4 5 a.jpg P\n1 2 3 7 8 a.jpg P\n", r"g.txt:3: image_name: GCP 'P' measured twice"),
    ("WGS84\n200 52 3 4 5 a.jpg\n", r"g.txt:2: geo_x: longitude 200"),
    ("WGS84 UTM 0N\n", r"g.txt:1: projection: UTM zone"),
])
def test_gcp_list_errors(tmp_path, body, match):
    _expect_error(tmp_path / "g.txt", body, read_gcp_list, match)


def _expect_error(path, body, read, match):
    """Write ``body`` to ``path``: ``read(path)`` raises an InputError matching ``match``."""
    path.write_text(body)
    with pytest.raises(InputError, match=match):
        read(path)


def test_gcps_to_project_errors(tmp_path):
    f = tmp_path / "g.txt"
    f.write_text("EPSG:32632\n1 2 3 4 5 a.jpg P\n1 2 3 4 5 zz.jpg P\n")
    with pytest.raises(InputError, match=r"g.txt:3: image_name: unknown image 'zz.jpg'"):
        gcps_to_project(_project(), read_gcp_list(f))
    f.write_text("EPSG:32632\n1 2 3 100 5 a.jpg P\n")
    with pytest.raises(InputError, match=r"g.txt:2: im_x: pixel \(100, 5\) outside the 100x80 image"):
        gcps_to_project(_project(), read_gcp_list(f))
    f.write_text("EPSG:32632\n1 2 3 4 5 a.jpg P\n")
    with pytest.raises(InputError, match=r"role: role of 'P' must be control or check"):
        gcps_to_project(_project(), read_gcp_list(f), roles={"P": "tie"})
    f.write_text("EPSG:2056\n1 2 3 4 5 a.jpg P\n")
    with pytest.raises(InputError, match=r"g.txt:2: projection: cannot convert"):
        gcps_to_project(_project(), read_gcp_list(f), frame={"type": "enu", "origin": (46, 7, 0)})


def test_geo_txt(tmp_path):
    # no data set ships a geo.txt: a synthetic one in ODM's layout
    E, N = utm_forward(41.5485, -83.6977, 17)
    f = tmp_path / "geo.txt"
    f.write_text("EPSG:32617\n# comment\n"
                 f"DJI_0001.JPG {E:.3f} {N:.3f}\n"
                 f"DJI_0002.JPG {E + 10:.3f} {N:.3f} 120.5\n"
                 f"DJI_0003.JPG {E:.3f} {N + 10:.3f} 121 1.5 -2 90\n"
                 f"DJI_0004.JPG {E:.3f} {N + 20:.3f} 122 0 0 180 0.02 0.05\n")
    g = read_geo_txt(f)
    assert g.crs["zone"] == 17 and list(g.images) == [f"DJI_000{i}.JPG" for i in range(1, 5)]
    assert np.isnan(g.images["DJI_0001.JPG"].xyz[2]) and g.images["DJI_0001.JPG"].opk_deg is None
    assert g.images["DJI_0002.JPG"].xyz[2] == 120.5
    assert np.allclose(g.images["DJI_0003.JPG"].opk_deg, [1.5, -2, 90]) and g.images["DJI_0003.JPG"].accuracy is None
    assert g.images["DJI_0004.JPG"].accuracy == (0.02, 0.05) and g.images["DJI_0004.JPG"].line == 6
    for body, match in [("EPSG:32617\na.jpg 1 2 3 4\n", r"geo.txt:2: row: expected .*found 5"),
                        ("EPSG:32617\na.jpg 1 2 3 0 0 0 -1 2\n", r"geo.txt:2: horz_accuracy: an accuracy must not be negative"),
                        ("EPSG:32617\na.jpg 1 2\na.jpg 1 2\n", r"geo.txt:3: image_name: duplicate image 'a.jpg' \(first on line 2\)"),
                        ("EPSG:32617\na.jpg 1 y\n", r"geo.txt:2: geo_y: 'y' is not a number")]:
        _expect_error(f, body, read_geo_txt, match)


def test_read_point_csv(tmp_path):
    f = tmp_path / "ts.txt"
    f.write_text("# total station\nid X Y Z sigma\n101 1000.0 2000.0 100.5 0.005\n102 1010 2005 101 0.004\n")
    ids, XYZ, s = read_point_csv(f)
    assert ids == ["101", "102"] and np.allclose(XYZ[1], [1010, 2005, 101]) and np.allclose(s, [0.005, 0.004])
    f.write_text("007 1 2 3\n8 4 5 6\n")
    ids, XYZ, s = read_point_csv(f)
    assert ids == ["007", "8"] and s is None
    f.write_text("point,X,Y,Z\nA,1,2,3\nB,4,5,6\n")
    ids, XYZ, s = read_point_csv(f)
    assert ids == ["A", "B"] and np.allclose(XYZ, [[1, 2, 3], [4, 5, 6]])
    for body, match in [("1 2 3\n", r"ts.txt:1: row: expected 4 or 5 fields, found 3"),
                        ("a 1 2 3\nb 1 2\n", r"ts.txt:2: row: expected 4 fields, found 3"),
                        ("a 1 2 3\na 1 2 3\n", r"ts.txt:2: id: duplicate point id 'a'"),
                        ("a 1 2 3 0\n", r"ts.txt:1: sigma: must be positive"),
                        ("a 1 2 z\n", r"ts.txt:1: Z: 'z' is not a number"),
                        ("a,1,2\n", r"ts.txt:1: row: expected 4 or 5 cells")]:
        f.write_text(body)
        with pytest.raises(InputError, match=match):
            read_point_csv(f)
