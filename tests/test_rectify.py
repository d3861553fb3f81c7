"""Single-image photoplan by the projective transform (engine.ortho.rectify, pglab rectify)."""
import numpy as np
import pytest

from engine.geometry.camera import Camera
from engine.geometry.collinearity import project_pixels
from engine.errors import InputError, TooFewPointsError
from engine.ortho.orthophoto import OrthoPlane
from engine.ortho.rectify import read_control_csv, rectify
from engine.synthetic import look_at, relief_surface, render


@pytest.fixture(scope="module")
def facade():
    surf = relief_surface(seed=11, relief=1e-5)   # practically a plane: X = a, Z = b, Y = 0
    cam = Camera("c", 320, 240, f=300.0, cx=160.0, cy=120.0)
    X0 = np.array([1.1, -1.6, 0.9])              # oblique: from the right and slightly above
    R = look_at(X0, [0.5, 0.0, 0.7], up=(0, 0, 1))
    rr = render(surf, cam, R, X0, supersample=1)
    ab = np.array([[0.1, 0.1], [0.9, 0.15], [0.85, 1.3], [0.15, 1.25], [0.5, 0.7], [0.3, 0.9]])
    uv = project_pixels(cam, R, X0, surf.point(ab[:, 0], ab[:, 1]))
    return surf, cam, R, X0, rr, ab, uv


def test_photoplan_matches_plane(facade):
    surf, cam, R, X0, rr, ab, uv = facade
    ids = [f"P{i}" for i in range(len(ab))]
    res = rectify(rr.image, uv, ab, 0.005, ids=ids, bounds=(0.05, 0.05, 0.95, 1.35), resampling="bicubic")
    assert (res.grid.width, res.grid.height) == (180, 260)
    tab = res.residual_table
    assert [r["id"] for r in tab] == ids and max(r["v"] for r in tab) < 1e-4  # exact central projection
    a = res.grid.x_min + (np.arange(res.grid.width) + 0.5) * res.grid.gsd
    b = res.grid.y_max - (np.arange(res.grid.height) + 0.5) * res.grid.gsd
    AA, BB = np.meshgrid(a, b)
    d = np.abs(res.image.astype(float) - surf.texture(AA, BB) * 255.0)[res.valid]
    assert res.valid.mean() > 0.95 and d.mean() < 8.0
    # geometry: rectify the renderer's plane coordinates of every photo pixel
    plane = OrthoPlane(origin=[0, 0, 0], e1=[1, 0, 0], e2=[0, 0, 1])
    abimg = plane.to_map(rr.xyz.reshape(-1, 3)).reshape(rr.xyz.shape)[..., :2].astype(np.float32)
    g = rectify(abimg, uv, ab, 0.005, bounds=(0.05, 0.05, 0.95, 1.35))
    ok = g.valid & np.isfinite(g.image).all(axis=-1)
    e = np.hypot(g.image[..., 0] - AA, g.image[..., 1] - BB)[ok]
    assert np.percentile(e, 95) < 0.001   # < 1 mm on a 5 mm grid
    # default bounds cover the photo footprint; outside the photo: nodata
    full = rectify(rr.image, uv, ab, 0.01)
    assert full.grid.width * full.grid.height > 0 and 0.3 < full.valid.mean() < 1.0
    assert np.all(full.image[~full.valid] == 0)
    assert full.to_dict()["n_valid"] == int(full.valid.sum())


def test_too_few_points_and_bad_csv(facade, tmp_path):
    surf, cam, R, X0, rr, ab, uv = facade
    with pytest.raises(TooFewPointsError):
        rectify(rr.image, uv[:3], ab[:3], 0.01)
    with pytest.raises(TooFewPointsError):
        rectify(rr.image, uv[:4], ab[:4], 0.01, weights=[1, 1, 1, 0])
    p = tmp_path / "c.csv"
    p.write_text("id,u,v,X,Y\nA,1,2,3,4\nB,1,x,3,4\n")
    with pytest.raises(InputError, match=r"c.csv:3: v: .x. is not a number"):
        read_control_csv(p)
    p.write_text("id,u,v,X\nA,1,2,3\n")
    with pytest.raises(InputError, match=r"c.csv:1: Y: missing column"):
        read_control_csv(p)


def test_cli_rectify(facade, tmp_path):
    from PIL import Image

    from engine.cli import main
    from engine.io.raster import read_geotiff
    surf, cam, R, X0, rr, ab, uv = facade
    Image.fromarray(rr.image).save(tmp_path / "photo.png")
    rows = ["id,u,v,X,Y"] + [f"P{i},{u:.6f},{v:.6f},{a:.6f},{b:.6f}" for i, ((u, v), (a, b)) in
                             enumerate(zip(uv, ab))]
    (tmp_path / "control.csv").write_text("\n".join(rows) + "\n")
    out = tmp_path / "plan.tif"
    rc = main(["rectify", str(tmp_path / "photo.png"), str(tmp_path / "control.csv"), "--gsd", "0.01",
               "--out", str(out), "--json", str(tmp_path / "r.json")])
    assert rc == 0
    arr, g = read_geotiff(out)
    ref = rectify(rr.image, uv, ab, 0.01)
    np.testing.assert_array_equal(arr, ref.image)
    assert (tmp_path / "plan.tfw").exists() and (tmp_path / "plan.png").exists()
    import json
    d = json.load(open(tmp_path / "r.json"))
    assert len(d["residual_table"]) == 6
    assert main(["rectify", str(tmp_path / "photo.png"), str(tmp_path / "nope.csv"), "--gsd", "0.01",
                 "--out", str(out)]) == 2
