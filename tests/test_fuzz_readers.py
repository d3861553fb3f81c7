"""Seeded fuzzing of every reader: malformed input is an ``InputError``, in bounded time.

Each reader starts from a small valid input written here (a project folder, a BAL problem, a
Bundler file, a COLMAP model, ODM control files, point lists, PLY clouds and meshes, a GeoTIFF
DEM, photos with EXIF, masks, side-cars and JSON) and, when ../shared/data is present, from a few of
its real files (:data:`DATA_SEEDS`; skipped when absent).  Every case applies one to three seeded mutations
(byte flips, truncation, inserted bytes, extreme numbers such as ``1e308``, ``-0``,
``1e-100000000``, 5000-digit integers, ``nan``, ``inf``, huge and negative counts, non-ASCII
text, deleted / duplicated lines and cells) and reads the result.  A case passes when the reader
raises :class:`engine.errors.InputError`, or returns and every float of the result is finite
(except the documented markers: NaN / inf of unobserved control axes, NaN of a missing
``geo.txt`` height, NaN no-data cells and no-data values of rasters).

Every case runs under a watchdog (``signal.setitimer``): a case that takes longer than
``CASE_SECONDS`` fails the test with its seed.  The number of cases per reader is
``PGLAB_FUZZ_N`` (environment variable; default ``DEFAULT_N``, scaled per reader by its cost),
e.g. ``PGLAB_FUZZ_N=20000 pytest tests/test_fuzz_readers.py`` for a longer run;
``PGLAB_FUZZ_SEED`` (default 0) shifts the seeds to explore other cases.  A failing case is
reproduced by its reader name and case number (the seed is ``crc32(name) + PGLAB_FUZZ_SEED +
case``).
"""
from __future__ import annotations

import json
import os
import random
import re
import signal
import zlib

import numpy as np
import pytest

from engine.errors import InputError
from engine.geometry.guards import nonfinite_path

DEFAULT_N = 2000
#: watchdog per case [s] (generous: the machine is shared; a hang is many orders longer)
CASE_SECONDS = 10.0

EXTREMES = ["1e308", "-1e308", "-0", "1e-100000000", "9" * 5000, "-" + "9" * 5000, "nan", "NaN", "inf",
            "-inf", "Infinity", "1e999", "4294967295", "18446744073709551616", "-1", "0", "1e30", "-1e30",
            "2147483648", "0x10", "1_000", "é", "\u00a0", "", "99999999999", "1e-320", "3.4e38", "65535",
            "-2147483649", "1" + "0" * 400]
BINARY_WORDS = [b"\xff\xff\xff\xff", b"\x00\x00\x00\x80", b"\x7f\xf0\x00\x00\x00\x00\x00\x00"[::-1],
                b"\x7f\xf8\x00\x00\x00\x00\x00\x00"[::-1], b"\xff" * 8, b"\x00" * 8,
                np.float64(1e308).tobytes(), np.float32(np.nan).tobytes(), np.int32(-1).tobytes()]
_TOKEN = re.compile(rb"[-+0-9.eE]+")


# ================================================================================ mutations
def _replace_number(rng: random.Random, data: bytes) -> bytes:
    tokens = list(_TOKEN.finditer(data))
    if not tokens:
        return data + rng.choice(EXTREMES).encode()
    m = rng.choice(tokens)
    return data[:m.start()] + rng.choice(EXTREMES).encode("utf-8") + data[m.end():]


def _lines_op(rng: random.Random, data: bytes) -> bytes:
    lines = data.split(b"\n")
    if len(lines) < 2:
        return data[::-1]
    i = rng.randrange(len(lines))
    op = rng.randrange(4)
    if op == 0:
        del lines[i]
    elif op == 1:
        lines.insert(i, lines[i])
    elif op == 2:  # delete or duplicate a cell (comma or whitespace separated)
        sep = b"," if b"," in lines[i] else b" "
        cells = lines[i].split(sep)
        j = rng.randrange(len(cells))
        if rng.random() < 0.5:
            del cells[j]
        else:
            cells.insert(j, cells[j])
        lines[i] = sep.join(cells)
    else:
        lines[i] = lines[i] * rng.randint(2, 50)
    return b"\n".join(lines)


