"""The reader limits of engine.io.limits: each example of issue 13 (R1) is an InputError naming
its field, and the limits themselves behave as docs/project_format.md ("Limits") states."""
from __future__ import annotations

import bz2
import os
import struct
import zlib

import numpy as np
import pytest

from engine.errors import InputError
from engine.io import limits

CAMERAS = "camera,width,height,f,cx,cy\nC1,600,400,500,300,200\n"
IMAGES = "image,camera,X0,Y0,Z0,omega,phi,kappa\nI1,C1,10,20,30,1.5,-2.25,90\n"


def field_of(call, *args, **kw):
    """The field of the InputError that ``call(*args, **kw)`` raises."""
    with pytest.raises(InputError) as e:
        call(*args, **kw)
    return e.value.field


def project(tmp_path, **files):
    """A project folder: cameras.csv and images.csv plus ``files`` (name without .csv → text)."""
    d = tmp_path / f"p{len(list(tmp_path.glob('p*')))}"   # a new folder per call
    d.mkdir()
    texts = {"cameras": CAMERAS, "images": IMAGES, **files}
    for name, text in texts.items():
        (d / f"{name}.csv").write_text(text)
    return d


def read(tmp_path, **files):
    from engine.io.project_csv import read_project
    return read_project(project(tmp_path, **files))


# ================================================================================ limits
def test_number_texts():
    assert limits.parse_float("f", 1, "x", "1e-999") == 0.0
    assert limits.parse_float("f", 1, "x", "-0") == 0.0
    assert not limits.is_number_text("1e-1000")          # 4 exponent digits
    assert not limits.is_number_text("1" * 65)           # 65 characters
    assert limits.is_number_text("1" * 64)
    assert "longer than 64" in limits.number_problem("9" * 5000)
    assert "exponent" in limits.number_problem("1e-100000000")
    assert limits.number_problem("nan") == "'nan' is not a finite number"
    assert limits.number_problem("abc") == "'abc' is not a number"


def test_bounded_decompression(tmp_path):
    bomb = bz2.compress(b"0" * (1 << 20))
    assert limits.decompress_bounded("b", bomb, 1 << 20) == b"0" * (1 << 20)
    with pytest.raises(InputError, match="decompresses to more than"):
        limits.decompress_bounded("b", bomb, 1000)
    with pytest.raises(InputError, match="corrupt bzip2"):
        limits.decompress_bounded("b", bomb[:-5], 1 << 21)
    assert limits.decompress_bounded("b", b"plain", 10) == b"plain"


def test_size_limit_per_kind(tmp_path, monkeypatch):
    monkeypatch.setitem(limits.MAX_BYTES, "csv", 100)
    d = project(tmp_path, points="point,X,Y,Z\n" + "P,1,2,3\n" * 20)
    from engine.io.project_csv import read_project
    with pytest.raises(InputError) as e:
        read_project(d)
    assert (e.value.file, e.value.field) == (str(d / "points.csv"), "file")
    assert "larger than the limit of 100 bytes" in e.value.problem


# ================================================================================ project folder
def test_angle_with_a_huge_exponent(tmp_path):
    # exact decimal conversion would build 10**(10**8): refused at once
    assert field_of(read, tmp_path, images=IMAGES.replace("1.5", "1e-100000000")) == "omega"


def test_5000_digit_number(tmp_path):
    assert field_of(read, tmp_path, cameras=CAMERAS.replace(",500,", f",{'5' * 5000},")) == "f"


@pytest.mark.skipif(not hasattr(os, "mkfifo"), reason="no FIFOs on this system")
def test_fifo_is_refused(tmp_path):
    d = project(tmp_path)
    os.mkfifo(d / "points.csv")
    from engine.io.project_csv import read_project
    with pytest.raises(InputError) as e:   # would block in open()
        read_project(d)
    assert (e.value.file, e.value.field) == (str(d / "points.csv"), "file")


@pytest.mark.skipif(not hasattr(os, "mkfifo"), reason="no FIFOs on this system")
def test_control_file_fifo_is_not_opened(tmp_path):
    from engine.io.control import read_control_file
    os.mkfifo(tmp_path / "gcp.txt")                 # telling a gcp list from a point list opened it
    assert field_of(read_control_file, tmp_path / "gcp.txt") == "file"


