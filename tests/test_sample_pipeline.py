"""Reduced run of the main job (blend_samples/pipeline.py) on the embedded relief sample.

Six of the 16 photos at half resolution (800×600): SfM → approximate georeference → circle fit
of the targets → georeference + bundle with self-calibration → check points; then a small dense
cloud, mesh, UV atlas, texture and plane orthophoto.  The ``blend`` and ``report`` stages are
left out (covered by the add-on and report tests).  A stage the pipeline reports as skipped
makes the dependent asserts skip.

Bounds (half-resolution photos: ground pixel ≈ 2.9 mm at 2 m, twice the full run's):
check-point RMSE (3D) < 0.6 mm, camera positions < 3 mm RMSE against the truth, f within
0.5 % of the truth; on the carved face 50 % of the mesh within 2.5 mm and 90 % within 6 mm of
the true surface (dense matching at 600 px: a dense pixel is ≈ 3.8 mm on the object).
"""
from __future__ import annotations

import json
import os

import numpy as np
import pytest
from helpers import run_script

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
SAMPLE = os.path.join(ROOT, "blend_samples", "relief_sample")

PHOTOS = "IMG_0001,IMG_0003,IMG_0005,IMG_0008,IMG_0011,IMG_0013"

pytestmark = pytest.mark.skipif(not os.path.isdir(os.path.join(SAMPLE, "images")),
                                reason="blend_samples/relief_sample not generated")


@pytest.fixture(scope="module")
def reduced(tmp_path_factory):
    pytest.importorskip("pycolmap")
    out = str(tmp_path_factory.mktemp("sample_pipeline"))
    # the main job as a script; exit code 1 = an accuracy bound of the full run or a stage failed,
    # which the tests below look at stage by stage in OUT/pipeline.json
    proc = run_script("blend_samples/pipeline.py", "--data", SAMPLE, "--out", out, "--photos", PHOTOS,
                      "--downscale", "0.5", "--sfm-size", "800", "--sfm-features", "3000", "--dense-size", "600",
                      "--dense-pairs", "2", "--voxel", "0.006", "--target-faces", "20000",
                      "--texture-size", "512", "--ortho-gsd", "0.004", "--skip", "report,blend", timeout=1500)
    assert proc.returncode in (0, 1), proc.stdout[-2000:] + proc.stderr[-2000:]
    with open(os.path.join(out, "pipeline.json"), encoding="utf-8") as fh:
        summary = json.load(fh)
    return summary, out


def _stage(summary, name):
    st = summary["stages"][name]["status"]
    if st.startswith("skipped"):
        pytest.skip(f"stage {name} {st}")
    assert st == "ok", f"stage {name}: {st}"


@pytest.mark.pycolmap
@pytest.mark.slow
def test_orientation_and_check_points(reduced):
    s, out = reduced
    for name in ("sfm", "targets", "georeference"):
        assert s["stages"][name]["status"] == "ok", s["stages"][name]
    acc = s["accuracy"]
    assert acc["n_cameras"] == 6
    assert acc["n_check"] >= 4
    assert acc["check_rmse_3d_m"] < 0.6e-3, acc["check_rmse_m"]
    assert acc["camera_position_rmse_m"] < 3e-3
    truth = json.load(open(os.path.join(SAMPLE, "truth.json")))
    f_true = truth["camera"]["f"] * 0.5
    assert abs(acc["io_minus_truth"]["f"]) < 0.005 * f_true
    assert os.path.exists(os.path.join(out, "project", "images.csv"))
    assert os.path.exists(os.path.join(out, "pipeline.json"))


@pytest.mark.pycolmap
@pytest.mark.slow
def test_surface_stages(reduced):
    s, out = reduced
    _stage(s, "dense")
    assert s["dense"]["points"] > 5000
    _stage(s, "mesh")
    m = s["accuracy"]["face_distance_m"]
    assert m["p50"] < 2.5e-3 and m["p90"] < 6e-3, m
    _stage(s, "texture")
    _stage(s, "ortho")
    assert 0.5 < s["ortho"]["coverage"] <= 1.0
    _stage(s, "export")
    for f in ("model.obj", "model.glb", "ortho_relief_plane.tif", "ortho_relief_plane.png"):
        assert os.path.getsize(os.path.join(out, f)) > 0, f


def test_bad_dataset_folder(tmp_path):
    proc = run_script("blend_samples/pipeline.py", "--data", tmp_path, "--out", tmp_path / "out", timeout=120)
    assert proc.returncode == 2 and "images" in proc.stderr, proc.stderr[-2000:]
    assert "Traceback" not in proc.stderr


def test_point_mesh_distance_exact():
    from engine.synthetic.mesh_distance import point_mesh_distance
    V = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [1, 1, 0]], float)
    F = np.array([[0, 1, 2], [1, 3, 2]])
    P = np.array([[0.2, 0.2, 0.5], [2.0, 0.5, 0.0], [-1.0, -1.0, 1.0], [0.7, 0.7, -0.25]])
    d = point_mesh_distance(P, V, F)
    np.testing.assert_allclose(d, [0.5, 1.0, np.sqrt(3.0), 0.25], atol=1e-12)