def _binary_op(rng: random.Random, data: bytes) -> bytes:
    if not data:
        return bytes([rng.randrange(256)])
    op = rng.randrange(5)
    i = rng.randrange(len(data))
    if op == 0:
        b = bytearray(data)
        for _ in range(rng.randint(1, 8)):
            k = rng.randrange(len(b))
            b[k] ^= 1 << rng.randrange(8)
        return bytes(b)
    if op == 1:
        return data[:i]
    if op == 2:
        return data[:i] + bytes(rng.randrange(256) for _ in range(rng.randint(1, 16))) + data[i:]
    if op == 3:
        w = rng.choice(BINARY_WORDS)
        return data[:i] + w + data[i + len(w):]
    return data[:i] + "é\u2028\x00€".encode("utf-8") + data[i:]


def mutate(rng: random.Random, data: bytes, text: bool) -> bytes:
    for _ in range(rng.randint(1, 3)):
        r = rng.random()
        if text and r < 0.45:
            data = _replace_number(rng, data)
        elif text and r < 0.75:
            data = _lines_op(rng, data)
        else:
            data = _binary_op(rng, data)
    return data


# ================================================================================ finiteness
def _nonfinite(x, path="result"):
    """Path of the first non-finite float in ``x`` (None when all are finite)."""
    found = nonfinite_path(x)
    return None if found is None else f"{path}.{found}" if found else path


def _project_nonfinite(prj):
    from engine.project import Project
    assert isinstance(prj, Project)
    for pid, p in prj.points.items():
        if p.role == "control":
            XYZ, s = np.asarray(p.XYZ, float), np.asarray(p.sigma, float)
            unobserved = np.isnan(XYZ) & np.isinf(s)
            if not np.all(unobserved | (np.isfinite(XYZ) & np.isfinite(s))):
                return f"points[{pid!r}]"
        else:
            bad = _nonfinite([p.XYZ, p.sigma])
            if bad:
                return f"points[{pid!r}]"
    return _nonfinite([prj.cameras, prj.images, prj.observations, prj.distances])


def check_result(name, result):
    """Assert the documented finiteness of a reader's result."""
    from engine.project import Project
    items = result if isinstance(result, tuple) else (result,)
    for item in items:
        if isinstance(item, Project):
            bad = _project_nonfinite(item)
        elif name == "geo_txt":
            bad = _nonfinite([{k: (e.xyz[:2], e.opk_deg, e.accuracy) for k, e in item.images.items()}])
        elif name.startswith("geotiff"):
            bad = None
            if hasattr(item, "z"):  # DEM: NaN is no data, nothing else may be non-finite
                bad = None if not np.any(np.isinf(item.z)) else "dem.z"
                bad = bad or _nonfinite([item.x_min, item.y_max, item.dx, item.dy])
            elif hasattr(item, "dx"):  # GeoRef: the no-data value may be NaN
                bad = _nonfinite([item.x_min, item.y_max, item.dx, item.dy, item.transform])
        elif name in ("photo", "image", "mask_grey", "mask_rgba"):
            bad = None  # pixel values are data (float rasters checked by the loader)
        else:
            bad = _nonfinite(item)
        assert bad is None, f"{name}: non-finite value at {bad}"


# ================================================================================ the readers
CAMERAS = ("camera,width,height,f,cx,cy,k1,k2,p1,p2,pixel_size_mm\n"
           "C1,600,400,500.5,300.25,199.75,-0.01,0.001,0.0001,-0.0002,0.0039\n")
IMAGES = ("image,camera,file,X0,Y0,Z0,omega,phi,kappa,sX0,sY0,sZ0,somega,sphi,skappa\n"
          "I1,C1,a.jpg,5432101.123,321098.456,512.789,1.5,-2.25,90,0.02,0.02,0.05,0.01,0.01,0.02\n"
          "I2,C1,b.jpg,5432111.0,321098.0,512.0,0.5,1.25,88,,,,,,\n")
POINTS = ("point,X,Y,Z,sX,sY,sZ,role\n007,5432120.001,321080.002,402.003,0.01,0.01,0.02,control\n"
          "G2,5432130.5,321110.25,,0.02,0.02,,control\nCHK,5432140.1,321090.9,403.5,,,,check\nT1,,,,,,,\n")