@pytest.mark.skipif(not os.path.exists("/dev/zero"), reason="no /dev/zero")
def test_device_is_refused(tmp_path):
    d = project(tmp_path)
    os.symlink("/dev/zero", d / "points.csv")
    from engine.io.project_csv import read_project
    assert field_of(read_project, d) == "file"


def test_directory_is_refused(tmp_path):
    d = project(tmp_path)
    os.mkdir(d / "observations.csv")
    from engine.io.project_csv import read_project
    assert field_of(read_project, d) == "file"


@pytest.mark.parametrize("file, text, field", [
    ("images", IMAGES.replace("10,20,30", "nan,20,30"), "X0"),
    ("images", IMAGES.replace("10,20,30", "1.5e8,20,30"), "X0"),            # |X| ≤ 1e8 m
    ("images", IMAGES.replace("90\n", "2e4\n"), "kappa"),                    # |angle| ≤ 1e4°
    ("points", "point,X,Y,Z\nP,1e9,2,3\n", "X"),
    ("points", "point,X,Y,Z,sX,sY,sZ,role\nP,1,2,3,1e-12,0.01,0.01,control\n", "sX"),   # σ floor 1e-9 m
    ("points", "point,X,Y,Z,sX,sY,sZ,role\nP,1,2,3,inf,0.01,0.01,control\n", "sX"),
    ("cameras", CAMERAS.replace("600,400", "0,400"), "width"),
    ("cameras", CAMERAS.replace("600,400", "600,1000001"), "height"),        # sides in [1, 1e6]
    ("cameras", CAMERAS.replace(",500,", ",600001,"), "f"),                  # f ≤ 1e3·max(W, H)
    ("cameras", CAMERAS.replace(",300,", ",6001,"), "cx"),                   # |cx| ≤ 10·W
    ("cameras", CAMERAS.replace(",200\n", ",-4001\n"), "cy"),
    ("cameras", "camera,width,height,f,cx,cy,k1\nC1,600,400,500,300,200,1e4\n", "k1"),  # |k| ≤ 1e3
    ("cameras", "camera,width,height,f,cx,cy,b1\nC1,600,400,500,300,200,1e9\n", "b1"),
])
def test_values_out_of_range(tmp_path, file, text, field):
    assert field_of(read, tmp_path, **{file: text}) == field


@pytest.mark.parametrize("header, row, field", [
    ("x,y,sx,sy", "10,20,1e-7,1", "sx"),          # pixel σ floor 1e-6 px
    ("x,y,sx,sy", "10,20,1,2e6", "sy"),           # pixel σ ceiling 1e6 px
    ("x,y", "-301,20", "x"),                      # u, v within [-m, W + m], m = 0.5·max(W, H)
    ("x,y", "10,701", "y"),
    ("x,y", "1e308,20", "x"),
])
def test_observations(tmp_path, header, row, field):
    obs = f"image,point,{header}\nI1,P,{row}\n"
    assert field_of(read, tmp_path, observations=obs) == field


def test_margin_accepts_points_just_outside(tmp_path):
    prj = read(tmp_path, observations="image,point,x,y\nI1,P,-300,700\n")
    assert prj.observations[0].uv.tolist() == [-300.0, 700.0]


def test_image_and_distance_sigmas(tmp_path):
    imgs = "image,camera,X0,Y0,Z0,omega,phi,kappa,somega,sphi,skappa\nI1,C1,1,2,3,0,0,0,1e-10,1,1\n"
    assert field_of(read, tmp_path, images=imgs) == "somega"             # angle σ floor 1e-9°
    dist = "point1,point2,distance,sigma\nA,B,10,1e-10\n"
    pts = "point,X,Y,Z\nA,0,0,0\nB,10,0,0\n"
    assert field_of(read, tmp_path, points=pts, distances=dist) == "sigma"  # metre σ floor 1e-9 m
    # 0 keeps its meaning "fixed" where the format gives it one
    ok = read(tmp_path, points="point,X,Y,Z,sX,sY,sZ,role\nP,1,2,3,0,0,0,control\n")
    assert ok.points["P"].sigma.tolist() == [0.0, 0.0, 0.0]


