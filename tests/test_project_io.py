"""Project folder CSV reader/writer and plain point lists (engine.io.project_csv)."""
from __future__ import annotations

import math
import os
import re
import textwrap

import numpy as np
import pytest

from engine.geometry.camera import Camera
from engine.errors import InputError
from engine.io.project_csv import read_point_list, read_project, write_project
from engine.project import Distance, Image, ObjectPoint, Observation, Project

CAMERAS = """\
camera,width,height,f,cx,cy,k1,k2,k3,p1,p2,b1,b2,pixel_size_mm
C1,6000,4000,4012.5,3001.25,1998.75,-0.0812,0.0123,-0.0009,0.00012,-0.00034,0.5,-0.25,0.0039
"""
IMAGES = """\
image,camera,file,X0,Y0,Z0,omega,phi,kappa
I1,C1,img_0001.jpg,5432101.123,321098.456,512.789,1.5,-2.25,90
I2,C1,,5432151.321,321098.654,512.987,-0.75,1.125,89.5
I3,C1,img_0003.jpg,,,,,,
"""
POINTS = """\
point,X,Y,Z,sX,sY,sZ,role
007,5432120.001,321080.002,402.003,0.01,0.01,0.02,control
P2,5432130.5,321110.25,,0.02,0.02,,control
P3,,,401.125,,,0.005,control
P4,5432140.125,321090.875,403.5,,,,check
"""
OBSERVATIONS = """\
image,point,x,y,sx,sy
I1,007,1201.25,2301.5,0.5,0.5
I1,P2,3400.75,1000.125,,
I2,007,801.5,2310.25,0.3,0.4
I2,T9,4100.0,3900.5,,
"""


def make_project(folder, **files):
    """Write the given ``name=text`` files (``points`` → points.csv, ...) into ``folder``."""
    os.makedirs(folder, exist_ok=True)
    defaults = {"cameras": CAMERAS, "images": IMAGES, "points": POINTS, "observations": OBSERVATIONS}
    defaults.update(files)
    for name, text in defaults.items():
        if text is not None:
            with open(os.path.join(folder, name + ".csv"), "w", encoding="utf-8") as fh:
                fh.write(textwrap.dedent(text))
    return folder


def read_error(folder) -> InputError:
    with pytest.raises(InputError) as info:
        read_project(folder)
    return info.value


def assert_error(err: InputError, file: str, line, field: str, problem: str):
    """``str(err)`` is exactly ``<path ending in file>:line: field: problem``."""
    loc = re.escape(file) + (f":{line}" if line is not None else "")
    assert re.fullmatch(rf".*{loc}: {re.escape(field)}: {re.escape(problem)}", str(err)), str(err)
    assert os.path.basename(err.file) == file and err.line == line and err.field == field
    assert err.problem == problem


# ---------------------------------------------------------------------------- comparison
def _same(a, b):
    if a is None or b is None:
        assert a is None and b is None, (a, b)
    else:
        a, b = np.asarray(a), np.asarray(b)
        assert a.dtype == np.float64 and b.dtype == np.float64
        assert a.shape == b.shape and np.array_equal(a, b, equal_nan=True), (a, b)


def assert_projects_equal(p: Project, q: Project):
    assert list(p.cameras) == list(q.cameras)
    for k in p.cameras:
        assert p.cameras[k] == q.cameras[k]
    assert list(p.images) == list(q.images)
    for k, a in p.images.items():
        b = q.images[k]
        assert (a.id, a.camera, a.file) == (b.id, b.camera, b.file)
        for attr in ("X0", "opk", "sigma_X0", "sigma_opk", "X0_gnss"):
            _same(getattr(a, attr), getattr(b, attr))
    assert list(p.points) == list(q.points)
    for k, a in p.points.items():
        b = q.points[k]
        assert (a.id, a.role) == (b.id, b.role)
        _same(a.XYZ, b.XYZ)
        _same(a.sigma, b.sigma)
    assert len(p.observations) == len(q.observations)
    for a, b in zip(p.observations, q.observations):
        assert (a.image, a.point) == (b.image, b.point)
        _same(a.uv, b.uv)
        _same(a.sigma, b.sigma)
    assert p.distances == q.distances