OBSERVATIONS = "image,point,x,y,sx,sy\nI1,007,120.25,230.5,0.5,0.5\nI2,007,140.75,100.125,,\nI1,T1,10,20,1,1\n"
DISTANCES = "point1,point2,distance,sigma\nT1,007,12.3456,0.001\n"
PROJECT = {"cameras.csv": CAMERAS, "images.csv": IMAGES, "points.csv": POINTS,
           "observations.csv": OBSERVATIONS, "distances.csv": DISTANCES}


def _write_texts(folder, files):
    os.makedirs(folder, exist_ok=True)
    for name, text in files.items():
        with open(os.path.join(folder, name), "wb") as fh:
            fh.write(text if isinstance(text, bytes) else text.encode("utf-8"))


def _folder_reader(files, read):
    """(seed files, a function ``(folder, rng) → result`` mutating one of them)."""
    def run(folder, rng, text):
        name = rng.choice(sorted(files))
        mutated = dict(files)
        mutated[name] = mutate(rng, files[name].encode("utf-8"), text)
        _write_texts(folder, mutated)
        return read(folder)
    return run


def _file_reader(data, read, name="input"):
    def run(folder, rng, text):
        os.makedirs(folder, exist_ok=True)
        path = os.path.join(folder, name)
        with open(path, "wb") as fh:
            fh.write(mutate(rng, data, text))
        return read(path)
    return run


def _project_readers():
    from engine.io.project_csv import read_observations, read_point_list, read_project

    base = None

    def observations(path):
        nonlocal base
        if base is None:
            import tempfile
            with tempfile.TemporaryDirectory() as d:
                _write_texts(d, {k: PROJECT[k] for k in ("cameras.csv", "images.csv")})
                base = read_project(d)
        return read_observations(path, base)

    point_list = b"# id, E, N, H, sigma\nname,E,N,H,s\n007,5432120.001,321080.002,402.003,0.01\nB,5432130.5,321110.25,401.0,0.02\n"
    return {
        "project": (_folder_reader(PROJECT, read_project), True, 1.0),
        "point_list": (_file_reader(point_list, lambda p: read_point_list(p, 3), "pts.csv"), True, 1.0),
        "point_list_2d": (_file_reader(b"a,1.5,2.5\nb,3,4\n", lambda p: read_point_list(p, 2), "p2.csv"), True, 0.5),
        "observations": (_file_reader(OBSERVATIONS.encode(), observations, "obs.csv"), True, 1.0),
    }


BAL = b"""2 3 4
0 0 -12.5 33.25
0 1 40.0 -10.5
1 1 -3.0 7.75
1 2 20.5 18.0
0.01 -0.02 0.03
0.5 -0.25 -10.0
500.0 -0.01 0.001
-0.02 0.01 0.005
1.5 0.25 -9.5
480.0 0.0 0.0
0.1 0.2 1.0
-0.3 0.1 1.5
0.5 -0.5 0.7
"""

BUNDLER = b"""# Bundle file v0.3
2 2
500.0 -0.01 0.001
1 0 0
0 1 0
0 0 1
0.5 -0.25 -10.0
0 0 0
0 0 0
0 0 0
0 0 0
0 0 0
0.1 0.2 1.0
255 128 0
2 0 5 -12.5 33.25 1 7 40.0 -10.5
-0.3 0.1 1.5
1 2 3
1 0 9 20.5 18.0
"""

COLMAP = {
    "cameras.txt": "# Camera list\n1 OPENCV 600 400 510.0 500.0 300.0 200.0 -0.01 0.001 0.0001 -0.0002\n"
                   "2 SIMPLE_RADIAL 640 480 520.0 320.0 240.0 0.01\n",
    "images.txt": "# Image list\n1 1 0 0 0 0.5 -0.25 10.0 1 a.jpg\n100.5 200.25 1 120.0 50.0 -1\n"
                  "2 0.9998 0.02 0 0 1.5 0.25 9.5 2 b.jpg\n300.0 100.0 1 10.0 20.0 2\n",
    "points3D.txt": "# 3D point list\n1 0.1 0.2 1.0 255 128 0 0.5 1 0 2 0\n2 -0.3 0.1 1.5 1 2 3 0.25 2 1\n",
}

GCP = (b"+proj=utm +zone=17 +north +ellps=WGS84 +datum=WGS84 +units=m +no_defs\n"
       b"# geo_x geo_y geo_z im_x im_y image_name [gcp_name]\n"
       b"274914.738 4603349.014 400 1229.676 514.215 DJI_0068.JPG HV01\n"
       b"274915.887 4603307.715 400 1276.695 1043.561 DJI_0068.JPG\n"
       b"274915.887 4603307.715 400 1000.5 1043.561 DJI_0069.JPG\n")
