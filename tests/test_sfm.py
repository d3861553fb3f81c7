"""Structure from motion (engine.sfm.reconstruction): conversion of pycolmap reconstructions, georeferencing,
cancellation and the Sceaux Castle acceptance run."""
from __future__ import annotations

import os

import numpy as np
import pytest

pycolmap = pytest.importorskip("pycolmap")

pytestmark = pytest.mark.pycolmap


from engine.errors import Cancelled  # noqa: E402
from engine.errors import InputError, TooFewPointsError  # noqa: E402
from engine.io.colmap_text import read_colmap_text  # noqa: E402
from engine.geometry.rotation import matrix_from_opk  # noqa: E402
from engine.sfm.reconstruction import SfMOptions, georeference, reconstruction_to_project, run_sfm  # noqa: E402

SCEAUX_F = 2905.88


def _project_uv(project, o):
    img = project.images[o.image]
    cam = project.cameras[img.camera]
    X = project.points[o.point].XYZ
    c = img.R().T @ (X - img.X0)
    xy = np.array([[-cam.f * c[0] / c[2], -cam.f * c[1] / c[2]]])
    return cam.photo_to_pixel_distorted(xy)[0]


def _synthetic(model="SIMPLE_RADIAL", params=(1280.0, 512.0, 384.0, 0.05), n_points=200, seed=1):
    o = pycolmap.SyntheticDatasetOptions()
    o.num_points3D = n_points
    o.num_frames_per_rig = 5
    o.camera_model_id = getattr(pycolmap.CameraModelId, model)
    o.camera_params = list(params)
    pycolmap.set_random_seed(seed)
    return pycolmap.synthesize_dataset(o)


# ============================================================================ conversion
@pytest.mark.parametrize("model,params", [
    ("SIMPLE_RADIAL", (1280.0, 512.0, 384.0, 0.05)),
    ("OPENCV", (1300.0, 1280.0, 515.0, 380.0, -0.08, 0.02, 0.001, -0.0005)),
])
def test_conversion_reprojects_synthetic(model, params):
    rec = _synthetic(model, params)
    prj = reconstruction_to_project(rec)
    assert len(prj.images) == rec.num_reg_images()
    assert len(prj.points) == rec.num_points3D()
    assert len(prj.observations) == rec.compute_num_observations()
    # our camera model + ω-φ-κ orientation reproduces the COLMAP observations exactly
    err = [np.linalg.norm(_project_uv(prj, o) - o.uv) for o in prj.observations]
    assert max(err) < 1e-6
    # and agrees with pycolmap's own projection and projection centres
    for im in rec.images.values():
        ours = prj.images[im.name]
        np.testing.assert_allclose(ours.X0, im.projection_center(), atol=1e-9)
        cam = rec.cameras[im.camera_id]
        assert prj.cameras[str(im.camera_id)].width == cam.width


def test_conversion_matches_text_reader(tmp_path):
    rec = _synthetic()
    rec.write_text(str(tmp_path))
    via_text = read_colmap_text(tmp_path)
    direct = reconstruction_to_project(rec)
    assert set(via_text.images) == set(direct.images)
    for k, im in direct.images.items():
        np.testing.assert_allclose(im.X0, via_text.images[k].X0, atol=1e-9)
        np.testing.assert_allclose(matrix_from_opk(*im.opk), matrix_from_opk(*via_text.images[k].opk), atol=1e-9)
    for k, c in direct.cameras.items():
        np.testing.assert_allclose(c.params(), via_text.cameras[k].params(), rtol=1e-12)
    for k, p in direct.points.items():
        np.testing.assert_allclose(p.XYZ, via_text.points[k].XYZ, atol=1e-9)


# ============================================================================ georeference
def _similarity_truth():
    m = 23.7
    R = matrix_from_opk(0.3, -0.2, 1.1)
    t = np.array([4.5e5, 5.5e6, 310.0])
    return m, R, t