# ---------------------------------------------------------------------------- valid input
def test_read_valid_project(tmp_path):
    prj = read_project(make_project(tmp_path / "p"))
    assert prj.path == str(tmp_path / "p")
    cam = prj.cameras["C1"]
    assert (cam.width, cam.height, cam.f, cam.cx, cam.cy) == (6000, 4000, 4012.5, 3001.25, 1998.75)
    assert isinstance(cam.width, int)
    assert (cam.k1, cam.p2, cam.b2, cam.pixel_size_mm) == (-0.0812, -0.00034, -0.25, 0.0039)

    i1, i2, i3 = prj.images["I1"], prj.images["I2"], prj.images["I3"]
    assert i1.X0.tolist() == [5432101.123, 321098.456, 512.789]       # 7-digit coords exact
    assert i1.opk.tolist() == [math.radians(1.5), math.radians(-2.25), math.radians(90)]
    assert i1.sigma_X0 is None and i1.sigma_opk is None
    assert i2.file == "" and i3.X0 is None and i3.opk is None and not i3.oriented

    p = prj.points
    assert list(p) == ["007", "P2", "P3", "P4", "T9"]                  # "007" kept as text
    assert p["007"].role == "control" and p["007"].sigma.tolist() == [0.01, 0.01, 0.02]
    # XY-only control: Z not observed (nan / inf); blank σ on a given axis = fixed (0)
    assert np.isnan(p["P2"].XYZ[2]) and p["P2"].sigma.tolist() == [0.02, 0.02, math.inf]
    assert np.isnan(p["P3"].XYZ[:2]).all() and p["P3"].sigma.tolist() == [math.inf, math.inf, 0.005]
    assert p["P4"].role == "check" and p["P4"].sigma is None
    assert p["T9"].role == "tie" and p["T9"].XYZ is None and p["T9"].sigma is None

    obs = prj.observations
    assert [(o.image, o.point, o.line) for o in obs] == [
        ("I1", "007", 2), ("I1", "P2", 3), ("I2", "007", 4), ("I2", "T9", 5)]
    assert obs[0].uv.tolist() == [1201.25, 2301.5] and obs[0].sigma.tolist() == [0.5, 0.5]
    assert obs[1].sigma is None
    assert prj.distances == []


def test_optional_files_and_columns(tmp_path):
    folder = make_project(tmp_path / "p", cameras="camera,width,height,f,cx,cy\nC1,100,80,90,50,40\n",
                          images="image,camera\nI1,C1\n", points=None, observations=None)
    prj = read_project(folder)
    assert prj.cameras["C1"] == Camera("C1", 100, 80, 90.0, 50.0, 40.0)
    assert prj.images["I1"].file == "" and prj.images["I1"].X0 is None
    assert prj.points == {} and prj.observations == [] and prj.distances == []


def test_comments_blank_lines_and_whitespace(tmp_path):
    cams = "# calibration of 2024-05-01\n\ncamera , width,height,f,cx,cy\n   # indented comment\n" \
           " C1 , 100 ,80, 90.5 ,50,40\n\n,,,,,\n"
    folder = make_project(tmp_path / "p", cameras=cams, images="image,camera\nI1,C1\n",
                          points=None,
                          observations="\n# obs\nimage,point,x,y\n\n# c\nI1,P1,1,2\nI1,\"P 2\",3,4\n")
    prj = read_project(folder)
    assert prj.cameras["C1"].f == 90.5 and prj.cameras["C1"].width == 100
    assert [o.line for o in prj.observations] == [6, 7]               # physical line numbers
    assert list(prj.points) == ["P1", "P 2"]
    # errors after comments still name the physical line
    folder = make_project(tmp_path / "q", cameras=cams.replace(" 90.5 ", "abc"),
                          images="image,camera\nI1,C1\n", points=None, observations=None)
    assert_error(read_error(folder), "cameras.csv", 5, "f", "'abc' is not a number")


def test_distances(tmp_path):
    folder = make_project(tmp_path / "p",
                          distances="point1,point2,distance,sigma\n007,T9,12.3456,0.001\nP2,P3,5,\n")
    prj = read_project(folder)
    assert prj.distances == [Distance("007", "T9", 12.3456, 0.001), Distance("P2", "P3", 5.0, None)]