def test_point_list_limits(tmp_path):
    from engine.io.project_csv import read_point_list
    f = tmp_path / "l.csv"
    f.write_text("a,1,2,3,1e-12\n")
    assert field_of(read_point_list, f, 3) == "sigma"
    f.write_text("a,1,2,2e8\n")
    assert field_of(read_point_list, f, 3) == "Z"


# ================================================================================ ODM
def test_gcp_easting_1e308_is_refused(tmp_path):
    from engine.io.odm import read_gcp_list
    f = tmp_path / "gcp_list.txt"
    f.write_text("WGS84 UTM 17N\n1e308 4603349.014 400 1229.676 514.215 a.jpg P\n")
    assert field_of(read_gcp_list, f) == "geo_x"       # was a NaN control point after conversion


@pytest.mark.parametrize("line, field", [
    ("274914.7 10000000.5 400 10 10 a.jpg P", "geo_y"),     # UTM northing ≤ 1e7
    ("-5 4603349.0 400 10 10 a.jpg P", "geo_x"),            # UTM easting ≥ 0
    ("274914.7 4603349.0 2e5 10 10 a.jpg P", "geo_z"),      # |height| ≤ 1e5 m
    ("274914.7 4603349.0 400 2e6 10 a.jpg P", "im_x"),      # |pixel| ≤ 1e6
])
def test_gcp_domains(tmp_path, line, field):
    from engine.io.odm import read_gcp_list
    f = tmp_path / "gcp_list.txt"
    f.write_text(f"EPSG:32617\n{line}\n")
    assert field_of(read_gcp_list, f) == field


def test_gcp_projection_with_a_5000_digit_zone(tmp_path):
    from engine.io.odm import read_gcp_list
    f = tmp_path / "gcp_list.txt"
    f.write_text(f"WGS84 UTM {'3' * 5000}N\n")
    assert field_of(read_gcp_list, f) == "projection"


def test_geo_txt_with_only_its_projection_line(tmp_path):
    from engine.io.odm import read_geo_txt
    f = tmp_path / "geo.txt"
    f.write_text("EPSG:4326\n")
    assert field_of(read_geo_txt, f) == "image_name"   # was a ValueError from geo_txt_to_project


def test_geo_txt_latitude(tmp_path):
    from engine.io.odm import read_geo_txt
    f = tmp_path / "geo.txt"
    f.write_text("EPSG:4326\na.jpg 8.5 91 400\n")
    assert field_of(read_geo_txt, f) == "geo_y"


# ================================================================================ BAL, Bundler, COLMAP
BUNDLE = ("# Bundle file v0.3\n1 1\n500 0 0\n1 0 0\n0 1 0\n0 0 1\n0 0 -10\n"
          "0.1 0.2 1\n255 0 0\n1 0 5 -12.5 33.25\n")


def test_bundler_huge_coordinate(tmp_path):
    from engine.io.bundler import read_bundler
    f = tmp_path / "b.out"
    f.write_text(BUNDLE.replace("-12.5", "1e300"))   # was a camera width of -9.2e18
    assert field_of(read_bundler, f) == "point 0 view 1 x"


BAL = "1 1 1\n0 0 -12.5 33.25\n0 0 0\n0 0 -10\n500 0 0\n0.1 0.2 1\n"


@pytest.mark.parametrize("fmt, old, new, field", [
    ("bundler", "\n1 1\n", f"\n1 {10 ** 10}\n", "num_points"),       # counts ≤ 1e9
    ("bundler", "500 0 0", "1e12 0 0", "camera 0 f"),
    ("bundler", "0 0 -10", "0 0 -1e9", "camera 0 t tz"),
    ("bundler", "0.1 0.2 1\n", "0.1 2e8 1\n", "point 0 Y"),
    ("bal", "1 1 1\n", f"1 1 {10 ** 12}\n", "num_observations"),
    ("bal", "-12.5", "1e300", "x"),
    ("bal", "500 0 0", "0 0 0", "camera 0 f"),
    ("bal", "0.1 0.2 1", "0.1 0.2 1e9", "point 0 Z"),
])
def test_bundle_file_ranges(tmp_path, fmt, old, new, field):
    from engine.io.bal import read_bal
    from engine.io.bundler import read_bundler
    f = tmp_path / "b.txt"
    f.write_text({"bundler": BUNDLE, "bal": BAL}[fmt].replace(old, new))
    assert field_of({"bundler": read_bundler, "bal": read_bal}[fmt], f) == field