def test_georeference_recovers_similarity():
    rec = _synthetic(n_points=300, seed=3)
    prj = reconstruction_to_project(rec)
    sfm_X0 = {k: im.X0.copy() for k, im in prj.images.items()}
    m, R, t = _similarity_truth()
    rng = np.random.default_rng(0)
    # 8 tie points become GCPs (new ids), their image observations are the GCP measurements
    pids = list(prj.points)[::37][:8]
    control, obs = {}, []
    for n, pid in enumerate(pids):
        gid = f"G{n}"
        control[gid] = t + m * R @ prj.points[pid].XYZ + rng.normal(0, 0.002, 3)
        for o in prj.observations_of_point(pid):
            obs.append((o.image, gid, o.uv[0], o.uv[1]))
    check = ["G6", "G7"]
    res = georeference(prj, control, obs, check_ids=check, sigma=0.002)
    T = res.similarity
    assert T.m == pytest.approx(m, rel=1e-3)
    np.testing.assert_allclose(T.rotation, R, atol=1e-3)
    # check points: after the similarity and after the bundle, at the level of the GCP noise
    assert max(res.similarity_check["rmse"]) < 0.01
    assert res.bundle is not None and res.bundle.datum == "control"
    assert max(res.bundle.check_rmse) < 0.01
    # the cameras moved with the similarity
    for k, im in prj.images.items():
        np.testing.assert_allclose(im.X0, t + m * R @ sfm_X0[k], atol=0.02)
    assert prj.points["G0"].role == "control" and prj.points["G6"].role == "check"


def test_georeference_needs_three_control_points():
    prj = reconstruction_to_project(_synthetic(seed=4))
    pid = next(iter(prj.points))
    obs = [(o.image, "G0", *o.uv) for o in prj.observations_of_point(pid)]
    with pytest.raises(TooFewPointsError):
        georeference(prj, {"G0": [0.0, 0.0, 0.0]}, obs)
    with pytest.raises(InputError):
        georeference(prj, {pid: [0.0, 0.0, 0.0]}, [])  # clashes with a tie point id


# ============================================================================ inputs, cancellation
def test_input_errors(tmp_path):
    with pytest.raises(InputError):
        run_sfm(tmp_path / "missing")
    (tmp_path / "a.jpg").write_bytes(b"")
    with pytest.raises(InputError):
        run_sfm(tmp_path)  # a single image
    with pytest.raises(InputError):
        run_sfm(tmp_path, SfMOptions(matcher="vocab"))


def test_cancel_on_first_call_writes_nothing(tmp_path, sceaux_images):
    images = sceaux_images
    calls = []

    def stop(frac, msg):
        calls.append((frac, msg))
        return False

    out = tmp_path / "out"
    work = tmp_path / "work"
    with pytest.raises(Cancelled):
        run_sfm(images, SfMOptions(progress=stop, output_dir=str(out), work_dir=str(work)))
    assert len(calls) == 1
    assert not out.exists()
    assert not (work / "database.db").exists()


def test_cancel_during_matching(tmp_path, sceaux_images, monkeypatch):
    import tempfile

    # a private temporary root: other processes running SfM at the same time must not count
    tmp_root = tmp_path / "tmp"
    tmp_root.mkdir()
    monkeypatch.setattr(tempfile, "tempdir", str(tmp_root))
    files = sorted(sceaux_images.glob("*.JPG"))[:3]
    stages = []

    def stop_in_matching(frac, msg):
        stages.append(msg.split(":")[0])
        return not msg.startswith("matching")

    out = tmp_path / "out"
    before = set(os.listdir(tmp_root))
    with pytest.raises(Cancelled):
        run_sfm(files, SfMOptions(max_image_size=500, num_threads=2, progress=stop_in_matching, output_dir=str(out)))
    assert "features" in stages and stages[-1] == "matching"
    assert not out.exists()
    after = set(os.listdir(tmp_root))
    assert not [d for d in after - before if d.startswith("pglab_sfm_")]  # temporary work folder removed