# ---------------------------------------------------------------------------- round trip
def sample_project() -> Project:
    rng = np.random.default_rng(7)
    prj = Project()
    prj.cameras["C1"] = Camera("C1", 6000, 4000, 4012.123456789, 3001.5, 1998.25, k1=-0.08123456789,
                               k2=0.0123, k3=-1e-5, p1=1.2e-4, p2=-3.4e-4, b1=0.5, b2=-0.25,
                               pixel_size_mm=0.00391)
    prj.cameras["cam 2"] = Camera("cam 2", 1920, 1080, 1500.0, 960.0, 540.0)
    for n in range(3):
        prj.images[f"I{n}"] = Image(f"I{n}", "C1", f"dir/img,{n}.jpg",
                                    X0=np.array([5432101.123 + n, 321098.456, 512.789]),
                                    opk=rng.uniform(-math.pi, math.pi, 3),      # arbitrary radians
                                    sigma_X0=np.array([0.02, 0.02, 0.05]),
                                    sigma_opk=np.radians([0.01, 0.01, 0.02]))
    prj.images["#4"] = Image("#4", "cam 2")                                     # unoriented
    prj.points["007"] = ObjectPoint("007", np.array([5432120.001, 321080.002, 402.003]),
                                    np.array([0.01, 0.0, 0.02]), "control")
    prj.points["XY"] = ObjectPoint("XY", np.array([5432130.5, 321110.25, np.nan]),
                                   np.array([0.02, 0.02, np.inf]), "control")
    prj.points["Zonly"] = ObjectPoint("Zonly", np.array([np.nan, np.nan, 401.125]),
                                      np.array([np.inf, np.inf, 0.0]), "control")
    prj.points["chk"] = ObjectPoint("chk", np.array([5432140.1, 321090.9, 403.5]), None, "check")
    prj.points["tie1"] = ObjectPoint("tie1", np.array([5432141.7, 321091.3, 399.1]), None, "tie")
    prj.points["tie2"] = ObjectPoint("tie2")
    for img in ("I0", "I1", "#4"):
        for pid in prj.points:
            uv = rng.uniform(0, 1000, 2)  # inside every photo (1920 × 1080 or larger)
            sigma = None if pid == "tie2" else np.array([0.5, 0.25])
            prj.observations.append(Observation(img, pid, uv, sigma))
    prj.distances = [Distance("007", "chk", 12.345678, 0.001), Distance("XY", "tie2", 3.0)]
    return prj


def test_round_trip_exact(tmp_path):
    prj = sample_project()
    written = write_project(prj, tmp_path / "out")
    assert sorted(os.path.basename(p) for p in written) == [
        "cameras.csv", "distances.csv", "images.csv", "observations.csv", "points.csv"]
    back = read_project(tmp_path / "out")
    assert_projects_equal(prj, back)
    assert [o.line for o in back.observations] == list(range(2, 2 + len(prj.observations)))
    # writing what was read gives byte-identical files
    write_project(back, tmp_path / "again")
    for name in os.listdir(tmp_path / "out"):
        assert (tmp_path / "out" / name).read_text() == (tmp_path / "again" / name).read_text()
    assert not [n for n in os.listdir(tmp_path / "out") if n.endswith(".tmp")]


def test_round_trip_of_read_project_keeps_short_numbers(tmp_path):
    first = read_project(make_project(tmp_path / "p"))
    write_project(first, tmp_path / "out")
    assert_projects_equal(first, read_project(tmp_path / "out"))
    text = (tmp_path / "out" / "images.csv").read_text()
    assert "5432101.123,321098.456,512.789,1.5,-2.25,90.0" in text
    assert not (tmp_path / "out" / "distances.csv").exists()            # no distances → no file


def test_write_replaces_stale_distances(tmp_path):
    prj = sample_project()
    write_project(prj, tmp_path)
    prj.distances = []
    write_project(prj, tmp_path)
    # never deleted (docs/data_safety.md): a header-only file, so the folder reads as the project
    assert (tmp_path / "distances.csv").read_text().splitlines() == ["point1,point2,distance,sigma"]
    assert read_project(tmp_path).distances == []


def test_write_invalid_project_writes_nothing(tmp_path):
    prj = sample_project()
    prj.images["I0"].camera = "nope"
    with pytest.raises(ValueError, match="unknown camera 'nope'"):
        write_project(prj, tmp_path / "out")
    prj = sample_project()
    prj.points["tie1"].XYZ = np.array([1.0, np.nan, 2.0])
    with pytest.raises(ValueError, match="non-finite"):
        write_project(prj, tmp_path / "out")
    assert not (tmp_path / "out").exists()


