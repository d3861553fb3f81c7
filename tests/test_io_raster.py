"""GeoTIFF / world file / .prj / PNG preview I/O (engine.io.raster)."""
import os

import numpy as np
import pytest

from engine.geometry.collinearity import DEM
from engine.errors import InputError
from helpers import required_dir
from engine.io.raster import (GeoRef, read_geotiff, read_image, write_geotiff, write_png_preview, wkt_for,
                              world_file_text)



@pytest.fixture
def orthority(data_dir):
    """The orthority NGI / ODM test data (skips when absent)."""
    return required_dir(data_dir / "orthority_ngi_odm_testdata")


def test_round_trip_dem_epsg(tmp_path):
    rng = np.random.default_rng(1)
    z = rng.normal(300.0, 20.0, (37, 53)).astype(np.float32)
    z[3, 4] = np.nan
    p = tmp_path / "dem.tif"
    files = write_geotiff(p, z, 500000.25, 5400000.75, 0.5, 0.25, epsg=32633, nodata=float("nan"))
    assert [os.path.basename(f) for f in files] == ["dem.tif", "dem.tfw", "dem.prj"]
    dem, g = read_geotiff(p)
    assert isinstance(dem, DEM)
    np.testing.assert_array_equal(dem.z, z)
    assert (dem.x_min, dem.y_max, dem.dx, dem.dy) == (500000.25, 5400000.75, 0.5, 0.25)
    assert g.epsg == 32633 and g.pixel_is_area and np.isnan(g.nodata)
    assert "UTM_Zone_33N" in g.wkt and "Central_Meridian\",15.0" in g.wkt
    # world file: pixel size, rotation terms, centre of the upper-left pixel
    vals = [float(s) for s in open(tmp_path / "dem.tfw").read().split()]
    assert vals == [0.5, 0.0, 0.0, -0.25, 500000.5, 5400000.625]


def test_round_trip_rgb_uint16_tiled_stream(tmp_path):
    rng = np.random.default_rng(2)
    a = rng.integers(0, 65535, (300, 410, 3), dtype=np.uint16)
    tiles = (a[r:r + 128, c:c + 128] for r in range(0, 300, 128) for c in range(0, 410, 128))
    p = tmp_path / "o.tif"
    write_geotiff(p, tiles, 10.0, 20.0, 2.0, 2.0, epsg=4326, nodata=0, shape=a.shape, dtype=a.dtype, tile=128)
    b, g = read_geotiff(p)
    np.testing.assert_array_equal(b, a)
    assert g.epsg == 4326 and g.nodata == 0.0 and g.x_min == 10.0 and g.y_max == 20.0


def test_pixel_is_point_converted_to_corner(tmp_path):
    import tifffile
    p = tmp_path / "pt.tif"
    keys = (1, 1, 0, 3, 1024, 0, 1, 1, 1025, 0, 1, 2, 3072, 0, 1, 32632)
    tifffile.imwrite(p, np.zeros((4, 5), np.float32), extratags=[
        (33550, "d", 3, (2.0, 3.0, 0.0)), (33922, "d", 6, (0, 0, 0, 100.0, 200.0, 0)), (34735, "H", 16, keys)])
    dem, g = read_geotiff(p)
    assert not g.pixel_is_area
    assert (dem.x_min, dem.y_max) == (99.0, 201.5)  # tie point = centre of pixel (0, 0)


def test_copy_geokeys_keeps_user_defined_crs(tmp_path, orthority):
    dem, g = read_geotiff(orthority / "ngi" / "dem.tif")
    assert dem.z.shape == (508, 327) and (dem.dx, dem.dy) == (24.0, 24.0)
    assert (dem.x_min, dem.y_max) == (-60454.0, -3723500.0)
    assert g.epsg is None and g.citation.startswith("Lo25")
    assert 148.0 < np.nanmin(dem.z) < np.nanmax(dem.z) < 782.0
    # user-defined transverse Mercator → WKT from the GeoKeys (central meridian 25°, k0 = 1)
    assert 'PROJECTION["Transverse_Mercator"]' in g.wkt and 'Central_Meridian",25.0' in g.wkt
    out = tmp_path / "copy.tif"
    write_geotiff(out, dem.z[:10, :12], dem.x_min, dem.y_max, 24.0, 24.0, geokeys=g.geokeys, nodata=np.nan,
                  wkt=g.wkt)
    d2, g2 = read_geotiff(out)
    assert g2.geokeys == g.geokeys and g2.citation == g.citation
    assert open(tmp_path / "copy.prj").read().strip() == g.wkt


def test_odm_dsm_and_jpeg_frames(orthority):
    dsm, g = read_geotiff(orthority / "odm" / "odm_dem" / "dsm.tif")
    assert g.epsg == 32651 and dsm.z.shape == (445, 488)
    assert np.isnan(dsm.z).sum() == 21316  # GDAL_NODATA nan
    assert abs(dsm.dx - 0.8) < 1e-9
    # JPEG-in-TIFF photo with a rotated ModelTransformation: pixels via OpenCV, transform kept
    img, gi = read_geotiff(orthority / "ngi" / "3324c_2015_1004_05_0182_RGB.tif")
    assert img.shape == (1152, 640, 3) and img.dtype == np.uint8
    assert gi.transform is not None and abs(gi.dx - 5.639) < 1e-3
    assert read_image(orthority / "odm" / "images" / "100_0005_0018.tif").shape == (912, 1368, 3)


def test_errors_and_helpers(tmp_path):
    with pytest.raises(InputError, match="GeoTIFF not found"):
        read_geotiff(tmp_path / "missing.tif")
    (tmp_path / "bad.tif").write_bytes(b"not a tiff")
    with pytest.raises(InputError, match="not a readable TIFF"):
        read_geotiff(tmp_path / "bad.tif")
    import tifffile
    tifffile.imwrite(tmp_path / "plain.tif", np.zeros((3, 3), np.float32))
    with pytest.raises(InputError, match="no georeferencing"):
        read_geotiff(tmp_path / "plain.tif")
    assert wkt_for(32733).count("10000000.0") == 1 and wkt_for(12345) is None
    assert world_file_text(0, 10, 1, 2).split() == ["1.0000000000", "0.0000000000", "0.0000000000",
                                                    "-2.0000000000", "0.5000000000", "9.0000000000"]
    a = np.linspace(0, 1, 200 * 100).reshape(200, 100)
    files = write_png_preview(tmp_path / "p.png", a, valid=a > 0.5, max_size=50, x_min=0, y_max=0, dx=1, dy=1)
    from PIL import Image
    im = Image.open(files[0])
    assert im.size == (25, 50) and im.mode == "RGBA"
    assert isinstance(GeoRef(0, 0, 1, 1).to_dict(), dict)