# ============================================================================ Sceaux Castle acceptance
@pytest.mark.slow
def test_sceaux_castle(tmp_path, sceaux_images):
    images = sceaux_images
    fractions = []

    def prog(frac, msg):
        fractions.append(frac)
        return True

    out = tmp_path / "project"
    res = run_sfm(images, SfMOptions(max_image_size=1200, num_threads=2, progress=prog, output_dir=str(out)))
    assert res.unregistered == []
    assert len(res.registered) == 11
    assert res.stats["mean_reprojection_error_px"] < 1.0
    (cam,) = res.project.cameras.values()
    assert (cam.width, cam.height) == (2832, 2128)  # full-resolution camera
    assert abs(cam.f - SCEAUX_F) / SCEAUX_F < 0.03
    assert res.bundle.converged
    assert fractions[-1] == pytest.approx(1.0) and all(np.diff(fractions) >= -1e-12)
    assert (out / "cameras.csv").is_file()
    for k in ("features", "matching", "mapping", "bundle"):
        assert res.stats["seconds"][k] > 0


@pytest.mark.slow
def test_cli_sfm_berlin_with_gcps(data_dir, tmp_path, capsys):
    """pglab sfm on OpenSfM's Berlin photos with its GCP list (WGS84 → UTM 33N): all images
    oriented, the GCPs used, and their residuals reported."""
    import json
    from engine.cli import main
    from engine.io.project_csv import read_project

    d = data_dir / "opensfm_berlin"
    code = main(["sfm", str(d / "images"), "--gcp", str(d / "gcp_list_legacy_04ac8afd.txt"), "--max-size", "1200",
                 "--out", str(tmp_path / "proj")])
    out = capsys.readouterr().out
    assert code == 0, out
    res = json.loads((tmp_path / "proj" / "result.json").read_text())
    assert res["crs"].startswith("WGS84 UTM 33")
    ctrl = res["georeference"]["bundle"]["control"]
    assert len(ctrl["residuals"]) >= 8 and max(ctrl["rmse"]) < 0.5  # phone photos, GCPs from a GIS
    p = read_project(tmp_path / "proj")
    assert len([i for i in p.images.values() if i.oriented]) == 3
    assert sum(1 for pt in p.points.values() if pt.role == "control") >= 8
    # UTM 33N coordinates of Berlin: easting ~390 km, northing ~5820 km
    X0 = next(iter(p.images.values())).X0
    assert 3.0e5 < X0[0] < 5.0e5 and 5.7e6 < X0[1] < 5.9e6


def test_drop_weak_tie_points():
    """Distant tie points with (nearly) parallel rays are removed before the bundle; control stays."""
    from engine.geometry.camera import Camera
    from engine.project import Image, ObjectPoint, Observation, Project
    from engine.sfm.reconstruction import drop_weak_tie_points

    cam = Camera("c", 100, 100, 100.0, 50.0, 50.0)
    p = Project(cameras={"c": cam})
    for n, x in enumerate((0.0, 1.0)):
        p.images[f"I{n}"] = Image(f"I{n}", "c", X0=np.array([x, 0.0, 0.0]), opk=np.zeros(3))
    pts = {"near": [0.5, 0.0, -5.0],       # rays 11.4° apart: kept
           "far": [0.5, 0.0, -500.0],      # 0.11°: dropped
           "gcp": [0.5, 0.0, -500.0],      # same geometry but control: kept
           "once": [0.5, 0.0, -5.0]}       # seen in one image: dropped
    for k, X in pts.items():
        p.points[k] = ObjectPoint(k, np.array(X), role="control" if k == "gcp" else "tie")
        for i in (("I0",) if k == "once" else ("I0", "I1")):
            p.observations.append(Observation(i, k, np.array([50.0, 50.0])))
    assert drop_weak_tie_points(p, 0.5) == ["far", "once"]
    assert set(p.points) == {"near", "gcp"} and len(p.observations) == 4