def test_bal_decompression_bomb(tmp_path, monkeypatch):
    from engine.io.bal import read_bal
    f = tmp_path / "p.txt.bz2"
    f.write_bytes(bz2.compress(BAL.encode() + b"\n" * 100_000))
    monkeypatch.setitem(limits.MAX_BYTES, "bundle", 50_000)
    assert field_of(read_bal, f) == "file"


def _colmap(tmp_path, cameras="1 PINHOLE 600 400 500 500 300 200\n",
            images="1 1 0 0 0 0 0 10 1 a.jpg\n100 200 -1\n", points=""):
    d = tmp_path / "colmap"
    d.mkdir(exist_ok=True)
    (d / "cameras.txt").write_text(cameras)
    (d / "images.txt").write_text(images)
    (d / "points3D.txt").write_text(points)
    return d


@pytest.mark.parametrize("kw, field", [
    ({"cameras": "1 PINHOLE 0 400 500 500 300 200\n"}, "WIDTH"),
    ({"cameras": "1 PINHOLE 600 400 500 1e9 300 200\n"}, "fy"),
    ({"cameras": "1 PINHOLE 600 400 500 500 1e9 200\n"}, "cx"),
    ({"images": "1 1 0 0 0 0 0 1e9 1 a.jpg\n100 200 -1\n"}, "TZ"),
    ({"images": "1 1 0 0 0 0 0 10 1 a.jpg\n1e6 200 -1\n"}, "X"),
])
def test_colmap_ranges(tmp_path, kw, field):
    from engine.io.colmap_text import read_colmap_text
    assert field_of(read_colmap_text, _colmap(tmp_path, **kw)) == field


# ================================================================================ PLY
PLY_ASCII = ("ply\nformat ascii 1.0\nelement vertex 3\nproperty float x\nproperty float y\nproperty float z\n"
             "element face 1\nproperty list uchar int vertex_indices\nend_header\n0 0 0\n1 0 0\n0 1 0\n")


def _ply(tmp_path, data: bytes):
    p = tmp_path / "m.ply"
    p.write_bytes(data)
    return p


def _binary_mesh(count_type="uchar", count=3, indices=(0, 1, 2), n_vertices=3):
    head = (f"ply\nformat binary_little_endian 1.0\nelement vertex {n_vertices}\nproperty float x\n"
            f"property float y\nproperty float z\nelement face 1\nproperty list {count_type} int vertex_indices\n"
            "end_header\n").encode()
    code = {"uchar": "<B", "uint": "<I", "int": "<i"}[count_type]
    return head + np.zeros((3, 3), "<f4").tobytes() + struct.pack(code, count) + np.array(indices, "<i4").tobytes()


def test_ply_face_index_1e30(tmp_path):
    from engine.io.ply import read_mesh_ply
    assert field_of(read_mesh_ply, _ply(tmp_path, (PLY_ASCII + "3 0 1 1e30\n").encode())) == "face[0].vertex_indices"


def test_ply_list_count_0xffffffff(tmp_path):
    from engine.io.ply import read_mesh_ply
    p = _ply(tmp_path, _binary_mesh("uint", 0xFFFFFFFF))
    assert field_of(read_mesh_ply, p) == "face[0].vertex_indices"


def test_ply_list_count_minus_1(tmp_path):
    from engine.io.ply import read_mesh_ply
    p = _ply(tmp_path, _binary_mesh("int", -1))
    assert field_of(read_mesh_ply, p) == "face[0].vertex_indices"


