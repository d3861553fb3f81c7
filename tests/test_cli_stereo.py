"""CLI of the classical stereo workflow: relative, model, absolute, plan."""
import json
import pathlib

import numpy as np
import pytest

from engine import Camera, Image, ObjectPoint, Observation, Project
from engine.cli import main
from engine.geometry.collinearity import project_with_depth
from engine.io.project_csv import write_project
from engine.geometry.rotation import matrix_from_opk


@pytest.fixture
def pair_project(tmp_path):
    rng = np.random.default_rng(3)
    cam = Camera("c", 8000, 6000, 9000.0, 4000.5, 2999.5)
    p = Project()
    p.cameras["c"] = cam
    eo = {"L": (np.array([1000.0, 2000.0, 900.0]), np.radians([0.5, -0.3, 1.0])),
          "R": (np.array([1300.0, 2005.0, 902.0]), np.radians([-0.4, 0.6, 0.2]))}
    for k in eo:
        p.images[k] = Image(k, "c")
    X = np.column_stack([rng.uniform(1000, 1300, 30), rng.uniform(1850, 2150, 30), rng.uniform(90, 130, 30)])
    for k, (C, opk) in eo.items():
        xy, _ = project_with_depth(X, matrix_from_opk(*opk), C, cam.f)
        uv = cam.photo_to_pixel(xy) + rng.normal(0, 0.3, (30, 2))
        for j in range(30):
            p.observations.append(Observation(k, f"P{j}", uv[j]))
    for j in range(30):
        p.points[f"P{j}"] = ObjectPoint(f"P{j}", None, None, "tie")
    write_project(p, tmp_path / "proj")
    return tmp_path, X, eo


def test_relative_model_absolute(pair_project, capsys):
    tmp, X, eo = pair_project
    js = tmp / "ro.json"
    assert main(["relative", str(tmp / "proj"), "--left", "L", "--right", "R", "--json", str(js)]) == 0
    d = json.loads(js.read_text())
    assert d and "sigma0" in capsys.readouterr().out
    mcsv = tmp / "model.csv"
    assert main(["model", str(tmp / "proj"), "--left", "L", "--right", "R", "--model-csv", str(mcsv)]) == 0
    # absolute orientation of the model to 8 of the true points, 4 more as check points
    (tmp / "ctrl.csv").write_text("id,X,Y,Z\n" + "".join(f"P{j},{x!r},{y!r},{z!r}\n" for j, (x, y, z) in enumerate(X[:12])))
    js = tmp / "ao.json"
    assert main(["absolute", str(mcsv), str(tmp / "ctrl.csv"), "--check", "P8,P9,P10,P11", "--json", str(js)]) == 0
    d = json.loads(js.read_text())
    # GSD 9 cm, σ 0.3 px, B/H 0.37: σXY ≈ 3 cm, σZ ≈ 10 cm per point
    rm = d["rmse_check"]
    assert rm["X"] < 0.08 and rm["Y"] < 0.08 and rm["Z"] < 0.25
    out = capsys.readouterr().out
    assert "check RMSE" in out


def test_relative_too_few_points_exit_3(pair_project, capsys):
    tmp, _, _ = pair_project
    obs = (tmp / "proj" / "observations.csv").read_text().splitlines()
    keep = [obs[0]] + [o for o in obs[1:] if o.split(",")[1] in ("P0", "P1", "P2", "P3")]
    (tmp / "proj" / "observations.csv").write_text("\n".join(keep) + "\n")
    assert main(["relative", str(tmp / "proj"), "--left", "L", "--right", "R"]) == 3


def test_plan_writes_images_csv(tmp_path, capsys):
    out = tmp_path / "images.csv"
    assert main(["plan", "--f-mm", "100", "--width-px", "11310", "--height-px", "17310", "--pixel-um", "3.76",
                 "--area", "0,0,2000,1000", "--gsd", "0.1", "--out", str(out), "--json", str(tmp_path / "p.json")]) == 0
    d = json.loads((tmp_path / "p.json").read_text())
    assert d["n_images"] > 0 and out.exists()
    assert main(["plan", "--f-mm", "100", "--width-px", "100", "--height-px", "100", "--pixel-um", "3",
                 "--area", "0,0,1", "--gsd", "0.1"]) == 2


