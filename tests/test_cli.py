"""The pglab CLI: every subcommand, JSON output, exit codes 0 / 2 / 3 and error messages."""
import json
import pathlib
import re
import shutil
import subprocess
import sys

import numpy as np
import pytest

from engine.cli import main

ROOT = pathlib.Path(__file__).resolve().parents[1]
SAMPLE = ROOT / "blend_samples" / "tombstone_targets"


def run(args, capsys):
    code = main([str(a) for a in args])
    out = capsys.readouterr()
    return code, out.out, out.err


@pytest.fixture
def sample(tmp_path):
    d = tmp_path / "proj"
    shutil.copytree(SAMPLE, d)
    return d


def test_info(sample, capsys):
    code, out, _ = run(["info", sample], capsys)
    assert code == 0 and "observations" in out


def test_resection_json(sample, tmp_path, capsys):
    js = tmp_path / "r.json"
    code, out, err = run(["resection", sample, "--image", "IMG_0003", "--json", js], capsys)
    assert code == 0, err
    d = json.loads(js.read_text())
    truth = json.loads((sample / "truth.json").read_text())["images"]["IMG_0003"]
    assert np.allclose(d["X0"], truth["X0"], atol=2e-3)
    assert abs(d["kappa_deg"] - truth["opk_deg"][2]) < 0.05
    assert {"std", "sigma0", "residuals", "redundancy"} <= set(d)
    assert "sigma0" in out and "vx [um]" in out  # pixel size given → µm column
    # the workflow's pixel rows (v down) are the resection's photo rows (y up) with vy reversed
    assert [r["point"] for r in d["image_residuals"]] == [r["id"] for r in d["residuals"]]
    np.testing.assert_allclose([[r["vx"], r["vy"]] for r in d["image_residuals"]],
                               [[r["vx"], -r["vy"]] for r in d["residuals"]], atol=1e-12)


def test_dlt_and_intersect(sample, tmp_path, capsys):
    code, out, err = run(["dlt", sample, "--image", "IMG_0001", "--roles", "control,check"], capsys)
    assert code == 0, err
    assert "f [px]" in out
    js = tmp_path / "i.json"
    code, out, err = run(["intersect", sample, "--resect", "--json", js], capsys)
    assert code == 0, err
    d = json.loads(js.read_text())
    assert max(d["rmse_vs_known"]) < 5e-4  # metres: sub-mm on the synthetic tombstone
    assert d["points"]["F02"]["role"] == "check"


def test_intersect_without_orientation_is_degenerate(sample, capsys):
    code, _, err = run(["intersect", sample], capsys)
    assert code == 3 and "oriented images" in err


def test_dlt_coplanar_control_exit_3(sample, capsys):
    # keep only the targets on the slab's front face (the plane Y = const): coplanar control
    lines = (sample / "points.csv").read_text().splitlines()
    keep = [lines[0]] + [ln.replace(",check", ",control") for ln in lines[1:] if ln.startswith("F")]
    (sample / "points.csv").write_text("\n".join(keep) + "\n")
    obs = (sample / "observations.csv").read_text().splitlines()
    (sample / "observations.csv").write_text("\n".join([obs[0]] + [o for o in obs[1:] if ",F" in o]) + "\n")
    code, _, err = run(["dlt", sample, "--image", "IMG_0003"], capsys)
    assert code == 3 and "CoplanarControlError" in err


@pytest.mark.parametrize("file,edit,pattern", [
    ("cameras.csv", lambda t: t.replace(",3400.0,", ",abc,"), r"cameras\.csv:2: f: 'abc' is not a number"),
    ("cameras.csv", lambda t: t.replace("camera,width,height,f,", "camera,width,height,"), r"cameras\.csv:1: f: missing column"),
    ("images.csv", lambda t: t.replace("IMG_0002,canon_r5_35mm", "IMG_0001,canon_r5_35mm"), r"images\.csv:3: image: duplicate"),
    ("images.csv", lambda t: t.replace("IMG_0004,canon_r5_35mm", "IMG_0004,nikon"), r"images\.csv:5: camera: unknown camera 'nikon'"),
    ("points.csv", lambda t: t.replace(",control", ",contrl", 1), r"points\.csv:2: role: "),
    ("observations.csv", lambda t: t.replace("IMG_0001,F02,", "IMG_0009,F02,"), r"observations\.csv:3: image: unknown image"),
])
def test_malformed_csv_exit_2(sample, capsys, file, edit, pattern):
    p = sample / file
    p.write_text(edit(p.read_text()))
    code, out, err = run(["resection", sample, "--image", "IMG_0001"], capsys)
    assert code == 2
    assert re.search(pattern, err), err
    assert "Traceback" not in err


def test_unknown_image_exit_2(sample, capsys):
    code, _, err = run(["resection", sample, "--image", "NOPE"], capsys)
    assert code == 2 and "images.csv" in err and "unknown image 'NOPE'" in err