# ---------------------------------------------------------------------------- malformed input
@pytest.mark.parametrize("files, expected", [
    ({"cameras": None}, ("cameras.csv", None, "file", "required file is missing")),
    ({"images": None}, ("images.csv", None, "file", "required file is missing")),
    ({"cameras": ""}, ("cameras.csv", None, "header", "no header row (the file is empty)")),
    ({"cameras": "camera,width,height,cx,cy\nC1,10,10,5,5\n"}, ("cameras.csv", 1, "f", "missing column")),
    ({"images": "image,camera,X0,Y0,Z0,omgea,phi,kappa\n"}, ("images.csv", 1, "omgea", "unknown column")),
    ({"images": "image,camera,X0,Z0\n"}, ("images.csv", 1, "Y0", "missing column (X0, Y0, Z0 go together)")),
    ({"points": "point,X,Y,Z,X\n"}, ("points.csv", 1, "X", "duplicate column (first is column 2)")),
    ({"cameras": "camera,width,height,f,cx,cy\nC1,10,10,5,5,5\nC2,10,10,abc,5,5\n"},
     ("cameras.csv", 3, "f", "'abc' is not a number")),
    ({"cameras": "camera,width,height,f,cx,cy\nC1,10,10,nan,5,5\n"},
     ("cameras.csv", 2, "f", "'nan' is not a finite number")),
    ({"cameras": "camera,width,height,f,cx,cy\nC1,10,10,5,-inf,5\n"},
     ("cameras.csv", 2, "cx", "'-inf' is not a finite number")),
    ({"cameras": "camera,width,height,f,cx,cy\nC1,10,10,5,1e999,5\n"},
     ("cameras.csv", 2, "cx", "'1e999' is not a finite number")),
    ({"cameras": "camera,width,height,f,cx,cy\nC1,10,10,1_0,5,5\n"},
     ("cameras.csv", 2, "f", "'1_0' is not a number")),
    ({"cameras": "camera,width,height,f,cx,cy\nC1,10,10,5.0 # mm,5,5\n"},
     ("cameras.csv", 2, "f", "'5.0 # mm' is not a number")),
    ({"cameras": "camera,width,height,f,cx,cy\nC1,10,10,0,5,5\n"},
     ("cameras.csv", 2, "f", "must be positive (got 0)")),
    ({"cameras": "camera,width,height,f,cx,cy\nC1,-10,10,5,5,5\n"},
     ("cameras.csv", 2, "width", "must be positive (got -10)")),
    ({"cameras": "camera,width,height,f,cx,cy\nC1,10,10.5,5,5,5\n"},
     ("cameras.csv", 2, "height", "'10.5' is not an integer")),
    ({"cameras": "camera,width,height,f,cx,cy\nC1,10,10,,5,5\n"}, ("cameras.csv", 2, "f", "missing value")),
    ({"cameras": "camera,width,height,f,cx,cy\nC1,10,10,5,5\n"},
     ("cameras.csv", 2, "row", "expected 6 cells, found 5")),
    ({"cameras": "camera,width,height,f,cx,cy\n\"C1,10,10,5,5,5\n"},
     ("cameras.csv", 2, "row", "malformed CSV (unexpected end of data)")),
    ({"cameras": "camera,width,height,f,cx,cy\n,10,10,5,5,5\n"}, ("cameras.csv", 2, "camera", "empty id")),
    ({"cameras": "# c\ncamera,width,height,f,cx,cy\nC1,10,10,5,5,5\n\nC1,10,10,5,5,5\n"},
     ("cameras.csv", 5, "camera", "duplicate camera id 'C1' (first on line 3)")),
    ({"images": "image,camera\nI1,C1\nI1,C1\n"},
     ("images.csv", 3, "image", "duplicate image id 'I1' (first on line 2)")),
    ({"images": "image,camera\nI1,X\n"}, ("images.csv", 2, "camera", "unknown camera 'X'")),
    ({"images": "image,camera,X0,Y0,Z0\nI1,C1,1,,3\n"},
     ("images.csv", 2, "Y0", "give all of X0, Y0, Z0 or none")),
    ({"images": "image,camera,omega,phi,kappa\nI1,C1,1,2,\n"},
     ("images.csv", 2, "kappa", "give all of omega, phi, kappa or none")),
    ({"images": "image,camera,X0,Y0,Z0,sX0,sY0,sZ0\nI1,C1,1,2,3,0.1,-0.1,0.1\n"},
     ("images.csv", 2, "sY0", "a standard deviation must not be negative (got -0.1)")),
    ({"images": "image,camera,X0,Y0,Z0,sX0,sY0,sZ0\nI1,C1,,,,1,1,1\n"},
     ("images.csv", 2, "sX0", "sigma of the position given but X0, Y0, Z0 (and Xg, Yg, Zg) are blank")),
    ({"points": "point,X,Y,Z,role\nP1,1,2,3,contrl\n"},
     ("points.csv", 2, "role", "unknown role 'contrl' (expected control, check or tie)")),
    ({"points": "point,X,Y,Z,role\nP1,1,2,3,check\nP1,1,2,3,check\n"},
     ("points.csv", 3, "point", "duplicate point id 'P1' (first on line 2)")),
    ({"points": "point,X,Y,Z,role\nP1,,,,control\n"},
     ("points.csv", 2, "X", "a control point needs at least one of X, Y, Z")),
    ({"points": "point,X,Y,Z,role\nP1,1,2,,check\n"},
     ("points.csv", 2, "Z", "a check point needs X, Y and Z")),
    ({"points": "point,X,Y,Z,role\nP1,1,,3,tie\n"},
     ("points.csv", 2, "Y", "give all of X, Y, Z or none (tie point)")),
    ({"points": "point,X,Y,Z,sX,sY,sZ,role\nP1,1,2,3,-1,0,0,control\n"},
     ("points.csv", 2, "sX", "a standard deviation must not be negative (got -1)")),
    ({"points": "point,X,Y,Z,sX,sY,sZ,role\nP1,1,2,,0.1,0.1,0.1,control\n"},
     ("points.csv", 2, "sZ", "sigma given but Z is blank")),
    ({"points": "point,X,Y,Z,sX,sY,sZ,role\nP1,1,2,3,0.1,,0.1,check\n"},
     ("points.csv", 2, "sY", "give all of sX, sY, sZ or none")),
    ({"observations": "image,point,x,y\nI9,P1,1,2\n"},
     ("observations.csv", 2, "image", "unknown image 'I9'")),
    ({"observations": "image,point,x,y\nI1,,1,2\n"}, ("observations.csv", 2, "point", "empty id")),
    ({"observations": "image,point,x,y\nI1,P1,1,2\n# again\nI1,P1,3,4\n"},
     ("observations.csv", 4, "point", "duplicate observation of point 'P1' in image 'I1' (first on line 2)")),
    ({"observations": "image,point,x,y,sx,sy\nI1,P1,1,2,0.5,\n"},
     ("observations.csv", 2, "sy", "give all of sx, sy or none")),
    ({"observations": "image,point,x,y,sx,sy\nI1,P1,1,2,0,0.5\n"},
     ("observations.csv", 2, "sx", "must be positive (got 0): an observation needs a finite weight")),
    ({"observations": "image,point,x\n"}, ("observations.csv", 1, "y", "missing column")),
    ({"distances": "point1,point2,distance\n007,NOPE,1\n"},
     ("distances.csv", 2, "point2", "unknown point 'NOPE'")),
    ({"distances": "point1,point2,distance\n007,T9,-1\n"},
     ("distances.csv", 2, "distance", "must be positive (got -1)")),
    ({"distances": "point1,point2,distance\n007,007,1\n"},
     ("distances.csv", 2, "point2", "same point as point1 ('007')")),
])
def test_malformed(tmp_path, files, expected):
    assert_error(read_error(make_project(tmp_path / "p", **files)), *expected)