GCP_WGS84 = (b"EPSG:4326\n8.54321 47.3769 420.5 100.5 200.5 a.jpg P1\n8.5433 47.377 421.0 300 400 b.jpg P2\n")
GEO = (b"WGS84 UTM 32N\na.jpg 465123.25 5246789.5 512.0 1.5 -2.0 90.0 2.0 4.0\n"
       b"b.jpg 465133.0 5246799.0 511.0\nc.jpg 465143.0 5246809.0\n")
POINT_CSV = b"# id X Y Z sigma\nA 5432120.001 321080.002 402.003 0.01\nB 5432130.5 321110.25 401.0 0.02\n"


OPK_CSV = (b"filename,x,y,z,omega,phi,kappa\n"
           b"a_0182,-55094.504,-3727407.037,5258.308,-0.349,0.298,-179.087\n"
           b"a_0184,-57710.435,-3727433.893,5256.765,0.27,-0.282,-179.028\n")
OPK_SPACES = (b"'filename' 'x' 'y' 'z' 'omega' 'phi' 'kappa' 'camera'\n"
              b"'100_0142' 292710.217 2731048.771 186.446 28.831 0.94 1.782 'dji 5472 3648'\n")


def _interchange_readers():
    from engine.io.bal import read_bal
    from engine.io.bundler import read_bundler
    from engine.io.colmap_text import read_colmap_text
    from engine.io.control import read_control_file
    from engine.io.odm import geo_txt_to_project, read_geo_txt, read_gcp_list, read_point_csv
    from engine.io.opk_csv import read_opk_csv

    def geo(path):
        g = read_geo_txt(path)
        return g, geo_txt_to_project(g)

    def bal(path):
        from engine.io.bal import bal_to_project
        p = read_bal(path)
        return p, bal_to_project(p)[0]

    return {
        "bal": (_file_reader(BAL, bal, "p.txt"), True, 1.0),
        "bal_bz2": (_file_reader(__import__("bz2").compress(BAL), read_bal, "p.txt.bz2"), False, 0.3),
        "bundler": (_file_reader(BUNDLER, lambda p: read_bundler(p, return_extras=True), "bundle.out"), True, 1.0),
        "colmap_text": (_folder_reader(COLMAP, read_colmap_text), True, 1.0),
        "gcp_list": (_file_reader(GCP, read_gcp_list, "gcp_list.txt"), True, 1.0),
        "gcp_list_wgs84": (_file_reader(GCP_WGS84, read_gcp_list, "gcp_list.txt"), True, 0.5),
        "geo_txt": (_file_reader(GEO, geo, "geo.txt"), True, 1.0),
        "point_csv": (_file_reader(POINT_CSV, read_point_csv, "pts.txt"), True, 0.5),
        "control_gcp": (_file_reader(GCP, read_control_file, "control.txt"), True, 0.5),
        "opk_csv": (_file_reader(OPK_CSV, read_opk_csv, "ext.csv"), True, 0.5),
        "opk_csv_spaces": (_file_reader(OPK_SPACES, read_opk_csv, "ext.txt"), True, 0.3),
    }


def _ply_seeds(tmp):
    from engine.io.ply import write_mesh_ply, write_ply
    from engine.pointcloud import PointCloud

    rng = np.random.default_rng(3)
    xyz = rng.normal(size=(6, 3))
    cloud = PointCloud(xyz, rng.integers(0, 255, (6, 3)).astype(np.uint8), rng.normal(size=(6, 3)))
    seeds = {}
    for name, binary in (("ascii", False), ("binary", True)):
        p = os.path.join(tmp, f"c_{name}.ply")
        write_ply(p, cloud, binary=binary)
        seeds[f"cloud_{name}"] = open(p, "rb").read()
        p = os.path.join(tmp, f"m_{name}.ply")
        write_mesh_ply(p, xyz, np.array([[0, 1, 2], [2, 3, 4], [3, 4, 5]]), binary=binary)
        seeds[f"mesh_{name}"] = open(p, "rb").read()
    return seeds


