"""The embedded sample: reproducible generator and a reduced run of the main job.

The generator's files are compared with the committed ones by their numbers (relative and
absolute 1e-12 in the files' units: metres, pixels, degrees), strings and integers exactly —
never as text: the 17th digit of a float depends on the machine's maths library.
"""
import json
import subprocess
import sys

import pytest
from helpers import ROOT, run_script

from engine.synthetic.compare import ABS, REL, csv_differences, folder_differences, value_differences

SAMPLE = ROOT / "blend_samples" / "tombstone_targets"


def test_generator_reproduces_committed_sample(tmp_path):
    out = tmp_path / "generated"
    p = run_script("blend_samples/make_sample_project.py", "--out", out, timeout=120)
    assert p.returncode == 0, p.stdout + p.stderr
    assert sorted(f.name for f in out.iterdir()) == sorted(f.name for f in SAMPLE.iterdir() if f.is_file())
    assert folder_differences(SAMPLE, out, rel=1e-12, abs_tol=1e-12) == []
    assert (REL, ABS) == (1e-12, 1e-12)  # the script's --check uses the same tolerances
    p = run_script("blend_samples/make_sample_project.py", "--check", timeout=120)
    assert p.returncode == 0, p.stdout + p.stderr


def test_number_comparison_tolerances(tmp_path):
    truth = json.loads((SAMPLE / "truth.json").read_text())
    x = truth["images"]["IMG_0002"]["opk_deg"][0]
    # the last digits (a different libm) agree ...
    changed = json.loads(json.dumps(truth))
    changed["images"]["IMG_0002"]["opk_deg"][0] = x * (1 + 4e-16)
    changed["origin"][0] += 1e-10  # 468215 m: relative 2e-16
    assert value_differences(truth, changed) == []
    # ... a real change, a string, an integer, a key or a length does not
    changed["images"]["IMG_0002"]["opk_deg"][0] = x * (1 + 1e-9)
    changed["points"]["F02"]["role"] = "control"
    changed["camera"]["width"] = 4001
    del changed["noise_px"]
    changed["points"]["F03"]["XYZ"].append(0.0)
    d = value_differences(truth, changed)
    assert len(d) == 5, d
    assert any(s.startswith("images.IMG_0002.opk_deg[0]:") for s in d), d
    assert any(s.startswith("points.F02.role:") for s in d) and any(s.startswith("camera.width:") for s in d)
    assert "<root>: key 'noise_px' missing" in d and "points.F03.XYZ: 4 items instead of 3" in d
    # integers compare exactly, an integer and a float by the tolerances; booleans are not numbers
    assert value_differences(3, 3.0) == [] and value_differences(3, 4) != [] and value_differences(True, 1) != []
    # CSV: cells as numbers where both parse, as text otherwise
    a, b = tmp_path / "a.csv", tmp_path / "b.csv"
    a.write_text("id,x,role\nP1,0.1,check\n")
    b.write_text("id,x,role\nP1,0.10000000000000002,check\n")
    assert csv_differences(a, b) == []
    b.write_text("id,x,role\nP1,0.1001,check\n")
    assert csv_differences(a, b) == ["a.csv:2:2: 0.1001 instead of 0.1"]


def test_main_job_meets_accuracy_bounds(tmp_path):
    p = run_script("blend_samples/run_sample.py", "--project", SAMPLE, "--out", tmp_path, "--no-blend")
    assert p.returncode == 0, p.stdout[-2000:] + p.stderr[-2000:]
    s = json.loads((tmp_path / "result.json").read_text())["summary"]
    assert s["ok"], s["bounds"]
    assert s["camera_position_rmse_m"] < 2e-3 and s["check_rmse_total_m"] < 5e-4
    # object size 1.7 m: check-point RMSE below 1/5000 of it
    assert s["check_rmse_total_m"] < 1.7 / 5000
    assert (tmp_path / "project" / "images.csv").exists()
    res = json.loads((tmp_path / "result.json").read_text())
    assert len(res["resection"]) == 6


@pytest.mark.bpy
def test_main_command_writes_blend(tmp_path):
    """The full `make sample` job (with the .blend via the add-on) in a fresh process."""
    pytest.importorskip("bpy")
    p = run_script("blend_samples/run_sample.py", "--out", tmp_path)
    assert p.returncode == 0, p.stdout[-2000:] + p.stderr[-2000:]
    assert (tmp_path / "sample.blend").stat().st_size > 10000
    assert "check_rmse_m" in (tmp_path / "summary.txt").read_text()
    # reopen the .blend in another process: 6 cameras, targets, origin offset kept
    code = ("import bpy, sys, addon_utils; addon_utils.enable('addon', default_set=True);"
            "bpy.ops.wm.open_mainfile(filepath=sys.argv[1]);"
            "cams=[o for o in bpy.data.objects if o.type=='CAMERA'];"
            "print(len(cams), len([o for o in bpy.data.objects if o.type=='EMPTY']), bpy.context.scene.pglab.origin_repr)")
    q = subprocess.run([sys.executable, "-c", code, str(tmp_path / "sample.blend")], capture_output=True, text=True,
                       cwd=ROOT, timeout=300)
    assert q.returncode == 0, q.stderr[-2000:]
    last = q.stdout.strip().splitlines()[-1].split(" ", 2)
    assert last[0] == "6" and int(last[1]) >= 25 and "468" in last[2]