def test_ply_index_out_of_range(tmp_path):
    from engine.io.ply import read_mesh_ply
    assert field_of(read_mesh_ply, _ply(tmp_path, _binary_mesh(indices=(0, 1, 3)))) == "face[0].vertex_indices"
    assert field_of(read_mesh_ply, _ply(tmp_path, (PLY_ASCII + "3 0 1 -1\n").encode())) == "face[0].vertex_indices"


def test_ply_truncated_binary_body(tmp_path):
    from engine.io.ply import read_mesh_ply
    assert field_of(read_mesh_ply, _ply(tmp_path, _binary_mesh()[:-20])) == "vertex"


def test_ply_huge_declared_count(tmp_path):
    from engine.io.ply import read_ply
    data = _binary_mesh().replace(b"element vertex 3", b"element vertex 900000000")
    assert field_of(read_ply, _ply(tmp_path, data)) == "vertex"
    data = _binary_mesh().replace(b"element vertex 3", b"element vertex " + b"9" * 4000)
    assert field_of(read_ply, _ply(tmp_path, data)) == "element"       # no int() of 4000 digits
    data = _binary_mesh().replace(b"element vertex 3", b"element vertex " + b"9" * 5000)
    assert field_of(read_ply, _ply(tmp_path, data)) == "header"        # a header line > 4096 bytes


# ================================================================================ GeoTIFF
def _tiff(tmp_path, data=None, scale=(0.5, 0.5, 0.0), tie=(0, 0, 0, 500000.0, 4100000.0, 0.0), **kw):
    import tifffile
    data = np.arange(64, dtype=np.float32).reshape(8, 8) if data is None else data
    tags = [(33550, 12, len(scale), tuple(scale), False), (33922, 12, len(tie), tuple(tie), False)]
    tags += kw.pop("extratags", [])
    p = tmp_path / "d.tif"
    tifffile.imwrite(p, data, extratags=tags, **kw)
    return p