def test_error_path_is_the_opened_path(tmp_path):
    folder = make_project(tmp_path / "p", images="image,camera\nI1,X\n")
    expected = f"{os.path.join(str(folder), 'images.csv')}:2: camera: unknown camera 'X'"
    assert str(read_error(folder)) == expected
    with pytest.raises(InputError, match="project folder does not exist"):
        read_project(tmp_path / "missing")


def test_not_utf8(tmp_path):
    folder = make_project(tmp_path / "p")
    (folder / "points.csv").write_bytes(b"point,X,Y,Z\nP\xe91,1,2,3\n")
    assert_error(read_error(folder), "points.csv", 2, "file", "is not UTF-8 text")


# ---------------------------------------------------------------------------- point lists
def test_point_list_with_header_and_sigma(tmp_path):
    f = tmp_path / "gcp.csv"
    f.write_text("# ground control\nname,E,N,H,s\n007,5432120.001,321080.002,402.003,0.01\n\nB,1,2,3,0.5\n")
    ids, xyz, sigma = read_point_list(f, 3)
    assert ids == ["007", "B"]
    assert xyz.shape == (2, 3) and xyz.dtype == np.float64
    assert xyz[0].tolist() == [5432120.001, 321080.002, 402.003]
    assert sigma.tolist() == [0.01, 0.5]


