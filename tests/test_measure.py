"""Predict a point in every oriented image and refine it by LSM / circular-target centre."""
import numpy as np
import pytest

from engine import Camera, Image, ObjectPoint, Observation, Project
from engine.geometry.collinearity import project_with_depth, rays_from_photo
from engine.measurement.measure import measure_point, predict_point
from engine.geometry.rotation import matrix_from_opk

TARGET = np.array([0.05, 0.0, 1.02])  # on the plane Y = 0 (a facade / slab face)


def texture(X, Z):
    """Smooth random texture on the plane Y = 0 plus a signalised target: a black disc
    (r = 15 mm) on a white ring (r = 80 mm)."""
    rng = np.random.default_rng(0)
    g = np.full(X.shape, 0.5)
    for _ in range(12):
        kx, kz, ph = rng.uniform(20, 90), rng.uniform(20, 90), rng.uniform(0, 2 * np.pi)
        g += 0.04 * np.sin(kx * X + kz * Z + ph)
    r = np.hypot(X - TARGET[0], Z - TARGET[2])
    return np.where(r < 0.015, 0.1, np.where(r < 0.08, 0.9, g))


def render(cam, R, C, ss=3):
    """Image of the textured plane Y = 0 (supersampled ss × ss per pixel)."""
    H, W = cam.height, cam.width
    off = (np.arange(ss) + 0.5) / ss
    u = (np.arange(W)[None, :, None, None] + off[None, None, None, :])
    v = (np.arange(H)[:, None, None, None] + off[None, None, :, None])
    uu, vv = np.broadcast_arrays(u, v)
    uv = np.column_stack([uu.ravel(), vv.ravel()])
    rays = rays_from_photo(cam.pixel_to_photo_corrected(uv), R, cam.f)
    t = -C[1] / rays[:, 1]
    P = C + t[:, None] * rays
    g = texture(P[:, 0], P[:, 2]).reshape(H, W, ss, ss).mean(axis=(2, 3))
    return g + np.random.default_rng(1).normal(0, 0.005, g.shape)


@pytest.fixture(scope="module")
def scene():
    cam = Camera("c", 320, 240, 400.0, 160.3, 119.6, k1=-0.03)
    p = Project()
    p.cameras["c"] = cam
    images = {}
    for k, (az, kap) in enumerate([(0, 0.0), (-25, 0.0), (25, 0.0), (10, np.pi / 2)]):
        a = np.radians(az)
        C = np.array([0.9 * np.sin(a), -0.9 * np.cos(a), 1.05])
        z = -(TARGET - C) / np.linalg.norm(TARGET - C)
        x = np.cross([0, 0, 1.0], z)
        x /= np.linalg.norm(x)
        R = np.column_stack([x, np.cross(z, x), z]) @ matrix_from_opk(0, 0, kap)
        from engine.geometry.rotation import opk_from_matrix
        iid = f"I{k}"
        p.images[iid] = Image(iid, "c", X0=C, opk=np.array(opk_from_matrix(R)))
        images[iid] = render(cam, R, C)
    truth = {}
    for iid, img in p.images.items():
        xy, _ = project_with_depth(TARGET[None], img.R(), img.X0, cam.f)
        truth[iid] = cam.photo_to_pixel_distorted(xy)[0]
    return p, images, truth


def test_predict_then_lsm_refine(scene):
    import copy
    p, images, truth = scene
    q = copy.deepcopy(p)
    # a tie point measured manually in two images (0.2 px off), no surveyed coordinates
    for iid in ("I0", "I1"):
        q.observations.append(Observation(iid, "T", truth[iid] + [0.1, -0.1]))
    q.points["T"] = ObjectPoint("T", None, None, "tie")
    res = measure_point(q, "T", images.__getitem__, reference="I0", half_size=10)
    rows = {r["image"]: r for r in res.rows}
    assert rows["I1"]["reason"] == "already measured"
    for iid in ("I2", "I3"):  # I3 is rotated by 90°: matched through the predicted local affine
        assert rows[iid]["ok"], rows[iid]["reason"]
        # the reference measurement is 0.14 px off: the transfer inherits it, ≤ 0.3 px
        assert np.linalg.norm(rows[iid]["uv"] - truth[iid]) < 0.3, (iid, rows[iid]["uv"], truth[iid])
    assert set(res.added) == {"I2", "I3"}
    assert len(q.observations) == 4


def test_circle_targets_and_rejections(scene):
    import copy
    p, images, truth = scene
    q = copy.deepcopy(p)
    q.points["C1"] = ObjectPoint("C1", TARGET.copy(), np.zeros(3), "control")
    res = measure_point(q, "C1", images.__getitem__, method="circle", radius_px_range=(4, 10))
    for r in res.rows:
        assert r["ok"], r
        assert np.linalg.norm(r["uv"] - truth[r["image"]]) < 0.15  # ellipse-centre eccentricity ~0.05 px here
    # a point outside every frame is reported, nothing stored
    q.points["FAR"] = ObjectPoint("FAR", np.array([5.0, 0.0, 1.0]), np.zeros(3), "control")
    q.observations.append(Observation("I0", "FAR", np.array([10.0, 10.0])))
    res = measure_point(q, "FAR", images.__getitem__)
    assert all(not r["ok"] and "outside" in r["reason"] for r in res.rows) and not res.added
    # flat image: LSM rejects with a reason
    flat = {k: np.full_like(v, 0.5) for k, v in images.items()}
    q.points["T2"] = ObjectPoint("T2", TARGET.copy(), np.zeros(3), "control")
    q.observations.append(Observation("I0", "T2", truth["I0"]))
    res = measure_point(q, "T2", flat.__getitem__)
    assert all(not r["ok"] and r["reason"] for r in res.rows)
    assert predict_point(q, TARGET).keys() == set(q.images)


def test_measure_cli(scene, tmp_path, capsys):
    import copy
    from PIL import Image as PILImage
    from engine.cli import main
    from engine.io.project_csv import write_project, read_project
    p, images, truth = scene
    q = copy.deepcopy(p)
    for iid, img in q.images.items():
        img.file = f"{iid}.png"
        PILImage.fromarray((np.clip(images[iid], 0, 1) * 255).round().astype(np.uint8)).save(tmp_path / img.file)
    q.points["C1"] = ObjectPoint("C1", TARGET.copy(), np.zeros(3), "control")
    q.observations.append(Observation("I0", "C1", truth["I0"]))
    write_project(q, tmp_path / "proj")
    assert main(["measure", str(tmp_path / "proj"), "--point", "C1", "--image-dir", str(tmp_path),
                 "--half-size", "10", "--out", str(tmp_path / "out")]) == 0
    r = read_project(tmp_path / "out")
    got = {o.image: o.uv for o in r.observations_of_point("C1")}
    assert set(got) == set(q.images)
    for iid in ("I1", "I2", "I3"):
        assert np.linalg.norm(got[iid] - truth[iid]) < 0.3  # 8-bit quantised images
    assert main(["measure", str(tmp_path / "proj"), "--point", "NOPE"]) == 2