def _binary_readers(tmp):
    from engine.io.ply import read_mesh_ply, read_ply
    from engine.io.raster import read_geotiff, read_image, write_geotiff
    from engine.io.exif import read_exif
    from engine.io.jsonio import read_json
    from engine.io.sidecar import read_origin_sidecar, write_origin_sidecar
    from engine.project import Image, Project
    from engine.geometry.camera import Camera
    from engine.workflows.photos import Photos
    from PIL import Image as PILImage

    os.makedirs(tmp, exist_ok=True)
    ply = _ply_seeds(tmp)
    readers = {}
    for name, data in ply.items():
        read = read_mesh_ply if name.startswith("mesh") else read_ply
        readers[f"ply_{name}"] = (_file_reader(data, read, "x.ply"), name.endswith("ascii"), 1.0)

    z = np.arange(48, dtype=np.float32).reshape(6, 8) + 100.0
    for name, kw in (("geotiff_strips", {}), ("geotiff_tiles", {"tile": 16})):
        p = os.path.join(tmp, f"{name}.tif")
        zz = np.tile(z, (3, 3)) if kw else z
        write_geotiff(p, zz, 500000.0, 4100000.0, 0.5, 0.5, epsg=32633, nodata=-9999.0, world_file=False,
                      prj=False, **kw)
        data = open(p, "rb").read()
        readers[name] = (_file_reader(data, lambda q: read_geotiff(q), "dem.tif"), False, 0.5)
    readers["geotiff_dem"] = (_file_reader(data, lambda q: read_geotiff(q, as_dem=True), "dem.tif"), False, 0.5)

    img = (np.arange(12 * 16 * 3) % 251).astype(np.uint8).reshape(12, 16, 3)
    exif = PILImage.Exif()
    exif[0x010F], exif[0x0110] = "Maker", "Model"
    ifd = exif.get_ifd(0x8769)
    ifd[0x920A], ifd[0xA405] = 4.5, 24
    gps = exif.get_ifd(0x8825)
    gps[1], gps[2], gps[3], gps[4], gps[5], gps[6] = "N", (47.0, 22.0, 37.5), "E", (8.0, 32.0, 35.6), 0, 420.5
    buf = os.path.join(tmp, "e.jpg")
    PILImage.fromarray(img).save(buf, exif=exif)
    jpeg = open(buf, "rb").read()
    readers["exif"] = (_file_reader(jpeg, read_exif, "photo.jpg"), False, 0.7)
    readers["image"] = (_file_reader(jpeg, read_image, "photo.jpg"), False, 0.5)
    PILImage.fromarray(img).save(os.path.join(tmp, "p.png"))
    png = open(os.path.join(tmp, "p.png"), "rb").read()

    prj = Project()
    prj.cameras["C"] = Camera("C", 16, 12, 20.0, 8.0, 6.0)

    def photo(path):
        prj.images["I"] = Image("I", "C", path)
        return Photos(prj, cache_bytes=0).rgb("I")

    readers["photo"] = (_file_reader(png, photo, "photo.png"), False, 0.7)

    from engine.io.masks import read_mask
    for name, arr in (("mask_grey", np.where(img[..., 0] > 120, 255, 0).astype(np.uint8)),
                      ("mask_rgba", np.dstack([img, np.full(img.shape[:2], 200, np.uint8)]))):
        PILImage.fromarray(arr).save(os.path.join(tmp, f"{name}.png"))
        readers[name] = (_file_reader(open(os.path.join(tmp, f"{name}.png"), "rb").read(),
                                      lambda q: read_mask(q, shape=(12, 16)), "IMG.JPG.mask.png"), False, 0.5)

    model = os.path.join(tmp, "m.obj")
    write_origin_sidecar(model, [500000.0, 4100000.0, 300.0], files=["m.mtl"], extra={"note": "x"})
    side = open(model + ".json", "rb").read()
    readers["sidecar"] = (_file_reader(side, read_origin_sidecar, "model.obj.json"), True, 1.0)
    readers["json"] = (_file_reader(json.dumps({"a": [1, 2.5, {"b": "c"}], "n": -3e5}).encode(), read_json,
                                    "x.json"), True, 0.5)
    return readers