def test_transform2d_and_3d(tmp_path, capsys):
    rng = np.random.default_rng(1)
    src = rng.uniform(0, 100, (8, 2))
    A = np.array([[1.01, 0.02], [-0.015, 0.99]])
    dst = src @ A.T + [500.0, 300.0]
    (tmp_path / "a.csv").write_text("id,x,y\n" + "".join(f"p{i},{x},{y}\n" for i, (x, y) in enumerate(src)))
    (tmp_path / "b.csv").write_text("".join(f"p{i},{x},{y}\n" for i, (x, y) in enumerate(dst)))
    js = tmp_path / "t2.json"
    code, out, err = run(["transform2d", tmp_path / "a.csv", tmp_path / "b.csv", "--type", "affine", "--json", js], capsys)
    assert code == 0, err
    d = json.loads(js.read_text())
    assert max(abs(r["v"]) for r in d["residual_table"]) < 1e-8
    src3 = rng.uniform(0, 100, (6, 3))
    dst3 = src3 * 1.5 + [468000.0, 5552000.0, 200.0]
    (tmp_path / "c.csv").write_text("".join(f"q{i},{a},{b},{c}\n" for i, (a, b, c) in enumerate(src3)))
    (tmp_path / "d.csv").write_text("id,X,Y,Z\n" + "".join(f"q{i},{a},{b},{c}\n" for i, (a, b, c) in enumerate(dst3)))
    code, out, err = run(["transform3d", tmp_path / "c.csv", tmp_path / "d.csv", "--json", tmp_path / "t3.json"], capsys)
    assert code == 0, err
    assert "sigma0" in out
    # bad number in a point list → exit 2 with file:line
    (tmp_path / "d.csv").write_text("id,X,Y,Z\nq0,1,2,x\n")
    code, _, err = run(["transform3d", tmp_path / "c.csv", tmp_path / "d.csv"], capsys)
    assert code == 2 and re.search(r"d\.csv:2: ", err)
    # collinear points → exit 3
    (tmp_path / "e.csv").write_text("".join(f"q{i},{i},{2 * i},{3 * i}\n" for i in range(4)))
    code, _, err = run(["transform3d", tmp_path / "e.csv", tmp_path / "e.csv"], capsys)
    assert code == 3


def test_interior_rc30(rc30, tmp_path, capsys):
    js = tmp_path / "io.json"
    code, out, err = run(["interior", rc30 / "AffineLSQ" / "62_affine.csv", "--json", js], capsys)
    assert code == 0, err
    assert "66.6129" in out
    assert json.loads(js.read_text())


def test_python_m_engine_entry_point(sample):
    p = subprocess.run([sys.executable, "-m", "engine", "info", str(sample)], cwd=ROOT, capture_output=True, text=True)
    assert p.returncode == 0 and "images" in p.stdout
    p = subprocess.run([sys.executable, "-m", "engine", "info", str(sample / "missing")], cwd=ROOT, capture_output=True, text=True)
    assert p.returncode == 2 and "project folder does not exist" in p.stderr


def test_geo_txt_to_gnss_observations(tmp_path):
    """pglab sfm --geo: an ODM geo.txt (WGS84) becomes GNSS camera-position observations in UTM."""
    from engine.io.odm import geo_txt_to_project
    from engine.io.exif import utm_forward
    (tmp_path / "geo.txt").write_text("EPSG:4326\nA.jpg 13.4050 52.5200 40.0 0 0 0 2.0 4.0\nB.jpg 13.4051 52.5201 41.0\n")
    p = geo_txt_to_project(str(tmp_path / "geo.txt"))
    E, N = utm_forward(52.52, 13.405, 33, True)
    assert np.allclose(p.images["A.jpg"].X0, [float(E), float(N), 40.0], atol=1e-6)
    assert np.allclose(p.images["A.jpg"].sigma_X0, [2.0, 2.0, 4.0])
    assert np.allclose(p.images["B.jpg"].sigma_X0, [5.0, 5.0, 10.0])  # documented defaults


def test_adjust_free_network_says_unscaled(tmp_path, capsys):
    """A block without control, GNSS or scale bars: `pglab adjust` says its scale is arbitrary."""
    from engine.io.project_csv import write_project
    from engine.synthetic.blocks import close_range
    p, _, _ = close_range(seed=4, n_img=8, n_pts=40, scale_bar=False)
    write_project(p, tmp_path / "free")
    assert main(["adjust", str(tmp_path / "free"), "--datum", "free"]) == 0
    assert "unscaled: the block has no control point, GNSS position or scale bar" in capsys.readouterr().out
    p, _, _ = close_range(seed=4, n_img=8, n_pts=40, scale_bar=True)
    write_project(p, tmp_path / "bar")
    assert main(["adjust", str(tmp_path / "bar"), "--datum", "free"]) == 0
    assert "unscaled" not in capsys.readouterr().out


@pytest.mark.parametrize("command", ["adjust", "bal"])
@pytest.mark.parametrize("value", ["-1e-8", "nan", "inf"])
def test_function_tolerance_bad_value_exit_2(sample, capsys, command, value):
    code, _, err = run([command, sample, f"--function-tolerance={value}"], capsys)
    assert code == 2 and "--function-tolerance" in err and "expected a finite number ≥ 0" in err


def test_adjust_function_tolerance(sample, tmp_path, capsys):
    """`pglab adjust --function-tolerance 1e-8` converges by the cost rule to the default's σ0."""
    res = {}
    for name, extra in (("default", []), ("ceres", ["--function-tolerance", "1e-8"])):
        js = tmp_path / f"{name}.json"
        code, _, err = run(["adjust", sample, *extra, "--json", js], capsys)
        assert code == 0, err
        res[name] = json.loads(js.read_text())
    assert res["ceres"]["converged"] and res["ceres"]["iterations"] <= res["default"]["iterations"]
    assert abs(res["ceres"]["sigma0"] - res["default"]["sigma0"]) <= 1e-6 * res["default"]["sigma0"]