def test_point_list_without_header(tmp_path):
    f = tmp_path / "pts.csv"
    f.write_text("1,10.5,20.25\n2,-3,4e2\n")
    ids, xy, sigma = read_point_list(f, 2)
    assert ids == ["1", "2"] and xy.tolist() == [[10.5, 20.25], [-3.0, 400.0]] and sigma is None
    f.write_text("id,x,y\n")
    ids, xy, sigma = read_point_list(f, 2)
    assert ids == [] and xy.shape == (0, 2) and sigma is None


@pytest.mark.parametrize("text, dims, expected", [
    ("id,X,Y,Z\nA,1,2,3\nA,4,5,6\n", 3, (2 + 1, "id", "duplicate point id 'A' (first on line 2)")),
    ("A,1,2,3\nB,1,x,3\n", 3, (2, "Y", "'x' is not a number")),
    ("A,1,2,3\nB,1,2\n", 3, (2, "row", "expected 4 cells, found 3")),
    ("A,1\n", 2, (1, "row", "expected 3 or 4 cells, found 2")),
    ("# c\nA,1,2,0.1\nB,1,2,\n", 2, (3, "sigma", "missing value (give sigma on every row or on none)")),
    ("A,1,2,-0.1\n", 2, (1, "sigma", "must be positive (got -0.1)")),
    ("A,1,nan\n", 2, (1, "y", "'nan' is not a finite number")),
])
def test_point_list_errors(tmp_path, text, dims, expected):
    f = tmp_path / "pts.csv"
    f.write_text(text)
    with pytest.raises(InputError) as info:
        read_point_list(f, dims)
    assert_error(info.value, "pts.csv", *expected)


def test_point_list_missing_file(tmp_path):
    with pytest.raises(InputError) as info:
        read_point_list(tmp_path / "none.csv", 2)
    assert_error(info.value, "none.csv", None, "file", "required file is missing")


def test_failed_write_leaves_previous_files(tmp_path, monkeypatch):
    write_project(sample_project(), tmp_path)
    before = {n: (tmp_path / n).read_text() for n in os.listdir(tmp_path)}
    changed = sample_project()
    changed.cameras["C1"].f = 1234.5
    calls = []

    def failing_fsync(fd):
        calls.append(fd)
        if len(calls) == 3:
            raise OSError("disk full")

    monkeypatch.setattr(os, "fsync", failing_fsync)
    with pytest.raises(OSError, match="disk full"):
        write_project(changed, tmp_path)
    assert {n: (tmp_path / n).read_text() for n in os.listdir(tmp_path)} == before


def test_bom_quotes_and_role_case(tmp_path):
    folder = make_project(tmp_path / "p", points='point,X,Y,Z,role\n"#1",1,2,3,Check\n"a,b",,,,\n',
                          observations=None)
    (folder / "cameras.csv").write_bytes(b"\xef\xbb\xbf" + CAMERAS.encode())
    prj = read_project(folder)
    assert "C1" in prj.cameras
    assert prj.points["#1"].role == "check" and prj.points["a,b"].XYZ is None