#: real files of ../shared/data used as further seeds when present (reader, relative path,
#: text?, weight); absent ones skip
DATA_SEEDS = {
    "data_bal": ("bal", "bal_problems/gtsam_subsets/dubrovnik-3-7-pre.txt", True, 0.3),
    "data_gcp_odm": ("gcp_list", "odm_test_data_drone_gcp/gcp_list.txt", True, 0.3),
    "data_gcp_opensfm": ("gcp_list", "opensfm_berlin/gcp_list_legacy_04ac8afd.txt", True, 0.3),
    "data_bundler": ("bundler", "gtsam_balbianello/Balbianello.out", True, 0.05),
    "data_exif": ("exif", "odm_test_data_drone_gcp/images/DJI_0068.JPG", False, 0.05),
}


def _data_readers():
    from conftest import DATA
    from engine.io.bal import read_bal
    from engine.io.bundler import read_bundler
    from engine.io.exif import read_exif
    from engine.io.odm import read_gcp_list

    read = {"bal": read_bal, "gcp_list": read_gcp_list, "bundler": read_bundler, "exif": read_exif}
    out = {}
    for name, (kind, rel, text, weight) in DATA_SEEDS.items():
        path = DATA / rel
        if path.is_file():
            out[name] = (_file_reader(path.read_bytes(), read[kind], path.name), text, weight)
    return out


@pytest.fixture(scope="module")
def readers(tmp_path_factory):
    out = {}
    out.update(_project_readers())
    out.update(_interchange_readers())
    out.update(_binary_readers(str(tmp_path_factory.mktemp("seeds"))))
    out.update(_data_readers())
    return out


READER_NAMES = ["project", "point_list", "point_list_2d", "observations", "bal", "bal_bz2", "bundler",
                "colmap_text", "gcp_list", "gcp_list_wgs84", "geo_txt", "point_csv", "control_gcp", "opk_csv", "opk_csv_spaces",
                "ply_cloud_ascii", "ply_cloud_binary", "ply_mesh_ascii", "ply_mesh_binary", "geotiff_strips",
                "geotiff_tiles", "geotiff_dem", "exif", "image", "photo", "mask_grey", "mask_rgba", "sidecar", "json",
                *(pytest.param(n, marks=pytest.mark.data) for n in DATA_SEEDS)]


class Hang(Exception):
    """Raised by the watchdog in a case that ran longer than CASE_SECONDS."""


def _alarm(signum, frame):
    raise Hang(f"case ran longer than {CASE_SECONDS} s")


@pytest.mark.fuzz
@pytest.mark.parametrize("name", READER_NAMES)
def test_reader_raises_only_input_error(name, readers, tmp_path):
    if name not in readers:
        pytest.skip(f"seed of {name} not present (../shared/data)")
    run, text, weight = readers[name]
    n = max(1, int(int(os.environ.get("PGLAB_FUZZ_N", DEFAULT_N)) * weight))
    base = zlib.crc32(name.encode()) + int(os.environ.get("PGLAB_FUZZ_SEED", 0))
    previous = signal.signal(signal.SIGALRM, _alarm)
    accepted = 0
    try:
        for case in range(n):
            rng = random.Random(base + case)
            folder = str(tmp_path / "case")
            signal.setitimer(signal.ITIMER_REAL, CASE_SECONDS)
            try:
                result = run(folder, rng, text)
            except InputError:
                continue
            except Hang:
                pytest.fail(f"{name} case {case}: no result after {CASE_SECONDS} s")
            except Exception as e:  # noqa: BLE001 - the point of the test
                pytest.fail(f"{name} case {case}: {type(e).__name__}: {e}"[:2000])
            finally:
                signal.setitimer(signal.ITIMER_REAL, 0)
            check_result(name, result)
            accepted += 1
    finally:
        signal.setitimer(signal.ITIMER_REAL, 0)
        signal.signal(signal.SIGALRM, previous)
    # the seeds are valid: some mutations (e.g. of a comment) leave a readable input
    if not name.endswith("bz2"):  # every change of a compressed stream breaks its checksum
        assert accepted >= 1 or n < 50, f"{name}: no mutated input was readable (is the seed valid?)"


@pytest.mark.parametrize("name", READER_NAMES)
def test_seed_is_valid(name, readers, tmp_path):
    """Unmutated, each seed reads (so that the fuzz cases start from a valid input)."""
    if name not in readers:
        pytest.skip(f"seed of {name} not present (../shared/data)")
    run, text, _ = readers[name]

    class Same(random.Random):
        def randint(self, a, b):
            return 0  # no mutation round

    check_result(name, run(str(tmp_path / "seed"), Same(0), text))