def test_epipolar_cli_writes_normal_case_images(tmp_path, capsys):
    from PIL import Image as PILImage
    cam = Camera("c", 160, 120, 150.0, 80.0, 60.0, k1=-0.05)
    p = Project()
    p.cameras["c"] = cam
    p.images["A"] = Image("A", "c", "A.png", np.array([0.0, 0, 10]), np.radians([1.0, -2.0, 3.0]))
    p.images["B"] = Image("B", "c", "B.png", np.array([2.0, 0.1, 10.1]), np.radians([-1.0, 1.5, 2.0]))
    write_project(p, tmp_path / "proj")
    (tmp_path / "photos").mkdir()
    yy, xx = np.mgrid[0:120, 0:160]
    for k in ("A", "B"):
        PILImage.fromarray((127 + 100 * np.sin(xx / 7.0) * np.cos(yy / 5.0)).astype(np.uint8)).save(tmp_path / "photos" / f"{k}.png")
    js = tmp_path / "e.json"
    code = main(["epipolar", str(tmp_path / "proj"), "--left", "A", "--right", "B", "--out", str(tmp_path / "norm"),
                 "--image-dir", str(tmp_path / "photos"), "--resampling", "bicubic", "--json", str(js)])
    assert code == 0, capsys.readouterr().err
    d = json.loads(js.read_text())
    assert d["source"] == "orientation" and len(d["F"]) == 3
    for k in ("A", "B"):
        im = PILImage.open(tmp_path / "norm" / f"{k}_normal.png")
        assert im.size == (d["normal_case"]["width"], d["normal_case"]["height"])
    # a missing photo is reported as bad input
    (tmp_path / "photos" / "B.png").unlink()
    assert main(["epipolar", str(tmp_path / "proj"), "--left", "A", "--right", "B", "--out", str(tmp_path / "n2"),
                 "--image-dir", str(tmp_path / "photos")]) == 2


def test_block_cli_spatial(tmp_path, capsys):
    from test_block_models import make_block

    models, control, truth, _ = make_block(seed=3)  # truth: point id → XYZ
    (tmp_path / "models").mkdir()
    for mid, pts in models.items():
        (tmp_path / "models" / f"{mid}.csv").write_text(
            "id,x,y,z\n" + "".join(f"{i},{v[0]!r},{v[1]!r},{v[2]!r}\n" for i, v in pts.items()))
    # the CLI's control list has full XYZ: surveyed values of every control point from the truth
    (tmp_path / "control.csv").write_text("id,X,Y,Z,sigma\n" + "".join(
        f"{k},{truth[k][0]!r},{truth[k][1]!r},{truth[k][2]!r},0.01\n" for k in control))
    js = tmp_path / "b.json"
    code = main(["block", str(tmp_path / "models"), str(tmp_path / "control.csv"), "--method", "spatial",
                 "--sigma", "0.05", "--json", str(js)])
    assert code == 0, capsys.readouterr().err
    d = json.loads(js.read_text())
    pts = {v["id"]: v for v in d["points"]}
    new = [k for k in pts if k in truth and k not in control and pts[k]["kind"] == "new"]
    err = np.array([[pts[k]["X"] - truth[k][0], pts[k]["Y"] - truth[k][1], pts[k]["Z"] - truth[k][2]] for k in new])
    assert len(new) > 10 and np.sqrt(np.mean(err ** 2)) < 0.3  # model noise 0.05 m, 1:~10 000 block
    assert main(["block", str(tmp_path / "nothing"), str(tmp_path / "control.csv")]) == 2


def test_stepwise_model_absolute_on_rc30_project(rc30, tmp_path, capsys):
    """pglab model --absolute on the RC-30 pair written as a project folder: the stepwise EO
    agrees with the published bundle within 3 published σ (as tests/test_stepwise_rc30.py)."""
    from test_bundle import _rc30_project, PUBLISHED

    p = _rc30_project(rc30)
    write_project(p, tmp_path / "rc30")
    js = tmp_path / "m.json"
    assert main(["model", str(tmp_path / "rc30"), "--left", "P62_15", "--right", "P63_15", "--absolute", "similarity",
                 "--json", str(js)]) == 0
    d = json.loads(js.read_text())["absolute"]["eo"]
    for ph, pub in PUBLISHED.items():
        e = d[ph]
        for k, v in zip(("X0", "Y0", "Z0"), e["X0"]):
            assert abs(v - pub[k]) < 3 * pub["s" + k], (ph, k)
        for k in ("omega", "phi", "kappa"):
            assert abs(e[f"{k}_deg"] - pub[k]) * 3600 < 3 * pub["s" + k] + 1, (ph, k)