def test_gnss_observation_columns_round_trip(tmp_path):
    """Xg, Yg, Zg keep the GNSS observation apart from the (adjusted) X0 through write → read."""
    cam = Camera("C1", 100, 80, 90.0, 50.0, 40.0)
    imgs = {
        "I1": Image("I1", "C1", X0=np.array([10.0, 20.0, 30.0]), opk=np.zeros(3),
                    sigma_X0=np.array([0.05, 0.05, 0.1]), X0_gnss=np.array([10.031, 19.987, 30.12])),
        "I2": Image("I2", "C1", X0=np.array([11.0, 20.0, 30.0]), opk=np.zeros(3),
                    sigma_X0=np.array([0.05, 0.05, 0.1])),  # X0 itself is the observation
        "I3": Image("I3", "C1"),
    }
    prj = Project(cameras={"C1": cam}, images=imgs)
    write_project(prj, str(tmp_path / "p"))
    text = (tmp_path / "p" / "images.csv").read_text()
    assert text.splitlines()[0].endswith("Xg,Yg,Zg")
    back = read_project(str(tmp_path / "p"))
    assert_projects_equal(prj, back)
    assert back.images["I2"].X0_gnss is None


def test_gnss_position_needs_sigma(tmp_path):
    folder = make_project(tmp_path / "p", images="image,camera,Xg,Yg,Zg\nI1,C1,1,2,3\n")
    assert_error(read_error(folder), "images.csv", 2, "Xg", "a GNSS position needs its sigma sX0, sY0, sZ0")


def test_read_observations_names_its_own_file(tmp_path):
    from engine.io.project_csv import read_observations

    prj = read_project(make_project(tmp_path / "p"))
    f = tmp_path / "measured_today.txt"
    f.write_text("image,point,x,y\nI1,NEW1,10.5,20.25\n")
    obs = read_observations(f, prj)
    assert len(obs) == 1 and obs[0].point == "NEW1" and np.array_equal(obs[0].uv, [10.5, 20.25])
    f.write_text("image,point,x,y\nI1,NEW1,10.5,abc\n")
    with pytest.raises(InputError) as e:
        read_observations(f, prj)
    assert str(e.value).startswith(f"{f}:2: y:")


def test_fingerprint_follows_what_an_adjustment_depends_on(tmp_path):
    import copy

    p = sample_project()
    assert p.fingerprint() == FINGERPRINT
    assert copy.deepcopy(p).fingerprint() == p.fingerprint()
    write_project(p, tmp_path)
    assert read_project(tmp_path).fingerprint() == p.fingerprint()  # exact round trip
    changes = [lambda q: q.images["I0"].X0.__setitem__(0, q.images["I0"].X0[0] + 1e-9),
               lambda q: setattr(q.images["#4"], "opk", np.zeros(3)),
               lambda q: setattr(q.images["I1"], "sigma_X0", None),
               lambda q: setattr(q.images["I2"], "X0_gnss", np.ones(3)),
               lambda q: setattr(q.points["tie1"], "role", "check"),
               lambda q: setattr(q.points["007"], "sigma", np.array([0.01, 0.01, 0.02])),
               lambda q: q.observations[0].uv.__setitem__(1, q.observations[0].uv[1] + 0.001),
               lambda q: setattr(q.observations[1], "sigma", None),
               lambda q: q.observations.pop(),
               lambda q: setattr(q.distances[1], "sigma", 0.002),
               lambda q: setattr(q.cameras["C1"], "k1", 0.0)]
    for change in changes:
        q = copy.deepcopy(p)
        change(q)
        assert q.fingerprint() != p.fingerprint()
    q = copy.deepcopy(p)
    q.path, q.images["I0"].file, q.images["I0"].line = "elsewhere", "other.jpg", 99
    assert q.fingerprint() == p.fingerprint()  # where the files are does not count


#: ``sample_project().fingerprint()``: a change of the rule makes stored results stale
FINGERPRINT = "bdb46d8dcd9be7da6020cfadaf571d87a67838ae"


def test_point_coordinates_and_image_orientations():
    from engine.geometry.rotation import matrix_from_opk

    p = sample_project()
    pts = p.point_coordinates()
    assert list(pts) == ["007", "chk", "tie1"]  # XY-only, Z-only and unknown left out
    assert np.array_equal(pts["007"], [5432120.001, 321080.002, 402.003]) and pts["007"].dtype == np.float64
    ori = p.image_orientations()
    assert list(ori) == ["I0", "I1", "I2"]
    R, X0 = ori["I2"]
    assert np.array_equal(R, matrix_from_opk(*p.images["I2"].opk)) and np.array_equal(X0, p.images["I2"].X0)