def test_geotiff_truncated_and_corrupt_tiles(tmp_path):
    import tifffile
    from engine.io.raster import read_geotiff
    z = np.random.default_rng(1).normal(size=(64, 64)).astype(np.float32)
    p = _tiff(tmp_path, z, tile=(16, 16), compression="zlib")
    raw = bytearray(p.read_bytes())
    with tifffile.TiffFile(p) as t:
        off, n = t.pages[0].dataoffsets[1], t.pages[0].databytecounts[1]
    raw[off + 2: off + n] = bytes(n - 2)                     # a corrupt deflate tile
    (tmp_path / "c.tif").write_bytes(bytes(raw))
    assert field_of(read_geotiff, tmp_path / "c.tif") == "file"
    (tmp_path / "t.tif").write_bytes(p.read_bytes()[:off + n // 2])   # truncated tiles
    assert field_of(read_geotiff, tmp_path / "t.tif") == "file"


def test_geotiff_bad_predictor(tmp_path):
    import tifffile
    from engine.io.raster import read_geotiff
    p = _tiff(tmp_path, compression="zlib", predictor=True)
    raw = bytearray(p.read_bytes())
    with tifffile.TiffFile(p) as t:
        off = t.pages[0].tags[317].valueoffset
    raw[off:off + 2] = struct.pack("<H", 7)                  # no such predictor
    p.write_bytes(bytes(raw))
    assert field_of(read_geotiff, p) == "file"


def test_geotiff_three_value_tie_point(tmp_path):
    from engine.io.raster import read_geotiff
    assert field_of(read_geotiff, _tiff(tmp_path, tie=(0, 0, 0))) == "ModelTiepointTag"


@pytest.mark.parametrize("scale", [(float("nan"), 0.5, 0.0), (0.0, 0.5, 0.0), (0.5, -1.0, 0.0)])
def test_geotiff_pixel_size(tmp_path, scale):
    from engine.io.raster import read_geotiff
    assert field_of(read_geotiff, _tiff(tmp_path, scale=scale)) == "ModelPixelScaleTag"


def test_geotiff_short_geokey_directory(tmp_path):
    from engine.io.raster import read_geotiff
    p = _tiff(tmp_path, extratags=[(34735, 3, 8, (1, 1, 0, 3, 1024, 0, 1, 1), False)])
    assert field_of(read_geotiff, p) == "GeoKeyDirectoryTag"


def test_geotiff_non_ascii_geoascii(tmp_path):
    import tifffile
    from engine.io.raster import read_geotiff
    keys = (1, 1, 0, 1, 1026, 34737, 12, 0)
    p = _tiff(tmp_path, extratags=[(34735, 3, 8, keys, False), (34737, 2, 0, "Lo25 citatio|", False)])
    raw = bytearray(p.read_bytes())
    with tifffile.TiffFile(p) as t:
        off = t.pages[0].tags[34737].valueoffset
    raw[off + 4] = 0xE9                                      # "Lo25é…": not ASCII, never copied out
    p.write_bytes(bytes(raw))
    assert field_of(read_geotiff, p) == "GeoAsciiParamsTag"


@pytest.mark.parametrize("data", [np.zeros((4, 4), np.complex64), np.zeros((4, 4), bool),
                                  np.zeros((4, 4, 3), np.uint16)])
def test_geotiff_dem_must_be_one_real_band(tmp_path, data):
    from engine.io.raster import read_geotiff
    kw = {"photometric": "rgb"} if data.ndim == 3 else {}
    assert field_of(read_geotiff, _tiff(tmp_path, data, **kw), as_dem=True) == "file"


def test_geotiff_dem_heights_beyond_1e8(tmp_path):
    from engine.io.raster import read_geotiff
    z = np.full((4, 4), 100.0, np.float32)
    z[1, 2] = -3.4e38                                         # undeclared no-data value
    assert field_of(read_geotiff, _tiff(tmp_path, z), as_dem=True) == "file"


# ================================================================================ photos, EXIF, JSON
def _png_header(width, height):
    ihdr = struct.pack(">IIBBBBB", width, height, 8, 2, 0, 0, 0)
    chunk = b"IHDR" + ihdr
    return b"\x89PNG\r\n\x1a\n" + struct.pack(">I", 13) + chunk + struct.pack(">I", zlib.crc32(chunk))


@pytest.mark.parametrize("content", [b"", b"not an image at all\n", None, "bomb"])
def test_unreadable_photos(tmp_path, content):
    from PIL import Image as PILImage
    from engine.geometry.camera import Camera
    from engine.project import Image, Project
    from engine.workflows.photos import Photos
    p = tmp_path / "a.png"
    if content is None:          # a truncated PNG
        PILImage.fromarray(np.zeros((40, 40, 3), np.uint8) + 7).save(p)
        p.write_bytes(p.read_bytes()[:60])
    elif content == "bomb":      # an absurd size announced by a tiny file
        p.write_bytes(_png_header(100_000, 100_000))
    else:
        p.write_bytes(content)
    prj = Project()
    prj.cameras["C"] = Camera("C", 40, 40, 50.0, 20.0, 20.0)
    prj.images["I"] = Image("I", "C", str(p))
    with pytest.raises(InputError) as e:
        Photos(prj).rgb("I")
    assert (e.value.file, e.value.field) == (str(p), "file")


def test_exif_of_a_text_file(tmp_path):
    from engine.io.exif import read_exif
    p = tmp_path / "a.jpg"
    p.write_text("hello")
    assert field_of(read_exif, p) == "file"


def test_json_limits(tmp_path):
    from engine.io.jsonio import read_json
    from engine.io.sidecar import read_origin_sidecar, write_origin_sidecar
    p = tmp_path / "x.json"
    p.write_text("[" * 10_000 + "]" * 10_000)
    assert field_of(read_json, p) == "json"
    p.write_text("9" * 5000)
    assert field_of(read_json, p) == "json"
    p.write_text('{"a": NaN}')
    assert field_of(read_json, p) == "json"
    write_origin_sidecar(tmp_path / "m.obj", [1.0, 2.0, 3.0])
    s = tmp_path / "m.obj.json"
    s.write_text(s.read_text().replace("1.0", "1e300", 1))
    assert field_of(read_origin_sidecar, s) == "origin"
